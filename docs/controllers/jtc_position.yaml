# joint_trajectory_controller (ROS 2 Jazzy) for biped_planner's trajectories, POSITION command interface.
# Start biped_planner_node with:
#   -p trajectory_efforts:=false -p controller_command_interfaces:="[position]"
#   (-p trajectory_accelerations:=true keeps quintic splines; false gives cubic ones from positions+velocities)
#   -p controller_topic:=/biped_trajectory_controller/joint_trajectory   # optional: see "late controller" below
# JTC rejects efforts without an effort command interface, hence trajectory_efforts:=false.
controller_manager:
  ros__parameters:
    update_rate: 500  # Hz
    biped_trajectory_controller:
      type: joint_trajectory_controller/JointTrajectoryController

biped_trajectory_controller:
  ros__parameters:
    joints: [left_hip, left_knee, left_ankle, right_hip, right_knee, right_ankle]
    command_interfaces: [position]
    state_interfaces: [position, velocity]
    # JTC's default: a walk (~/plan_walk) starts and ends at rest. A ~/plan_gait trajectory (periodic steps)
    # ends moving; to run those, set true (else: "Velocity of last trajectory point ... is not zero").
    allow_nonzero_velocity_at_trajectory_end: false
    interpolation_method: splines
    allow_partial_joints_goal: false
    # Hold the last commanded point if no new trajectory arrives; for continuous walking send the next
    # plan (or a multi-step one, num_steps) before the current one ends.
    cmd_timeout: 0.0
    constraints:
      # The action interface checks these at the end; the end state is moving, so no stopped test.
      stopped_velocity_tolerance: 0.0
      goal_time: 0.0
