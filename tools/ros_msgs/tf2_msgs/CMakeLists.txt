# tf2_msgs for the pip route (tools/build_ros_msgs.sh): the interfaces of ROS 2 Jazzy's
# tf2_msgs (ros2/geometry2, BSD-3-Clause), field for field, so the type hashes and the wire
# format equal the real package's and tf2_ros / tf2_echo / RViz on a ROS install interoperate.
# Never install it over a ROS install: there the real tf2_msgs is already present.
cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TF2Error.msg"
  "msg/TFMessage.msg"
  "srv/FrameGraph.srv"
  "action/LookupTransform.action"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
