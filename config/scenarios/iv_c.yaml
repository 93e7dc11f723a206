# yaml-language-server: $schema=../schema/experiment.schema.json
# IV-C: guaranteed motion against external forces. After the joint move, the arm holds
# X0_ref = [0.45, 0, 0] as a workspace reference (the paper: "the initial values were set as
# the workspace position references"); a hand pushes, then pulls, one link, perpendicular to
# it and turning with it, hard enough to drive the joint torque into saturation (5 N controller
# parameters). Push times count from the start of the hold, so the short variant shares them.
name: iv_c
description: Push and pull on each link while holding X0_ref (paper Figs. 10-12)
second_phase: workspace
# plant: the default profile (paper-fit; no mount in IV-C). IV-C is not in the fit: a prediction
timing: {duration: 25.0, force_from: 10.0, window: [20.0, 25.0]}
short: {duration: 12.0, force_from: 3.0, window: [10.0, 12.0]}
runs:
  - &l1 {label: proposed-l1, controller: proposed, fx: 5.0, gain_set: 5N,
         pushes: [{link: 1, start: 1.0, stop: 2.0, force: [0, 115], frame: link, ramp: 0.2},
                  {link: 1, start: 5.0, stop: 6.0, force: [0, -115], frame: link, ramp: 0.2}]}
  - &l2 {label: proposed-l2, controller: proposed, fx: 5.0, gain_set: 5N,
         pushes: [{link: 2, start: 1.0, stop: 2.0, force: [0, 115], frame: link, ramp: 0.2},
                  {link: 2, start: 5.0, stop: 6.0, force: [0, -115], frame: link, ramp: 0.2}]}
  - &l3 {label: proposed-l3, controller: proposed, fx: 5.0, gain_set: 5N,
         pushes: [{link: 3, start: 1.0, stop: 2.0, force: [0, 70], frame: link, ramp: 0.2},
                  {link: 3, start: 5.0, stop: 6.0, force: [0, -70], frame: link, ramp: 0.2}]}
  - {<<: *l1, label: hpfc-l1, controller: hpfc}
  - {<<: *l2, label: hpfc-l2, controller: hpfc}
  - {<<: *l3, label: hpfc-l3, controller: hpfc}
  - {<<: *l1, label: drac-l1, controller: drac}
  - {<<: *l2, label: drac-l2, controller: drac}
  - {<<: *l3, label: drac-l3, controller: drac}
