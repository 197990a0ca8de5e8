<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <!-- The interfaces of ROS 2 Jazzy's tf2_msgs (ros2/geometry2, BSD-3-Clause), built only on
       the pip route, where no wheel of it exists (tools/build_ros_msgs.sh). -->
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>Messages and services of tf2 (TFMessage, TF2Error, FrameGraph, LookupTransform), for the pip route of cnn_ibvs_ros.</description>
  <maintainer email="maintainers@cnn-ibvs-ros.invalid">cnn_ibvs_ros maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>builtin_interfaces</depend>
  <depend>geometry_msgs</depend>
  <depend>action_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
