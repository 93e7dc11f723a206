# yaml-language-server: $schema=../schema/plant_profile.schema.json
# A soft, damped contact that keeps a constant-gain force loop quiet. Not fitted to
# anything: for the tests and tools that want a cheap, quiet plant.
description: rigid joints, the arm at J_n, a 1 kN/m contact damped with 50 N s/m
joints: rigid
inertia_scale: 1.0
viscous: [0.5, 0.4, 0.2]
coulomb: [0.3, 0.25, 0.15]
contact_stiffness: 1.0e3
contact_damping: 50.0
mount_x: 0.48                  # 3 cm in front of X0_ref
force_noise: 0.01
force_resolution: 0.0
steps_per_period: 0
