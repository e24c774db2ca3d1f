cmake_minimum_required(VERSION 3.16)
project(biped_planner_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(trajectory_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PlanningErrorCode.msg"
  "msg/ZmpTrajectory.msg"
  "msg/GaitMetrics.msg"
  "msg/ResolvedPlanRequest.msg"
  "msg/WalkSegment.msg"
  "msg/ResolvedWalkRequest.msg"
  "srv/PlanGait.srv"
  "action/PlanGait.action"
  "srv/PlanWalk.srv"
  "action/PlanWalk.action"
  DEPENDENCIES builtin_interfaces std_msgs trajectory_msgs action_msgs
)

# Built from the PyPI wheels of ROS 2 Jazzy, the dependencies' imported targets point at the wheel
# builder's Python include folder (/opt/python/...); point them at this interpreter's instead.
# A full ROS install does not need this (the option is off by default).
option(BIPED_FIX_WHEEL_INCLUDES "Reset imported include dirs to this Python (PyPI wheels)" OFF)
if(BIPED_FIX_WHEEL_INCLUDES)
  find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
  get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
  foreach(_target ${_imported})
    get_target_property(_inc ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(_inc AND "${_inc}" MATCHES "/opt/python")
      list(FILTER _inc EXCLUDE REGEX "^/opt/python")
      list(APPEND _inc ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_inc}")
    endif()
  endforeach()
endif()

install(DIRECTORY config DESTINATION share/${PROJECT_NAME})
ament_export_dependencies(rosidl_default_runtime)
ament_package()
