# Optimisation parameters: Liu et al. 2021 Table 2, plus the readings of shared/docs/paper-notes.md.
# SI units; fractions are dimensionless.
transcription:
  intervals_per_phase: 20        # Hermite-Simpson intervals per phase (paper: N = 20)
timing:
  dsp_fraction: 0.25             # T_DSP / T: Table 2, 0.2 s of 0.8 s (the text's 20 % loses to the table)
  dsp1_fraction_bounds: [0.5, 0.8]  # T_DSP1 / T_DSP: Table 2, [0.1, 0.16] s of 0.2 s
objective:
  weight: 0.5                    # w of eq. 32; 0.5 gives eq. 23's balance
  k_zmp: 1.0e4                   # k_zmp of eq. 23 / 32
  tanh_alpha_m: 0.01             # alpha of eq. 22
zmp_reference:
  # ZMP_des is piecewise linear in time: at heel strike it sits on the rear (old support) toe, the only
  # point common to both support polygons; at the DSP -> SSP switch it sits at this fraction along the
  # intersection of the two support polygons (for the two-phase gait that intersection is the heel point).
  transition_fraction: 0.333
contact:
  friction_coefficient: 0.7      # mu of eq. 25 (not given by the paper)
swing:
  clearance_height_m: 0.055      # h of eq. 26
# Box bounds on the decision variables (also the region of the paper's random initial guesses).
bounds:
  foot_angle_rad: [-1.0, 1.0]          # sole orientation, heel -> toe, from the horizontal (CCW)
  leg_angle_offset_rad: [-1.2, 1.2]    # tibia / femur direction (distal -> proximal) minus pi/2
  torso_angle_offset_rad: [-0.5, 0.5]  # torso direction (hip -> top) minus pi/2
  angular_rate_rad_s: 15.0
  angular_acceleration_rad_s2: 400.0
  contact_force_body_weights: 4.0      # |contact force component| / (total mass * g)
# Requests outside these ranges are refused before any solve (what this robot can reach).
reachable:
  step_length_m: [0.2, 0.6]
  speed_m_s: [0.15, 1.2]
  step_period_s: [0.4, 2.0]
  clearance_height_m: [0.0, 0.5]    # coarse: the solver is the judge of what the leg can lift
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
