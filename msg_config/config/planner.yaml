# Optimisation parameters: Liu et al. 2021 Table 2, plus the readings of shared/docs/paper-notes.md.
# SI units; fractions are dimensionless.
transcription:
  intervals_per_phase: 20        # Hermite-Simpson intervals per phase of the first mesh (paper: N = 20)
# Mesh refinement: after a solve, the dense verification figures of every interval decide the next mesh.
# Each phase's intervals are redistributed so that the predicted error is equal in all of them (error
# equidistribution, as ICLOCS2 / GPOPS-II do); a phase whose error cannot be met with its current count
# moves up the count ladder. Interval fractions are NLP parameters, so one NLP serves every mesh of a count.
mesh_refinement:
  max_rounds: 4                  # re-solves after the first mesh, at most
  count_factors: [1.0, 1.5, 2.0, 3.0, 4.0]  # interval counts a phase may take, x intervals_per_phase
  error_order: 3.0               # local error assumed ~ h^order when predicting a new mesh's error
  target_fraction: 0.3           # aim each interval's predicted error at this fraction of its threshold
  max_interval_growth: 2.0       # an interval may grow at most by this factor in one round
  min_improvement: 1.25          # stop after two rounds that do not divide the worst error by this (not the mesh)
  max_cached_nlps: 10            # NLPs kept per process, each ~0.2-0.5 GB; first meshes and the library's common
                                 # meshes (2 gaits x 2 profiles each) are never dropped, so 2 more are refined ones
  # A joint position or velocity limit the dense samples overshoot between collocation points (the interpolants
  # bulge past a bound held at the points): the next round tightens that family's NLP rows at the points by
  # backoff_factor x the overshoot (cumulative, at most the caps); the gate's limits are unchanged.
  backoff_factor: 2.0
  max_joint_position_backoff_rad: 0.05
  max_joint_velocity_backoff_rad_s: 0.5
# The verification gate: every answered plan meets these on the dense resampling of what is published
# (the Hermite-Simpson interpolants); a plan that fails them after refinement is VERIFICATION_FAILED.
verification:
  dense_samples_per_interval: 10         # dense grid: this many samples per collocation interval, and
  dense_max_spacing_s: 0.001             # never coarser than this (a 1 kHz controller sees no worse)
  dynamics_residual_rel: 1.0e-3          # |M qdd + h - S^T u - J_c^T lam| / largest generalized-force term
  force_tolerance_body_weights: 1.0e-3   # friction cones and unilateral contact forces (0.29 N here)
  distance_tolerance_m: 1.0e-4           # swing clearance curve, feet above the ground, landing cone
  joint_position_tolerance_rad: 1.0e-3   # joint position limits (robot.yaml, the URDF's limits)
  joint_velocity_tolerance_rad_s: 1.0e-2 # joint velocity limit (robot.yaml, the URDF's limit)
  effort_tolerance_n_m: 0.1              # joint effort limit (robot.yaml, the URDF's limit)
  zmp_outside_support_m: 1.0e-3          # ZMP outside its support polygon
  zmp_cop_gap_m: 1.0e-3                  # the ZMP of the motion (eq. 21) from the centre of pressure of the forces
  contact_drift_m: 1.0e-4                # a contact point's motion while it is held on the ground
  friction_ratio_min_normal_body_weights: 0.005  # each foot's |F_x| / (mu F_y) - 1 is checked where it carries
  friction_ratio_excess: 1.0e-3                  # more than this (1.4 N here): at most this (|F_x| <= 1.001 mu F_y)
  effort_residual_share: 1.0e-2         # the joint torques the published motion misses (the residual in the bag's
                                         # coordinates), per joint, / the step's peak effort of that joint kind
  periodicity: 1.0e-6                    # |state at the step end - state at the step start| (rad, rad/s)
  collocation_violation: 1.0e-6          # every NLP constraint and bound at the collocation points
timing:
  dsp_fraction: 0.25             # T_DSP / T: Table 2, 0.2 s of 0.8 s (the text's 20 % loses to the table)
  dsp1_fraction_bounds: [0.5, 0.8]  # T_DSP1 / T_DSP: Table 2, [0.1, 0.16] s of 0.2 s
objective:
  weight: 0.5                    # w of eq. 32; 0.5 gives eq. 23's balance
  # A request that names no weight, where no plan at `weight` passes the gate, is planned at these weights in
  # order (by continuation from the nearest library entry; the answer's request says which). Less ZMP tracking
  # lets slow and long steps pass: docs/feasibility.md, "Several of these gate refusals are the objective's".
  fallback_weights: [0.9]
  k_zmp: 1.0e4                   # k_zmp of eq. 23 / 32
  tanh_alpha_m: 0.01             # alpha of eq. 22
zmp_reference:
  # ZMP_des is piecewise linear in time: at heel strike it sits on the rear (old support) toe, the only
  # point common to both support polygons; at the DSP -> SSP switch it sits at this fraction along the
  # intersection of the two support polygons (for the two-phase gait that intersection is the heel point).
  transition_fraction: 0.333
contact:
  friction_coefficient: 0.7      # mu of eq. 25 (not given by the paper); the verification gate checks this
  # The NLP's cones use mu x (1 - this) at the collocation points, so the quadratic force interpolants stay
  # inside the true cone between them (constraint back-off; the gate's friction check uses mu itself).
  friction_backoff_fraction: 0.02
  # Every contact carries at least this normal load at the collocation points (0.58 N here), so the normal
  # force stays >= 0 between them (the gate checks >= 0 within its tolerance).
  min_normal_force_body_weights: 0.002
swing:
  clearance_height_m: 0.055      # h of eq. 26
# Constraint profiles: "paper" is the paper's NLP (docs/results.md reproduces it); "robust" adds what
# closed-loop simulation showed to matter (docs/robustness.md). A request names one (field `profile`);
# `default` is used when it does not: robust, the plans that walk. The paper reproduction, the benchmark,
# the sweep and the feasibility map ask for "paper" themselves.
profiles:
  default: robust
  robust:
    landing_cone_rate_1_s: 20.0          # swing heel |horizontal speed| <= this x its height (1/s) ...
    landing_cone_from_ssp_fraction: 0.5  # ... from this fraction of the SSP to heel strike
# Box bounds on the decision variables (also the region of the paper's random initial guesses).
bounds:
  foot_angle_rad: [-1.0, 1.0]          # sole orientation, heel -> toe, from the horizontal (CCW)
  leg_angle_offset_rad: [-1.2, 1.2]    # tibia / femur direction (distal -> proximal) minus pi/2
  torso_angle_offset_rad: [-0.5, 0.5]  # torso direction (hip -> top) minus pi/2
  angular_rate_rad_s: 15.0
  angular_acceleration_rad_s2: 400.0
  contact_force_body_weights: 4.0      # |contact force component| / (total mass * g)
# Requests outside the reachable region are refused before any solve (UNREACHABLE). The region is measured.
# Each profile's rows (region_by_profile.<profile>) come from its continuation map, `biped-planner library
# map --profile P --doc docs` (docs/feasibility.md for the default profile, docs/feasibility_<profile>.md for
# the others: a grid over step 0.1-0.7 m x speed 0.05-1.5 m/s, each point
# from a library entry or by continuation from its verified neighbours, judged by the verification gate);
# per gait and grid step length, the longest run of verified
# speeds as [step length (m), slowest, fastest speed (m/s)], linear between the step lengths. `region`: a
# profile without rows of its own (the earlier cold 8 x 8 map's).
# The box covers every row (its step periods: those of the verified points inside the rows); the rows
# decide. refused_by_profile: the map's refused points [step length (m), speed (m/s), binding constraint],
# cited by an UNREACHABLE message (the refused point nearest the request). fallback_by_profile: the points
# verified only at a fallback objective weight [step length (m), speed (m/s), weight]: a request naming no
# weight that is nearer one of them than any library entry tries that weight's continuation right after
# its library start, before the default weight's (library.map_weight_hint). Written by
# biped_planner/analysis/feasibility.py (reachable_section); do not edit by hand.
reachable:
  step_length_m: [0.1, 0.7]
  speed_m_s: [0.05, 1.5]
  step_period_s: [0.13, 3.167]
  clearance_height_m: [0.0, 0.5]    # coarse: the solver is the judge of what the leg can lift
  region:
    two_phase:
      - [0.2214, 0.2714, 1.3]
      - [0.2929, 0.2714, 0.4429]
      - [0.3643, 0.4429, 1.3]
      - [0.4357, 0.4429, 0.9571]
      - [0.5071, 0.6143, 1.3]
      - [0.5786, 0.9571, 1.1286]
      - [0.65, 0.7857, 0.7857]
    three_phase:
      - [0.2214, 0.2714, 1.3]
      - [0.2929, 0.6143, 1.3]
      - [0.3643, 0.4429, 1.1286]
      - [0.4357, 0.4429, 0.7857]
      - [0.5071, 0.4429, 0.7857]
      - [0.5786, 0.4429, 1.3]
      - [0.65, 0.4429, 0.4429]
  region_by_profile:
    paper:
      two_phase:
        - [0.1, 0.05, 0.7667]
        - [0.15, 0.05, 1.0333]
        - [0.2056, 0.1, 1.3]
        - [0.2611, 0.1, 1.5]
        - [0.3167, 0.1, 1.5]
        - [0.3722, 0.2333, 1.5]
        - [0.4278, 0.2333, 1.5]
        - [0.4833, 0.2333, 1.5]
        - [0.5389, 0.3667, 1.5]
        - [0.5944, 0.3667, 1.5]
        - [0.65, 0.3667, 1.5]
        - [0.7, 0.3667, 1.5]
      three_phase:
        - [0.1, 0.05, 0.7667]
        - [0.15, 0.05, 1.0333]
        - [0.2056, 0.1, 1.3]
        - [0.2611, 0.1, 1.5]
        - [0.3167, 0.1, 1.5]
        - [0.3722, 0.2333, 1.5]
        - [0.4278, 0.2333, 1.5]
        - [0.4833, 0.2333, 1.5]
        - [0.5389, 0.2333, 1.5]
        - [0.5944, 0.2333, 1.5]
        - [0.65, 0.2333, 1.5]
        - [0.7, 0.3667, 1.5]
    robust:
      two_phase:
        - [0.1, 0.05, 0.6333]
        - [0.15, 0.05, 0.9]
        - [0.2056, 0.1, 1.0333]
        - [0.2611, 0.1, 1.1667]
        - [0.3167, 0.1, 1.3]
        - [0.3722, 0.2333, 1.3]
        - [0.4278, 0.2333, 1.3]
        - [0.4833, 0.2333, 1.5]
        - [0.5389, 0.3189, 1.5]
        - [0.5944, 0.3667, 1.3]
        - [0.65, 0.3667, 1.5]
        - [0.7, 0.3667, 1.3]
      three_phase:
        - [0.1, 0.05, 0.6333]
        - [0.15, 0.05, 0.9]
        - [0.2056, 0.1, 1.0333]
        - [0.2611, 0.1, 1.1667]
        - [0.3167, 0.1, 1.1667]
        - [0.3722, 0.1764, 1.5]
        - [0.4278, 0.2029, 1.5]
        - [0.4833, 0.2333, 1.3]
        - [0.5389, 0.2333, 1.3]
        - [0.5944, 0.3189, 1.5]
        - [0.65, 0.3667, 1.5]
        - [0.7, 0.3667, 1.5]
  refused_by_profile:
    paper:
      two_phase:
        - [0.1, 0.9, "swing clearance"]
        - [0.1, 1.0333, "swing clearance"]
        - [0.15, 1.1667, "swing clearance"]
        - [0.15, 1.3, "friction cone"]
        - [0.2056, 0.05, "joint position limit"]
        - [0.2056, 1.5, "swing clearance"]
        - [0.2611, 0.05, "contact drift"]
        - [0.3167, 0.05, "ZMP in the support polygon"]
        - [0.3722, 0.1, "contact drift"]
        - [0.4278, 0.1, "ZMP in the support polygon"]
        - [0.4833, 0.1, "joint position limit"]
        - [0.5389, 0.2333, "contact drift"]
        - [0.5944, 0.2333, "contact drift"]
        - [0.65, 0.2333, "contact drift"]
        - [0.7, 0.2333, "contact drift"]
      three_phase:
        - [0.1, 0.9, "swing clearance"]
        - [0.1, 1.0333, "swing clearance"]
        - [0.15, 1.1667, "swing clearance"]
        - [0.15, 1.3, "swing clearance"]
        - [0.2056, 0.05, "joint position limit"]
        - [0.2056, 1.5, "DSP duration bounds"]
        - [0.2611, 0.05, "swing clearance"]
        - [0.3167, 0.05, "swing clearance"]
        - [0.3722, 0.1, "contact drift"]
        - [0.4278, 0.1, "contact drift"]
        - [0.4833, 0.1, "segment angle bounds / hip height"]
        - [0.5389, 0.1, "segment angle bounds / hip height"]
        - [0.5944, 0.1, "segment angle bounds / hip height"]
        - [0.65, 0.1, "segment angle bounds / hip height"]
        - [0.7, 0.2333, "contact drift"]
    robust:
      two_phase:
        - [0.1, 0.7667, "swing clearance"]
        - [0.1, 0.9, "friction cone"]
        - [0.15, 1.0333, "swing clearance"]
        - [0.15, 1.1667, "swing clearance"]
        - [0.15, 1.3, "swing clearance"]
        - [0.2056, 0.05, "contact drift"]
        - [0.2056, 1.1667, "landing cone"]
        - [0.2056, 1.3, "swing clearance"]
        - [0.2611, 0.05, "ZMP in the support polygon"]
        - [0.2611, 1.3, "swing clearance"]
        - [0.3167, 0.05, "contact drift"]
        - [0.3167, 1.5, "ZMP in the support polygon"]
        - [0.3722, 0.1, "contact drift"]
        - [0.3722, 1.5, "landing cone"]
        - [0.4278, 0.1, "joint position limit"]
        - [0.4278, 1.5, "ZMP in the support polygon"]
        - [0.4833, 0.1, "contact drift"]
        - [0.5389, 0.1, "joint position limit"]
        - [0.5389, 0.2333, "segment angle bounds / hip height"]
        - [0.5389, 0.2773, "dynamics residual / mesh"]
        - [0.5944, 0.1, "segment angle bounds / hip height"]
        - [0.5944, 0.2333, "segment angle bounds / hip height"]
        - [0.5944, 1.5, "friction cone"]
        - [0.65, 0.1, "contact drift"]
        - [0.65, 0.2333, "segment angle bounds / hip height"]
        - [0.7, 0.2333, "contact drift"]
        - [0.7, 1.5, "landing cone"]
      three_phase:
        - [0.1, 0.7667, "swing clearance"]
        - [0.1, 0.9, "friction cone"]
        - [0.15, 1.0333, "swing clearance"]
        - [0.15, 1.1667, "swing clearance"]
        - [0.15, 1.3, "swing clearance"]
        - [0.2056, 0.05, "unilateral contact / minimum normal load"]
        - [0.2056, 1.1667, "swing clearance"]
        - [0.2056, 1.3, "swing clearance"]
        - [0.2611, 0.05, "landing cone"]
        - [0.2611, 1.3, "landing cone"]
        - [0.3167, 0.05, "ZMP in the support polygon"]
        - [0.3167, 1.3, "landing cone"]
        - [0.3167, 1.5, "ZMP in the support polygon"]
        - [0.3722, 0.1, "contact drift"]
        - [0.4278, 0.1, "joint position limit"]
        - [0.4278, 0.1764, "joint position limit"]
        - [0.4833, 0.1, "contact drift"]
        - [0.4833, 0.2029, "joint position limit"]
        - [0.4833, 1.5, "friction cone"]
        - [0.5389, 0.1, "segment angle bounds / hip height"]
        - [0.5389, 1.5, "friction cone"]
        - [0.5944, 0.1, "segment angle bounds / hip height"]
        - [0.5944, 0.2333, "segment angle bounds / hip height"]
        - [0.5944, 0.2773, "contact drift"]
        - [0.65, 0.1, "joint position limit"]
        - [0.65, 0.2333, "contact drift"]
        - [0.7, 0.2333, "contact drift"]
  fallback_by_profile:
    paper:
      two_phase:
        - [0.2611, 0.1, 0.9]
        - [0.3167, 0.1, 0.9]
        - [0.3167, 0.2333, 0.9]
        - [0.3167, 0.9, 0.9]
        - [0.3722, 1.0333, 0.9]
        - [0.3722, 1.1667, 0.9]
        - [0.4278, 0.2333, 0.9]
        - [0.4833, 0.2333, 0.9]
        - [0.5389, 1.0333, 0.9]
        - [0.5944, 0.7667, 0.9]
        - [0.5944, 1.0333, 0.9]
        - [0.65, 0.3667, 0.9]
        - [0.65, 0.5, 0.9]
        - [0.65, 0.7667, 0.9]
        - [0.7, 0.3667, 0.9]
        - [0.7, 0.5, 0.9]
        - [0.7, 0.6333, 0.9]
        - [0.7, 1.0333, 0.9]
        - [0.7, 1.1667, 0.9]
        - [0.7, 1.3, 0.9]
        - [0.7, 1.5, 0.9]
      three_phase:
        - [0.1, 0.05, 0.9]
        - [0.1, 0.1, 0.9]
        - [0.1, 0.2333, 0.9]
        - [0.1, 0.5, 0.9]
        - [0.15, 0.05, 0.9]
        - [0.2611, 0.1, 0.9]
        - [0.2611, 1.1667, 0.9]
        - [0.2611, 1.3, 0.9]
        - [0.3167, 0.1, 0.9]
        - [0.3167, 1.5, 0.9]
        - [0.4278, 0.2333, 0.9]
        - [0.5944, 0.2333, 0.9]
        - [0.5944, 0.3667, 0.9]
        - [0.5944, 0.5, 0.9]
        - [0.5944, 0.7667, 0.9]
        - [0.65, 0.2333, 0.9]
        - [0.65, 0.5, 0.9]
        - [0.65, 0.6333, 0.9]
        - [0.65, 0.7667, 0.9]
        - [0.7, 0.9, 0.9]
    robust:
      two_phase:
        - [0.15, 0.05, 0.9]
        - [0.2056, 0.1, 0.9]
        - [0.2611, 0.1, 0.9]
        - [0.2611, 1.0333, 0.9]
        - [0.3167, 0.1, 0.9]
        - [0.3167, 1.0333, 0.9]
        - [0.3722, 0.2333, 0.9]
        - [0.3722, 1.0333, 0.9]
        - [0.4278, 0.2333, 0.9]
        - [0.4833, 0.2333, 0.9]
        - [0.4833, 0.7667, 0.9]
        - [0.5389, 1.0333, 0.9]
        - [0.5389, 1.1667, 0.9]
        - [0.5944, 0.5, 0.9]
        - [0.5944, 1.0333, 0.9]
        - [0.65, 0.3667, 0.9]
        - [0.65, 0.6333, 0.9]
        - [0.65, 0.7667, 0.9]
        - [0.65, 0.9, 0.9]
        - [0.65, 1.1667, 0.9]
        - [0.65, 1.5, 0.9]
        - [0.7, 0.3667, 0.9]
        - [0.7, 0.6333, 0.9]
        - [0.7, 0.7667, 0.9]
        - [0.7, 1.0333, 0.9]
      three_phase:
        - [0.1, 0.05, 0.9]
        - [0.1, 0.1, 0.9]
        - [0.1, 0.2333, 0.9]
        - [0.1, 0.3667, 0.9]
        - [0.1, 0.5, 0.9]
        - [0.2611, 0.1, 0.9]
        - [0.2611, 1.1667, 0.9]
        - [0.3167, 0.1, 0.9]
        - [0.3722, 1.5, 0.9]
        - [0.4833, 0.2333, 0.9]
        - [0.4833, 1.3, 0.9]
        - [0.5944, 1.3, 0.9]
        - [0.5944, 1.5, 0.9]
        - [0.65, 0.5, 0.9]
        - [0.65, 0.6333, 0.9]
        - [0.65, 0.7667, 0.9]
        - [0.7, 0.3667, 0.9]
        - [0.7, 0.7667, 0.9]
        - [0.7, 0.9, 0.9]
        - [0.7, 1.1667, 0.9]
# Walks (biped-planner walk, ~/plan_walk): standing phases of a walk's first and last step, request limits.
walk:
  stand_duration_s: [0.3, 1.2]      # a standing phase (both feet flat side by side) lasts this long (s)
  max_segments: 16
  max_steps_per_segment: 100
  max_change_per_transition: 0.35   # speed and step length change per transient step, of the larger value
  smoothing_weight: 10.0            # transient steps: weight of the squared point-to-point changes of forces, torques, accelerations
  standing_knee_flexion_min_rad: 0.15   # both knees bent at least this much while standing (rad)
  termination_step_fraction: 0.5       # the last step lands this fraction of a step length ahead (0: side by side)
  max_start_stop_speed_m_s: 0.55       # start into / stop from periodic walking at most this fast (m/s)
  max_stop_step_length_m: 0.45         # stop from periodic steps at most this long (m)
  termination_stand_duration_s: [1.2, 1.5]  # the standing phase that ends a walk (s): the CoM settles
  max_transition_splits: 2             # a failing transition is split at a periodic state half-way, this often
  max_grid_tolerance: 0.1              # a walk request's grid_tolerance is at most this (relative)
  start_stop_via_stored_gait: true     # start / stop through the nearest stored gait (docs/walking.md)
  sample_rate_hz: 200.0                # a walk's trajectory rate when the request names none (Hz; docs/walking.md)
  max_transient_iterations:            # a transient step's solve gives up after this many iterations (next attempt)
    initiation: 1500                   #   shipped pieces took at most 780 / 149 / 475 (initiation / transition /
    transition: 200                    #   termination); a failing transition ran 1115 into the 120 s wall limit
    termination: 1000
  transient_stall_iterations: 25       # ... and after this many iterations without progress (core.planner._Run.stalled)
  replan_uniform_mesh_first: [two_phase]  # re-plans from a measured state try the uniform first mesh first (docs/benchmark.md, lever 17)
paper_case:
  step_length_m: 0.4095
  speed_m_s: 0.5119
solver:
  max_iter: 3000
  tol: 1.0e-8
  constr_viol_tol: 1.0e-9
  acceptable_tol: 1.0e-6
  max_wall_time_s: 120.0
  linear_solver: mumps
  # MUMPS ordering per gait: 0 = AMD, 7 = MUMPS's own choice. Measured on 10 random library starts each
  # (same seed, same iterations and optima to 1e-12): three-phase IPOPT time 0.72x with AMD (median 1.67 s
  # against 2.31 s), two-phase unchanged (1.76 s both), and two-phase cold solves 1.08x slower.
  mumps_pivot_order:
    two_phase: 7
    three_phase: 0
  # IPOPT's Jacobian, gradient and Hessian: compiled (per-point pieces compiled to C once per machine, cached
  # in $BIPED_PLANNER_CACHE_DIR or ~/.cache/biped_planner/derivatives; needs cc), assembled (the same pieces
  # in CasADi's virtual machine) or casadi (CasADi's own, of the whole NLP). Same values; see
  # docs/benchmark.md, round 9.
  derivatives: compiled
