<!--
  Yaskawa Motoman MH5 with an eye-in-hand camera above an irregular metal block.

  Our own MJCF, written from the facts in shared/reference/mh5-kinematics.md (joint origins,
  axes, limits and speeds from Yaskawa's motoman_mh5_support URDF; masses are the plausible
  uniform-density estimate, not a Yaskawa figure). Link geometry is simple capsules and boxes
  sized like the real links; the robot has no collision geometry (contype/conaffinity 0): it
  only moves in free space above the platform.

  Frames: world = base_link (robot base on the floor, z up). The camera looks along the tool
  axis (flange +x at q = 0); the site camera_optical_frame follows REP 103 (z forward, x right,
  y down) and the MuJoCo camera eye_in_hand (which looks along its own -z, y up) sits on it.

  Actuation: each joint has a position servo (kp) plus a velocity servo (kv) whose controls the
  simulator sets to the reference position and velocity, i.e. PD tracking with velocity
  feed-forward; gravity is compensated (gravcomp) so the arm follows the controller instead of
  sagging. Joint torques are limited to the MH5's effort figures (actuatorfrcrange).
-->
<mujoco model="mh5_ibvs">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <visual>
    <!-- A 1024 shadow map: on Mesa's CPU rasteriser MuJoCo's defaults (4x MSAA, 4096 shadow
         map) cost 60-90 ms a frame.  The multisampling is not set here: MH5Sim sets it from
         SimConfig.msaa_samples (default 4: without anti-aliasing an edge square to the pixel
         grid jumps from pixel to pixel, and the fine stage's z sticks for millimetres;
         docs/benchmarks.md).  26-36 ms a frame (bench-sim). -->
    <quality shadowsize="1024"/>
    <global offwidth="480" offheight="360" fovy="45"/>
    <headlight ambient="0.22 0.22 0.22" diffuse="0.15 0.15 0.15" specular="0 0 0"/>
    <!-- znear (x extent 1.875 m: the near plane 0.94 mm) also sets the spot light's shadow
         frustum (mjr_render uses the camera's near and far for it).  At 0.005 the depth bias
         of the shadow pass fell short and about 8 % of the light draws striped the platform
         and the part with shadow acne (concentric rings, a few grey levels deep, edges that
         no camera sees; docs/benchmarks.md, twenty-fifth round).  0.0005: none in 100 eval
         draws, the real shadows as they were, no cost. -->
    <map znear="0.0005" zfar="10"/>
  </visual>

  <default>
    <default class="link">
      <joint armature="0.1" damping="0.5"/>
      <geom contype="0" conaffinity="0" rgba="0.12 0.32 0.70 1"/>
    </default>
    <default class="scene">
      <geom contype="0" conaffinity="0"/>
    </default>
  </default>

  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.32 0.30 0.28" rgb2="0.26 0.25 0.24"
             width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="8 8"/>
    <!-- platform and block close in colour: the paper's hard case. The platform's surface has
         low-contrast blotches and brushing streaks (tools/make_platform_texture.py), spanning
         its top once (no repeat, so no aliasing of positions). -->
    <texture name="platform" type="2d" file="platform_texture.png"/>
    <material name="platform" texture="platform" texrepeat="1 1" specular="0.15" shininess="0.2"/>
    <!-- Alternative platform surfaces for domain randomisation (MH5Sim.randomize_scene swaps the
         platform geom's material). Training draws platform, platform_speckle, platform_checker
         and platform_gradient; evaluation ("eval" variant) draws platform_eval only, which no
         training image shows. -->
    <texture name="platform_speckle" type="2d" builtin="flat" mark="random" random="0.04"
             rgb1="0.50 0.50 0.49" rgb2="0.5 0.5 0.5" markrgb="0.66 0.65 0.62" width="512" height="512"/>
    <material name="platform_speckle" texture="platform_speckle" texrepeat="1 1" specular="0.1"/>
    <texture name="platform_checker" type="2d" builtin="checker" rgb1="0.52 0.52 0.50"
             rgb2="0.44 0.44 0.43" width="512" height="512"/>
    <material name="platform_checker" texture="platform_checker" texrepeat="6 5" specular="0.1"/>
    <texture name="platform_gradient" type="2d" builtin="gradient" rgb1="0.60 0.58 0.55"
             rgb2="0.30 0.31 0.33" width="256" height="256"/>
    <material name="platform_gradient" texture="platform_gradient" texrepeat="1 1" specular="0.2"/>
    <!-- More training surfaces ("train_wide" variant: the four above and these), none with the
         evaluation surface's grid lines: straight stripes, coarse blotches, a dark and a
         bright surface. -->
    <texture name="platform_stripes" type="2d" builtin="checker" rgb1="0.54 0.53 0.51"
             rgb2="0.40 0.40 0.41" width="256" height="256"/>
    <material name="platform_stripes" texture="platform_stripes" texrepeat="0.5 9" specular="0.1"/>
    <texture name="platform_blotches" type="2d" builtin="flat" mark="random" random="0.3"
             rgb1="0.48 0.47 0.45" rgb2="0.48 0.47 0.45" markrgb="0.36 0.35 0.34" width="48" height="48"/>
    <material name="platform_blotches" texture="platform_blotches" texrepeat="1 1" specular="0.1"/>
    <texture name="platform_dark" type="2d" builtin="flat" mark="random" random="0.01"
             rgb1="0.22 0.22 0.23" rgb2="0.22 0.22 0.23" markrgb="0.45 0.45 0.45" width="512" height="512"/>
    <material name="platform_dark" texture="platform_dark" texrepeat="1 1" specular="0.2"/>
    <texture name="platform_bright" type="2d" builtin="flat" mark="random" random="0.02"
             rgb1="0.80 0.79 0.76" rgb2="0.80 0.79 0.76" markrgb="0.62 0.62 0.60" width="512" height="512"/>
    <material name="platform_bright" texture="platform_bright" texrepeat="1 1" specular="0.1"/>
    <texture name="platform_eval" type="2d" builtin="flat" mark="cross" random="0.02"
             rgb1="0.47 0.48 0.50" rgb2="0.47 0.48 0.50" markrgb="0.30 0.30 0.32" width="512" height="512"/>
    <material name="platform_eval" texture="platform_eval" texrepeat="3 2" specular="0.15"/>
    <material name="metal" rgba="0.58 0.58 0.60 1" specular="0.7" shininess="0.7"/>
    <material name="camera" rgba="0.1 0.1 0.1 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.75 0.45 1.1" dir="-0.35 -0.45 -1" castshadow="true"
           diffuse="0.75 0.75 0.72" specular="0.3 0.3 0.3" cutoff="60" exponent="2"/>
    <light name="fill" pos="0.1 -0.6 0.9" dir="0.3 0.6 -1" castshadow="false"
           diffuse="0.25 0.25 0.27" specular="0 0 0"/>
    <geom name="floor" class="scene" type="plane" size="2 2 0.05" material="floor"/>

    <!-- platform: top surface at z = 0.05 -->
    <body name="platform" pos="0.40 0 0.025">
      <geom name="platform" class="scene" type="box" size="0.30 0.24 0.025" material="platform"/>
    </body>

    <!-- irregular metal block (the part), about 55 x 33 mm, 12 mm tall at its highest; a mocap
         body, so it can be moved at run time (MH5Sim.set_part_pose); its start pose is
         SimConfig.block_xy_yaw. Asymmetric in both axes so Rz is unambiguous. -->
    <body name="block" mocap="true" pos="0.40 0 0.05">
      <geom name="block_body" class="scene" type="box" pos="0 0 0.004" size="0.0275 0.0165 0.004" material="metal"/>
      <geom name="block_step" class="scene" type="box" pos="-0.014 0.003 0.010" size="0.0135 0.0135 0.002" material="metal"/>
      <geom name="block_boss" class="scene" type="cylinder" pos="0.016 -0.006 0.009" size="0.0065 0.003" material="metal"/>
      <geom name="block_rib" class="scene" type="box" pos="0.010 0.011 0.009" size="0.012 0.003 0.001" euler="0 0 0.35" material="metal"/>
      <geom name="block_chamfer" class="scene" type="box" pos="0.025 0.013 0.004" size="0.006 0.006 0.0041" euler="0 0 0.785" material="metal"/>
    </body>

    <!-- distractor objects for domain randomisation, parked under the floor until
         MH5Sim.randomize_scene puts some of them on the platform -->
    <body name="distractor_0" mocap="true" pos="0 0 -1">
      <geom class="scene" type="capsule" size="0.004 0.018" euler="0 1.5708 0" pos="0 0 0.004" rgba="0.35 0.33 0.30 1"/>
    </body>
    <body name="distractor_1" mocap="true" pos="0 0 -1">
      <geom class="scene" type="cylinder" size="0.009 0.004" pos="0 0 0.004" rgba="0.35 0.33 0.30 1"/>
    </body>
    <body name="distractor_2" mocap="true" pos="0 0 -1">
      <geom class="scene" type="box" size="0.012 0.007 0.005" pos="0 0 0.005" rgba="0.35 0.33 0.30 1"/>
    </body>
    <body name="distractor_3" mocap="true" pos="0 0 -1">
      <geom class="scene" type="capsule" size="0.002 0.045" euler="0 1.5708 0" pos="0 0 0.002" rgba="0.35 0.33 0.30 1"/>
    </body>
    <body name="distractor_4" mocap="true" pos="0 0 -1">
      <geom class="scene" type="sphere" size="0.006" pos="0 0 0.006" rgba="0.35 0.33 0.30 1"/>
    </body>

    <body name="base_link">
      <geom name="base" class="link" type="cylinder" pos="0 0 0.09" size="0.11 0.09" mass="9.3"/>
      <body name="link_1" pos="0 0 0.330" gravcomp="1">
        <joint name="joint_1" class="link" axis="0 0 1" range="-2.9671 2.9671" actuatorfrcrange="-215.6 215.6"/>
        <geom name="link_1" class="link" type="cylinder" pos="0 0 -0.12" size="0.085 0.12" mass="4.7"/>
        <body name="link_2" pos="0.088 0 0" gravcomp="1">
          <joint name="joint_2" class="link" axis="0 1 0" range="-1.1345 2.6180" actuatorfrcrange="-176.4 176.4"/>
          <geom name="link_2" class="link" type="capsule" fromto="0 0 0 0 0 0.310" size="0.055" mass="6.5"/>
          <body name="link_3" pos="0 0 0.310" gravcomp="1">
            <joint name="joint_3" class="link" axis="0 -1 0" range="-1.2217 3.3161" actuatorfrcrange="-76.8 76.8"/>
            <geom name="link_3" class="link" type="capsule" fromto="-0.03 0 0.02 0.05 0 0.04" size="0.05" mass="3.4"/>
            <body name="link_4" pos="0 0 0.040" gravcomp="1">
              <joint name="joint_4" class="link" axis="-1 0 0" range="-3.3161 3.3161" actuatorfrcrange="-44.7 44.7"/>
              <geom name="link_4" class="link" type="capsule" fromto="0.05 0 0 0.27 0 0" size="0.04" mass="2.5"/>
              <body name="link_5" pos="0.305 0 0" gravcomp="1">
                <joint name="joint_5" class="link" axis="0 -1 0" range="-2.3562 2.3562" actuatorfrcrange="-18 18"/>
                <geom name="link_5" class="link" type="capsule" fromto="0 -0.03 0 0 0.03 0" size="0.032" mass="0.56"/>
                <body name="link_6" pos="0.080 0 0" gravcomp="1">
                  <joint name="joint_6" class="link" axis="-1 0 0" range="-6.2832 6.2832" actuatorfrcrange="-18 18"/>
                  <geom name="link_6" class="link" type="cylinder" fromto="-0.03 0 0 0 0 0" size="0.03" mass="0.06"
                        rgba="0.6 0.6 0.6 1"/>
                  <site name="flange" pos="0 0 0"/>
                  <!-- camera body: 55 mm long housing ahead of the flange; the optical centre is
                       0.06 m beyond the flange along the tool axis -->
                  <geom name="camera_housing" class="link" type="box" pos="0.0275 0 0.035"
                        size="0.0275 0.02 0.015" material="camera" mass="0.15"/>
                  <site name="camera_optical_frame" pos="0.06 0 0" xyaxes="0 -1 0 0 0 -1"/>
                  <camera name="eye_in_hand" pos="0.06 0 0" xyaxes="0 -1 0 0 0 1" fovy="45"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- PD tracking with velocity feed-forward: force = kp (q_ref - q) + kv (qd_ref - qd) -->
  <actuator>
    <position name="joint_1_pos" joint="joint_1" kp="4000"/>
    <position name="joint_2_pos" joint="joint_2" kp="4000"/>
    <position name="joint_3_pos" joint="joint_3" kp="3000"/>
    <position name="joint_4_pos" joint="joint_4" kp="800"/>
    <position name="joint_5_pos" joint="joint_5" kp="800"/>
    <position name="joint_6_pos" joint="joint_6" kp="500"/>
    <velocity name="joint_1_vel" joint="joint_1" kv="250"/>
    <velocity name="joint_2_vel" joint="joint_2" kv="250"/>
    <velocity name="joint_3_vel" joint="joint_3" kv="180"/>
    <velocity name="joint_4_vel" joint="joint_4" kv="40"/>
    <velocity name="joint_5_vel" joint="joint_5" kv="40"/>
    <velocity name="joint_6_vel" joint="joint_6" kv="25"/>
  </actuator>
</mujoco>
