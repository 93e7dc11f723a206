#!/usr/bin/env python3
"""IV-B over the arm's true inertia: the same scenario through the whole CAN stack with the
emulated arm's inertia at q0_ref set to a fraction of J_n (the controller keeps J_n).

How much of J_n is the rotor the paper does not say (docs/method.md, "The emulated
hardware"); this runs the scenario's runs at each ``--scales`` value and prints, per run,
the peak force, the time to contact, the contact losses, the mean force error over the
scenario's window and the rms of y, with the time each run took.

    python tools/inertia_sweep.py [--scenario iv_b] [--scales 0.05 0.1 0.2 0.3 0.5 1.0]
        [--only proposed-2N hpfc-2N drac-2N] [--short]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

from drivers.bus_config import load_bus
from hpfc_hil.config import load_controller, load_robot
from hpfc_hil.experiments.reproduce import run_one
from hpfc_hil.experiments.scenario import load_experiment
from hpfc_hil.progress import Progress


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="iv_b")
    ap.add_argument("--scales", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.3, 0.5, 1.0])
    ap.add_argument("--only", nargs="+", default=None, help="run labels (default: every run)")
    ap.add_argument("--short", action="store_true", help="the scenario's short variant")
    args = ap.parse_args()
    robot, ctrl_cfg, bus = load_robot(), load_controller(), load_bus()
    exp = load_experiment(args.scenario)
    runs = [r for r in exp.runs if args.only is None or r.label in args.only]
    print(
        f"{exp.name} ({'short' if args.short else 'full'}), plant {exp.plant.describe()} except the inertia"
    )
    print(
        "| inertia × J_n | run | max F [N] | contact [ms] | losses | mean F error [N] | rms y [mm] "
        "| wall [s] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    with Progress(len(args.scales) * len(runs), "inertia_sweep", "runs") as pr:
        sweep(args, exp, runs, robot, ctrl_cfg, bus, pr)


def sweep(args, exp, runs, robot, ctrl_cfg, bus, pr: Progress) -> None:
    """A table row a run, printed as it comes; ``pr`` moved on a run each."""
    for scale in args.scales:
        e = dataclasses.replace(exp, plant=dataclasses.replace(exp.plant, inertia_scale=scale))
        for run in runs:
            t0 = time.perf_counter()
            pr.advance(0, f"× {scale:g} {run.label}")
            try:
                r = run_one(e, run, robot, ctrl_cfg, bus, short=args.short)
            except ValueError as err:  # the rigid links alone exceed scale · J_n
                pr.write(f"| {scale:g} | {run.label} | not possible: {err} | | | | | |")
                pr.advance(1)
                continue
            m = r.metrics
            wall = time.perf_counter() - t0
            pr.advance(1)
            if m is None:
                continue
            contact = "none" if math.isnan(m.contact_ms) else f"{m.contact_ms:.0f}"
            pr.write(
                f"| {scale:g} | {run.label} | {m.max_force_N:.2f} | {contact} | {m.contact_losses} "
                f"| {m.mean_force_error_N:.4f} | {m.rms_y_mm:.2f} | {wall:.0f} |"
            )


if __name__ == "__main__":
    main()
