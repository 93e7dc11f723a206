# yaml-language-server: $schema=schema/robot.schema.json
# Planar 3-link arm of the paper (Section IV, Fig. 5). SI units.
sample_time: 0.001            # T_s [s], 1 kHz
links:
  lengths: [0.20, 0.20, 0.20] # l1, l2, l3 [m]
  masses: [0.22, 0.22, 0.22]  # m1, m3, m5: links [kg]
  motor_masses: [0.77, 0.77]  # m2, m4: motors at joints 2 and 3 [kg]
# Nominal inertia J_n = diag(...) [kg m^2]; dominated by reflected rotor inertia.
nominal_inertia: [2.6683, 1.6772, 0.8155]
# tau_limit per joint [N m], from the drivers' maximum continuous current.
torque_limits: [20.7360, 20.7360, 12.6720]
joint_limits:                 # [rad]
  lower: [-2.9, -2.9, -2.9]
  upper: [2.9, 2.9, 2.9]
workspace_limits:             # box the tip must stay in (the supervisor faults outside)
  x: [-0.05, 0.61]            # [m]; fully stretched reach is 0.60 m
  y: [-0.40, 0.40]            # [m]
  phi: [-1.5708, 1.5708]      # [rad]
