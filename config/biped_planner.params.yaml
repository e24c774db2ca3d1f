# biped_planner_node parameters, with their defaults (biped_planner/ros/params.py; README "Parameters").
# Use: ros2 run biped_planner biped_planner_node --ros-args --params-file config/biped_planner.params.yaml
# or   ros2 launch biped_planner biped_planner.launch.py params_file:=<this file, edited>
# "read at start-up": changing it later with `ros2 param set` is refused. tests/test_launch.py checks that this
# file lists exactly the parameters the node declares, with the same defaults.
biped_planner:
  ros__parameters:
    planner_yaml: ""                  # path; a planner.yaml to load instead of the packaged one ("" = packaged; read at start-up)
    joint_names: [left_hip, left_knee, left_ankle, right_hip, right_knee, right_ankle]  # names; read only
    first_support_leg: left           # left | right: SSP support leg of the first step; legs alternate
    frame_id: world                   # frame of the ZMP, markers and base pose (origin at the first support heel)
    sample_rate_hz: 100.0             # Hz; trajectory / JointState rate of a plan (>= 10 samples per step)
    walk_sample_rate_hz: 200.0        # Hz; the same for a walk (planner.yaml walk.sample_rate_hz)
    num_steps: 1                      # steps; per trajectory (legs swap each step), 1..50
    weight: 0.5                       # 1 (dimensionless, [0, 1]); default w of eq. 32
    clearance_height_m: 0.055         # m; default swing clearance h of eq. 26
    profile: robust                   # paper | robust: default constraint profile
    max_solve_time_s: 120.0           # s; IPOPT wall-time limit, all refinement rounds (read at start-up)
    max_iterations: 3000              # iterations; IPOPT limit per solve (read at start-up)
    intervals_per_phase: 20           # intervals; Hermite-Simpson intervals per phase of the first mesh (read at start-up)
    mesh_refinement_rounds: -1        # rounds; after the first mesh (-1: planner.yaml; read at start-up)
    record_bags: true                 # bool; record every plan as a bag
    bag_dir: bags                     # path; folder the bags land in (must be writable)
    warm_up: true                     # bool; build the NLPs at start-up, in the background (read at start-up)
    warm_up_profiles: all             # all | comma-separated profiles the warm-up builds NLPs for (read at start-up)
    library_dir: default              # path | default | none: gait library loaded at start-up
    library_predictor: true           # bool; start near an entry from its predicted optimum (sensitivities)
    trajectory_velocities: true       # bool; joint velocities (rad/s) in the trajectory points
    trajectory_accelerations: true    # bool; joint accelerations (rad/s^2) in the trajectory points
    trajectory_efforts: true          # bool; feed-forward torques (N m) in the trajectory points
    controller_command_interfaces: [position, effort]  # JTC command interfaces the trajectory is checked against
    controller_topic: ""              # topic; also send every plan there ("" = off; read at start-up)
    preview: false                    # bool; play the last plan's /joint_states and base pose in a loop
    unique_name_check_s: 1.0          # s; look this long for a node of the same name at start-up (0: no check)
    measured_joint_states_topic: /joint_states  # topic; measured joints for PlanWalk use_measured_state (read at start-up)
    measured_odometry_topic: odom     # topic; measured base (nav_msgs/Odometry) for use_measured_state (read at start-up)
    measured_state_max_age_s: 0.1     # s; an older measured state is refused (INVALID_REQUEST)
