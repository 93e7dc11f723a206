# yaml-language-server: $schema=../schema/plant_profile.schema.json
# The stress case: the arm of the paper as catalogues put it (each value's source is in
# docs/method.md, "The emulated hardware"). Not the paper's hardware: the paper's own
# Table IV-B rules a 1 MN/m contact out (docs/results.md; docs/calibration.md).
description: >-
  Stress case: flexible joints (Harmonic Drive CSF-17/17/14 flexsplines), a 50 N load cell
  on a steel mount (0.99 MN/m, 2 N s/m), the arm at 0.3 x J_n
joints: flexible
inertia_scale: 0.3
# flexspline K1 at ratio 100, the low-torque region [N m/rad]; zeta 0.05 of each joint's mode
gear_stiffness: [1.0e4, 1.0e4, 0.47e4]
gear_damping_ratio: 0.05
viscous: [0.5, 0.4, 0.2]       # [N m s/rad], on the rotor
coulomb: [0.3, 0.25, 0.15]     # [N m], on the rotor
# 50 N compression cell (1e6 N/m) in series with the steel mount (1e8 N/m)
contact_stiffness: 990099.00990099
contact_damping: 2.0
mount_x: 0.50                  # 5 cm in front of X0_ref (the paper does not give it)
force_noise: 0.01
force_resolution: 0.02
steps_per_period: 12
