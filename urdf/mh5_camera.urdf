<?xml version="1.0"?>
<!--
  Yaskawa Motoman MH5 with the eye-in-hand camera of cnn_ibvs_ros: the robot description
  (plain URDF, no xacro) of the same kinematics as the MuJoCo model
  cnn_ibvs_ros/assets/mh5_scene.xml, which test/test_urdf.py checks to 0.1 mm.

  Joints joint_1 .. joint_6 (S, L, U, R, B, T): origins, axes, position and speed limits and
  efforts of Yaskawa's motoman_mh5_support URDF (shared/reference/mh5-kinematics.md). Link and
  joint names are the MJCF's (link_1 .. link_6, joint_1 .. joint_6), so the simulator's
  joint_states drive robot_state_publisher on this file as they are; Yaskawa's own names
  (link_1_s .. link_6_t, joint_1_s .. joint_6_t) map one to one.

  Frames (REP 103: x forward, y left, z up; REP 199 for serial manipulators):
    base_link             robot base on the floor, z up (the simulator's world frame)
    base                  Yaskawa's robot-coordinate origin, 0.330 m above base_link (fixed)
    link_1 .. link_6      the six moving links; at q = 0 the flange is at (0.473, 0, 0.680)
    flange                mounting face of link_6 (identity), x out of the flange
    tool0                 flange with z out of the flange, as every ROS-Industrial arm (fixed)
    camera_link           camera body frame at the optical centre, 0.06 m beyond the flange on
                          the tool axis, x forward along the optical axis (REP 103 body frame)
    camera_optical_frame  REP 103 optical frame: z forward, x right, y down in the image; the
                          MJCF site camera_optical_frame and the frame_id of camera/image_raw

  Visual and collision geometry: the MJCF's cylinders, capsules (a cylinder and two spheres)
  and the camera housing box. No inertials (neither has Yaskawa's URDF; the MJCF's masses are
  an estimate).
-->
<robot name="mh5_camera">
  <material name="mh5_blue"><color rgba="0.12 0.32 0.70 1"/></material>
  <material name="mh5_grey"><color rgba="0.6 0.6 0.6 1"/></material>
  <material name="camera_black"><color rgba="0.1 0.1 0.1 1"/></material>

  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <geometry><cylinder radius="0.11" length="0.18"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <geometry><cylinder radius="0.11" length="0.18"/></geometry>
    </collision>
  </link>
  <link name="link_1">
    <visual>
      <origin xyz="0 0 -0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.085" length="0.24"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.085" length="0.24"/></geometry>
    </collision>
  </link>
  <link name="link_2">
    <visual>
      <origin xyz="0 0 0.155" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.31"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.31" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.155" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.31"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.31" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
  </link>
  <link name="link_3">
    <visual>
      <origin xyz="0.01 0 0.03" rpy="0 1.32582 0"/>
      <geometry><cylinder radius="0.05" length="0.0824621"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <visual>
      <origin xyz="-0.03 0 0.02" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <visual>
      <origin xyz="0.05 0 0.04" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <collision>
      <origin xyz="0.01 0 0.03" rpy="0 1.32582 0"/>
      <geometry><cylinder radius="0.05" length="0.0824621"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.03 0 0.02" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.05 0 0.04" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
  </link>
  <link name="link_4">
    <visual>
      <origin xyz="0.16 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.04" length="0.22"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <visual>
      <origin xyz="0.05 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.04"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <visual>
      <origin xyz="0.27 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.04"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <collision>
      <origin xyz="0.16 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.04" length="0.22"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.05 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.04"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.27 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.04"/></geometry>
    </collision>
  </link>
  <link name="link_5">
    <visual>
      <origin xyz="0 0 0" rpy="-1.5708 0 0"/>
      <geometry><cylinder radius="0.032" length="0.06"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <visual>
      <origin xyz="0 -0.03 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.032"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <visual>
      <origin xyz="0 0.03 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.032"/></geometry>
      <material name="mh5_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="-1.5708 0 0"/>
      <geometry><cylinder radius="0.032" length="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.03 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.032"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.03 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.032"/></geometry>
    </collision>
  </link>
  <link name="link_6">
    <visual>
      <origin xyz="-0.015 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.03" length="0.03"/></geometry>
      <material name="mh5_grey"/>
    </visual>
    <collision>
      <origin xyz="-0.015 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.03" length="0.03"/></geometry>
    </collision>
  </link>
  <link name="base"/>
  <link name="flange"/>
  <link name="tool0"/>
  <link name="camera_link">
    <visual>
      <origin xyz="-0.0325 0 0.035" rpy="0 0 0"/>
      <geometry><box size="0.055 0.04 0.03"/></geometry>
      <material name="camera_black"/>
    </visual>
    <collision>
      <origin xyz="-0.0325 0 0.035" rpy="0 0 0"/>
      <geometry><box size="0.055 0.04 0.03"/></geometry>
    </collision>
  </link>
  <link name="camera_optical_frame"/>

  <joint name="base_link-base" type="fixed">
    <parent link="base_link"/>
    <child link="base"/>
    <origin xyz="0 0 0.330" rpy="0 0 0"/>
  </joint>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.330" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9671" upper="2.9671" velocity="6.562" effort="215.6"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.088 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.1345" upper="2.618" velocity="6.109" effort="176.4"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 0 0.310" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.2217" upper="3.3161" velocity="6.981" effort="76.8"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0 0 0.040" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-3.3161" upper="3.3161" velocity="7.854" effort="44.7"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0.305 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.3562" upper="2.3562" velocity="7.854" effort="18.0"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0.080 0 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-6.2832" upper="6.2832" velocity="12.566" effort="18.0"/>
  </joint>
  <joint name="link_6-flange" type="fixed">
    <parent link="link_6"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="flange-tool0" type="fixed">
    <parent link="flange"/>
    <child link="tool0"/>
    <origin xyz="0 0 0" rpy="3.141592653589793 -1.5707963267948966 0"/>
  </joint>
  <joint name="flange-camera_link" type="fixed">
    <parent link="flange"/>
    <child link="camera_link"/>
    <origin xyz="0.06 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="camera_link-camera_optical_frame" type="fixed">
    <parent link="camera_link"/>
    <child link="camera_optical_frame"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 -1.5707963267948966"/>
  </joint>
</robot>
