# joint_trajectory_controller (ROS 2 Jazzy) for biped_planner's trajectories, EFFORT command interface.
# JTC closes a PID loop per joint on the position / velocity error and adds the trajectory's effort
# (the planned inverse-dynamics torque) as feed-forward. Start biped_planner_node with:
#   -p trajectory_efforts:=true -p controller_command_interfaces:="[effort]"
# ([position, effort] is also valid JTC: positions commanded, efforts as feed-forward; that is the node's default
# claim, controller_command_interfaces:="[position, effort]".)
controller_manager:
  ros__parameters:
    update_rate: 1000  # Hz
    biped_trajectory_controller:
      type: joint_trajectory_controller/JointTrajectoryController

biped_trajectory_controller:
  ros__parameters:
    joints: [left_hip, left_knee, left_ankle, right_hip, right_knee, right_ankle]
    command_interfaces: [effort]
    state_interfaces: [position, velocity]  # required by JTC with an effort command interface
    # JTC's default: a walk (~/plan_walk) starts and ends at rest. A ~/plan_gait trajectory (periodic steps)
    # ends moving; to run those, set true (else: "Velocity of last trajectory point ... is not zero").
    allow_nonzero_velocity_at_trajectory_end: false
    interpolation_method: splines
    allow_partial_joints_goal: false
    constraints:
      stopped_velocity_tolerance: 0.0
      goal_time: 0.0
    # Feedback around the feed-forward torque; tune for the hardware (N m / rad, N m s / rad).
    gains:
      left_hip:    {p: 200.0, d: 10.0, i: 0.0}
      left_knee:   {p: 200.0, d: 10.0, i: 0.0}
      left_ankle:  {p: 100.0, d: 5.0, i: 0.0}
      right_hip:   {p: 200.0, d: 10.0, i: 0.0}
      right_knee:  {p: 200.0, d: 10.0, i: 0.0}
      right_ankle: {p: 100.0, d: 5.0, i: 0.0}
