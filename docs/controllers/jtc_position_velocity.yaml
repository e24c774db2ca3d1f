# joint_trajectory_controller (ROS 2 Jazzy) for biped_planner's trajectories, POSITION + VELOCITY command
# interfaces (the velocities are commanded as feed-forward alongside the positions).
# Start biped_planner_node with:
#   -p trajectory_efforts:=false -p trajectory_velocities:=true \
#   -p controller_command_interfaces:="[position, velocity]"
controller_manager:
  ros__parameters:
    update_rate: 500  # Hz
    biped_trajectory_controller:
      type: joint_trajectory_controller/JointTrajectoryController

biped_trajectory_controller:
  ros__parameters:
    joints: [left_hip, left_knee, left_ankle, right_hip, right_knee, right_ankle]
    command_interfaces: [position, velocity]
    state_interfaces: [position, velocity]
    # JTC's default: a walk (~/plan_walk) starts and ends at rest. A ~/plan_gait trajectory (periodic steps)
    # ends moving; to run those, set true (else: "Velocity of last trajectory point ... is not zero").
    allow_nonzero_velocity_at_trajectory_end: false
    interpolation_method: splines
    allow_partial_joints_goal: false
    constraints:
      stopped_velocity_tolerance: 0.0
      goal_time: 0.0
