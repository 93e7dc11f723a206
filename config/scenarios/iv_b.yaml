# yaml-language-server: $schema=../schema/experiment.schema.json
# IV-B: hybrid position/force control against the steel mount, 2 N and 5 N, for the
# proposed method and both baselines with the paper's gains (Section IV-A).
# X(0) = [0.6, 0, 0] (stretched, singular) -> joint move to q0_ref (X0_ref = [0.45, 0, 0])
# -> force control F_x^ref with y = 0, phi = 0 held from 30 s to 100 s.
name: iv_b
description: Hybrid position/force control against the steel mount (paper Figs. 8, 9)
timing: {duration: 100.0, force_from: 30.0, window: [70.0, 100.0]}
short: {duration: 38.0, force_from: 4.0, window: [36.0, 38.0]}   # adaptive K_f: touch at ~27.7 s
# (the window of the full run starts at 70 s: the touch is at ~53.7 s)
plant:
  # profile: paper-hardware (the default): flexible joints, a 50 N load cell on a steel
  # mount (0.99e6 N/m, 2 N s/m), the arm's inertia 0.3 x J_n (sim_bus/plant_profiles.py)
  mount_x: 0.50            # 5 cm in front of X0_ref (the paper does not give the distance)
# Torque limits: the paper's (20.736, 20.736, 12.672 N m) in every run. The paper says the
# 5 N runs saturate in steady state; in this plant steady contact at 5 N needs only about
# (-0.29, 0.42, 0.15) N m, so with the paper's limits the 5 N runs saturate at impact, not in
# steady state. Lowering the limits until 5 N saturates in steady state (0.35 N m on joint 2)
# was tried: the joint move from the singular pose then cannot get through the
# harmonic-drive friction (the proposed method never reaches the mount, DRAC diverges), so
# the limits stay as the paper gives them. See README "Results".
# The proposed method with the adaptive K_f (docs/method.md; it approaches at 2 mm/s), the
# baselines with the paper's gains (DRAC's K_f = 10 F_x^ref).
runs:
  - {label: proposed-2N, controller: proposed, fx: 2.0, gain_set: 2N, force_law: adaptive, paper: IV-B 2N proposed}
  - {label: hpfc-2N, controller: hpfc, fx: 2.0, gain_set: 2N, paper: IV-B 2N hpfc}
  - {label: drac-2N, controller: drac, fx: 2.0, gain_set: 2N, paper: IV-B 2N drac}
  - {label: proposed-5N, controller: proposed, fx: 5.0, gain_set: 5N, force_law: adaptive, paper: IV-B 5N proposed}
  - {label: hpfc-5N, controller: hpfc, fx: 5.0, gain_set: 5N, paper: IV-B 5N hpfc}
  - {label: drac-5N, controller: drac, fx: 5.0, gain_set: 5N, paper: IV-B 5N drac}
