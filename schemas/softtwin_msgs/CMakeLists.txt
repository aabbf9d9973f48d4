cmake_minimum_required(VERSION 3.8)
project(softtwin_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

# Every file in msg/ must be listed here (a test checks it).
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ArmaturePose.msg"
  "msg/Curvature.msg"
  "msg/MarkerSet.msg"
  "msg/MeshTopology.msg"
  "msg/MeshVertices.msg"
  "msg/SensorFrame.msg"
  "msg/Spline.msg"
  "msg/StageDiagnostics.msg"
  DEPENDENCIES builtin_interfaces std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
