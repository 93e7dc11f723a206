# yaml-language-server: $schema=../schema/plant_profile.schema.json
# PLACEHOLDER until `hpfc calibrate config/calibration/paper_iv_b.yaml` writes it
description: fitted to the paper's Table IV-B (placeholder)
joints: rigid
inertia_scale: 0.379
viscous: [0.059, 0.076, 0.057]
coulomb: [0.23, 2.40, 0.072]
contact_stiffness: 2058.0
contact_damping: 37.4
mount_x: 0.5368
force_noise: 0.01
force_resolution: 0.0
steps_per_period: 0
