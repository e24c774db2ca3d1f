# Metrics, solver statistics and verification figures of one planned step. SI units.
std_msgs/Header header
string gait_type
float64 speed                   # average forward speed (m/s)
float64 step_length             # heel-to-heel step length (m)
float64 weight                  # w of eq. 32
float64 clearance               # swing clearance h (m)
float64 period                  # step period T (s)
float64 t_dsp1                  # duration of DSP subphase 1 (s)
float64 transition_margin       # ZMP margin at the DSP -> SSP switch (m)
float64 min_margin              # smallest ZMP margin over the step (m)
float64 energy                  # mechanical work, integral of sum |u_i * joint rate_i| dt (J)
float64 torque_squared          # integral of sum u_i^2 dt (N^2 m^2 s)
float64 cost_of_transport       # energy / (m g step_length)
float64 peak_torque             # (N m)
float64 hip_height_min          # (m)
float64 hip_height_max          # (m)
float64 zmp_tracking_rms        # RMS of ZMP - ZMP_des (m)
string solver_status            # IPOPT return status
uint32 iterations
float64 solve_time              # (s)
float64 build_time              # one-time NLP build (s)
uint32 num_variables
uint32 num_constraints
float64 objective
float64 max_dynamics_residual   # relative, on the dense resampling (10x the collocation grid)
float64 max_constraint_violation  # at the collocation points
float64 max_path_violation_between_points
float64 max_contact_drift       # (m)
float64 periodicity_error       # a walk's transient step (initiation, transition, termination): its boundary-state error
uint32[] intervals_per_phase    # Hermite-Simpson intervals of each phase, in phase order (the mesh used)
string profile                  # constraint profile the plan was solved with
# Every verification figure of the dense resampling (names as in the core's GaitPlan.verification).
string[] verification_names
float64[] verification_values
