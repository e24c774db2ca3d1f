# Seven-link planar biped of Liu et al. 2021, Table 1. SI units throughout.
# Links: support foot, support tibia, support femur, torso, swing femur, swing tibia, swing foot.
# Both legs are identical (the leg-swap reset map relies on it).
gravity_m_s2: 9.81
foot:
  mass_kg: 0.75
  length_m: 0.16            # heel to toe, along the sole
  ankle_height_m: 0.035     # ankle joint above the sole
  forefoot_ratio: 0.5       # (toe - ankle) / foot length: ankle stands 0.08 m ahead of the heel
  inertia_kg_m2: 0.0025     # about the foot CoM (middle of the sole)
tibia:
  mass_kg: 1.0
  length_m: 0.298
  inertia_kg_m2: 0.0296     # about the link CoM (geometric middle)
femur:
  mass_kg: 2.5
  length_m: 0.279
  inertia_kg_m2: 0.0649
torso:
  mass_kg: 21.25
  length_m: 0.5678          # from the hip upward
  inertia_kg_m2: 0.5709
# Joint limits in the URDF convention (relative angles, zero = standing straight with flat feet;
# positive = rotation about the joint's +y axis (x forward, z up): knee flexion, ankle plantarflexion,
# hip extension). Not given by the paper; knee >= 0 is eq. 24 (no hyper-extension), the ankle's
# lower limit keeps the foot off the shin (eq. 24, third line).
joint_limits:
  ankle_rad: [-0.9, 0.9]
  knee_rad: [0.0, 2.2]
  hip_rad: [-1.4, 1.4]
  effort_n_m: 200.0
  velocity_rad_s: 20.0
