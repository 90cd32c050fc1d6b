cmake_minimum_required(VERSION 3.16)
project(contarm_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(nav_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TendonCommand.msg"
  "msg/ArmEvent.msg"
  "msg/Obstacle.msg"
  "msg/PathSpec.msg"
  "srv/ForwardKinematics.srv"
  "srv/InverseKinematics.srv"
  "srv/PlanPath.srv"
  "action/TrackPath.action"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs nav_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
