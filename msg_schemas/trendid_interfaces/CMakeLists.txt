cmake_minimum_required(VERSION 3.16)
project(trendid_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/GraspPrediction.msg"
  "msg/TrendState.msg"
  "msg/LotChange.msg"
  "msg/LotRecord.msg"
  "msg/LotStart.msg"
  "msg/PackStatus.msg"
  "srv/LoadModel.srv"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
