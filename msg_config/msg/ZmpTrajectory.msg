# Zero-moment point of a planned gait, sampled on the trajectory's time grid.
# x positions (m) in header.frame_id: x forward, origin at the first support heel at toe-off.
std_msgs/Header header
builtin_interfaces/Duration[] time_from_start
float64[] zmp_x                 # ZMP of eq. 21 (m)
float64[] zmp_desired_x         # desired ZMP reference (m)
float64[] support_min_x         # rear end of the support polygon (m)
float64[] support_max_x         # front end of the support polygon (m)
uint8[] phase                   # index into phase_names, per sample
string[] phase_names            # e.g. ["SSP", "DSP1", "DSP2"]
# Ground reaction on each foot (sum over its contact points), per sample (N); zero when in the air.
float64[] left_foot_force_x
float64[] left_foot_force_z
float64[] right_foot_force_x
float64[] right_foot_force_z
# Ground reaction at each contact point (heel and toe of each foot), per sample (N), zero off contact:
# the centre of pressure of every phase follows from these and the points' x positions.
float64[] left_heel_force_x
float64[] left_heel_force_z
float64[] left_toe_force_x
float64[] left_toe_force_z
float64[] right_heel_force_x
float64[] right_heel_force_z
float64[] right_toe_force_x
float64[] right_toe_force_z
# The base motion these forces act on, per sample: base_link (the hip, the torso's pitch about +y, as in the base
# pose stream) x and z rates (m/s), pitch rate (rad/s), and their accelerations (m/s^2, rad/s^2). With the joint
# trajectory's positions, rates and accelerations it is the whole motion an inverse dynamics needs.
float64[] base_velocity_x
float64[] base_velocity_z
float64[] base_pitch_rate
float64[] base_acceleration_x
float64[] base_acceleration_z
float64[] base_pitch_acceleration
float64 friction_coefficient    # mu of the friction cones the plan respects
float64 transition_margin       # ZMP margin at the DSP -> SSP switch (m), negative outside
float64 min_margin              # smallest ZMP margin over the step (m)
