# yaml-language-server: $schema=../schema/plant_profile.schema.json
# Written by `hpfc calibrate config/calibration/paper_iv_b.yaml`: do not edit by hand, fit again.
# Spec: paper_iv_b.yaml (scenario iv_b, base profile soft);
# 400 trials, best cost 121.8; fitted: contact_stiffness, contact_damping, mount_x, inertia_scale, coulomb.1, coulomb.2, coulomb.3, viscous.1, viscous.2, viscous.3.
# uncertainty: one σ of each fitted value (Gauss-Newton at the best point; docs/calibration.md)
description: 'Fitted to the paper''s Table IV-B: rigid joints, a compliant damped
  contact, the mount''s face and the arm''s inertia and friction per joint from the
  fit (docs/calibration.md)'
joints: rigid
inertia_scale: 0.361384
viscous:
- 0.0923232
- 0.0200723
- 0.0450283
coulomb:
- 0.270154
- 2.70319
- 0.105885
gear_stiffness:
- 14000.0
- 11000.0
- 6000.0
gear_damping_ratio: 0.05
contact_stiffness: 2463.13
contact_damping: 52.4753
mount_x: 0.533107
force_noise: 0.01
force_resolution: 0.0
steps_per_period: 0
uncertainty:
  contact_stiffness: 1650.0
  contact_damping: 38.8
  mount_x: 0.00319
  inertia_scale: 0.109
  coulomb.1: 45.4
  coulomb.2: 1.25
  coulomb.3: 14.4
  viscous.1: 12.2
  viscous.2: 2.02
  viscous.3: 7.27
