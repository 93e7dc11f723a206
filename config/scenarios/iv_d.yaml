# yaml-language-server: $schema=../schema/experiment.schema.json
# IV-D: the proposed method with modified PFC target response times (redundancy use):
# T_ref = (1.0, 1.0, 0.7) s at 2 N, (1.2, 0.5, 0.7) s at 5 N; otherwise as IV-B.
name: iv_d
description: Modified T_ref per joint (paper Fig. 13)
timing: {duration: 100.0, force_from: 30.0, window: [50.0, 100.0]}
short: {duration: 38.0, force_from: 4.0, window: [36.0, 38.0]}
# plant: the default profile (paper-fit), as iv_b.yaml; IV-D is not in the fit: a prediction
runs:
  - {label: proposed-2N-tref, controller: proposed, fx: 2.0, gain_set: 2N, force_law: constant, t_ref: [1.0, 1.0, 0.7],
     paper: IV-D 2N proposed}
  - {label: proposed-5N-tref, controller: proposed, fx: 5.0, gain_set: 5N, force_law: constant, t_ref: [1.2, 0.5, 0.7],
     paper: IV-D 5N proposed}
