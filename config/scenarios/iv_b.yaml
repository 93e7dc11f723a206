# yaml-language-server: $schema=../schema/experiment.schema.json
# IV-B: hybrid position/force control against the mount, 2 N and 5 N, for the
# proposed method and both baselines with the paper's gains (Section IV-A).
# X(0) = [0.6, 0, 0] (stretched, singular) -> joint move to q0_ref (X0_ref = [0.45, 0, 0])
# -> force control F_x^ref with y = 0, phi = 0 held from 30 s to 100 s.
name: iv_b
description: Hybrid position/force control against the mount (paper Figs. 8, 9)
timing: {duration: 100.0, force_from: 30.0, window: [50.0, 100.0]}
short: {duration: 38.0, force_from: 4.0, window: [36.0, 38.0]}
# The emulator fitted to this table by `hpfc calibrate config/calibration/paper_iv_b.yaml`
# (sim_bus/plant_profiles.py, docs/calibration.md); `hpfc reproduce --profile` runs another.
plant: {profile: paper-fit}
# Torque limits: the paper's (20.736, 20.736, 12.672 N m) in every run. The paper says the
# 5 N runs saturate in steady state; in this plant steady contact at 5 N needs well under
# 1 N m per joint, so with the paper's limits the 5 N runs saturate at impact, not in
# steady state (docs/results.md, docs/calibration.md).
# The proposed method with the paper's K_f = 10 F_x^ref (force_law: constant), as the paper
# ran it; the project's adaptive K_f (docs/method.md) in rows of its own; the baselines with
# the paper's gains (DRAC's K_f = 10 F_x^ref).
runs:
  - {label: proposed-2N, controller: proposed, fx: 2.0, gain_set: 2N, force_law: constant, paper: IV-B 2N proposed}
  - {label: hpfc-2N, controller: hpfc, fx: 2.0, gain_set: 2N, paper: IV-B 2N hpfc}
  - {label: drac-2N, controller: drac, fx: 2.0, gain_set: 2N, paper: IV-B 2N drac}
  - {label: proposed-5N, controller: proposed, fx: 5.0, gain_set: 5N, force_law: constant, paper: IV-B 5N proposed}
  - {label: hpfc-5N, controller: hpfc, fx: 5.0, gain_set: 5N, paper: IV-B 5N hpfc}
  - {label: drac-5N, controller: drac, fx: 5.0, gain_set: 5N, paper: IV-B 5N drac}
  # The adaptive rows declare what the fit says of the paper's arm (paper-fit, one σ on the
  # safe side): a compliant contact, K_e + 1 σ = 4 kN/m, and an arm of inertia + 1 σ =
  # 0.47 x J_n for the impact model (docs/method.md, "The approach speed").
  - {label: adaptive-2N, controller: proposed, fx: 2.0, gain_set: 2N, force_law: adaptive, max_contact_stiffness: 4.0e3, impact_inertia: 0.47}
  - {label: adaptive-5N, controller: proposed, fx: 5.0, gain_set: 5N, force_law: adaptive, max_contact_stiffness: 4.0e3, impact_inertia: 0.47}
