# yaml-language-server: $schema=../schema/calibration.schema.json
# The emulator fitted to the paper's own measurements: Table IV-B (Section IV-B), the
# proposed method with the paper's K_f = 10 F_x^ref and both baselines with the paper's
# gains, at 2 N and 5 N. `hpfc calibrate config/calibration/paper_iv_b.yaml` writes
# config/profiles/paper-fit.yaml (docs/calibration.md discusses each fitted value).
# IV-C and IV-D are not in the fit: they are the predictions (docs/results.md).
name: paper-fit
description: >-
  Fitted to the paper's Table IV-B: rigid joints, a compliant damped contact, the mount's
  face and the arm's inertia and friction per joint from the fit (docs/calibration.md)
scenario: iv_b
base_profile: soft            # rigid joints; the load cell's noise 0.01 N, no resolution step
fixed: {force_noise: 0.01, force_resolution: 0.0}
# From rest at q0_ref, force on at once: the paper's figures of the touch (peak, time)
# lie in the first 1.1 s. The mean force errors are judged on a 70 s run of the best
# point over 20-70 s after force on (the paper's 50-100 s with force on at 30 s).
simulation: {seconds: 3.0, window: [2.0, 3.0], loop: direct}
verification: {seconds: 70.0, window: [20.0, 70.0], loop: bus}
# Bounds: what a load cell on a fixture, a planar arm of this size and harmonic drives of
# size 14-17 can plausibly have (docs/calibration.md). Starts: an exploratory fit (427
# evaluations from the middle of the bounds).
parameters:
  contact_stiffness: {low: 1.0e2, high: 1.0e4, log: true, start: 2058.0}   # [N/m]
  contact_damping: {low: 0.0, high: 300.0, start: 37.4}                    # [N s/m]
  mount_x: {low: 0.50, high: 0.58, start: 0.5368}                          # [m]
  inertia_scale: {low: 0.2, high: 3.0, log: true, start: 0.379}            # × J_n at q0_ref
  coulomb.1: {low: 0.01, high: 3.0, log: true, start: 0.23}                # [N m]
  coulomb.2: {low: 0.01, high: 3.0, log: true, start: 2.40}
  coulomb.3: {low: 0.01, high: 3.0, log: true, start: 0.072}
  viscous.1: {low: 0.02, high: 5.0, log: true, start: 0.059}               # [N m s/rad]
  viscous.2: {low: 0.02, high: 5.0, log: true, start: 0.076}
  viscous.3: {low: 0.02, high: 5.0, log: true, start: 0.057}
# Tolerances: 10 % of each peak and time to contact (the paper gives no uncertainty; the
# target of done is ±25 %), 0.02 N of each mean error; a contact loss costs 4 in a run of
# the proposed method (the paper's touch without a bounce), 1/4 in a baseline's.
reference:
  metrics:
    - {run: proposed-2N, metric: max_force_N, target: 5.0152, relative: 0.1}
    - {run: proposed-2N, metric: contact_ms, target: 522, relative: 0.1}
    - {run: proposed-2N, metric: mean_force_error_N, target: 0.0032, tolerance: 0.02}
    - {run: proposed-2N, metric: contact_losses, target: 0, tolerance: 0.5}
    - {run: hpfc-2N, metric: max_force_N, target: 5.6958, relative: 0.1}
    - {run: hpfc-2N, metric: contact_ms, target: 1070, relative: 0.1}
    - {run: hpfc-2N, metric: mean_force_error_N, target: 0.0008, tolerance: 0.02}
    - {run: hpfc-2N, metric: contact_losses, target: 0, tolerance: 2.0}
    - {run: drac-2N, metric: max_force_N, target: 10.2835, relative: 0.1}
    - {run: drac-2N, metric: contact_ms, target: 517, relative: 0.1}
    - {run: drac-2N, metric: mean_force_error_N, target: -0.0007, tolerance: 0.02}
    - {run: drac-2N, metric: contact_losses, target: 0, tolerance: 2.0}
    - {run: proposed-5N, metric: max_force_N, target: 8.9371, relative: 0.1}
    - {run: proposed-5N, metric: contact_ms, target: 520, relative: 0.1}
    - {run: proposed-5N, metric: mean_force_error_N, target: 0.0010, tolerance: 0.02}
    - {run: proposed-5N, metric: contact_losses, target: 0, tolerance: 0.5}
    - {run: hpfc-5N, metric: max_force_N, target: 9.3942, relative: 0.1}
    - {run: hpfc-5N, metric: contact_ms, target: 899, relative: 0.1}
    - {run: hpfc-5N, metric: mean_force_error_N, target: 0.0809, tolerance: 0.02}
    - {run: hpfc-5N, metric: contact_losses, target: 0, tolerance: 2.0}
    - {run: drac-5N, metric: max_force_N, target: 15.2608, relative: 0.1}
    - {run: drac-5N, metric: contact_ms, target: 434, relative: 0.1}
    - {run: drac-5N, metric: mean_force_error_N, target: 0.1835, tolerance: 0.02}
    - {run: drac-5N, metric: contact_losses, target: 0, tolerance: 2.0}
optimiser: {sampler: cmaes, trials: 400, seed: 0, sigma0: 0.1}
