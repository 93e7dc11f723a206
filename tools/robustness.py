#!/usr/bin/env python3
"""Beyond the paper: the IV-B runs (2 N and 5 N, all three controllers) on the `soft`
profile with K_f = 10 F_x^ref (the paper's law on a quiet plant) with the plant changed —
inertia ±30 % from J_n, the mount 2 cm nearer and farther, the contact 10×
stiffer and 10× softer — through the whole CAN stack, as `hpfc reproduce` runs them.

A run counts as stable when nothing diverged (joint angles stay within ±2π, no NaN), no
torque left its limit, the force over the last 10 s is within 10 % of F_x^ref on average,
and there is no sustained bouncing there: no contact loss and a force standard deviation
below 0.1 N.

    python tools/robustness.py [--short] [--out runs/robustness]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from drivers.bus_config import load_bus
from hpfc_hil.config import load_controller, load_robot
from hpfc_hil.experiments.metrics import contact_losses
from hpfc_hil.experiments.progress import Progress
from hpfc_hil.experiments.reproduce import run_one
from hpfc_hil.experiments.scenario import load_experiment

VARIATIONS = {
    "nominal": {},
    "inertia x0.7": {"inertia_scale": 0.7},
    "inertia x1.3": {"inertia_scale": 1.3},
    "mount -2 cm": {"mount_x": 0.48},
    "mount +2 cm": {"mount_x": 0.52},
    "contact x10 stiffer": {"contact_stiffness": 1e4},
    "contact x10 softer": {"contact_stiffness": 1e2},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--short", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("runs/robustness"))
    ap.add_argument("--only", nargs="+", default=None, help="variation names to run")
    args = ap.parse_args()
    robot, ctrl_cfg, bus = load_robot(), load_controller(), load_bus()
    # the soft plant and the paper's force law, the variations' baseline (docs/method.md's table):
    # the soft profile (1 kN/m, 50 N s/m, rigid joints, 1 x J_n) and K_f = 10 F_x^ref
    base = load_experiment("iv_b")
    base = dataclasses.replace(
        base,
        plant=dataclasses.replace(base.plant, profile="soft"),
        runs=tuple(dataclasses.replace(r, force_law="constant") for r in base.runs),
    )
    timing = base.short if args.short else base.timing
    rows = []
    print(
        f"{'variation':22s} {'run':12s} {'stable':>6s} {'max F':>7s} {'contact ms':>10s} {'mean err':>9s} "
        f"{'F std last':>10s} {'losses':>6s} {'rms y mm':>8s}",
        flush=True,
    )
    chosen = [n for n in VARIATIONS if not args.only or n in args.only]
    with Progress(max(len(chosen) * len(base.runs), 1), "robustness", "runs") as pr:
        for name, change in VARIATIONS.items():
            if args.only and name not in args.only:
                continue
            exp = dataclasses.replace(base, plant=dataclasses.replace(base.plant, **change))
            for run in base.runs:
                r = run_one(exp, run, robot, ctrl_cfg, bus, short=args.short)
                tr, m = r.trace, r.metrics
                last = tr.t >= timing.duration - 10.0 if not args.short else tr.t >= timing.duration - 2.0
                std = float(np.std(tr.force_filtered[last]))
                late_losses = contact_losses(tr.force[last], 0.05, 20)
                finite = bool(np.all(np.isfinite(tr.q)) and np.max(np.abs(tr.q)) < 2 * np.pi)
                within = bool(np.all(np.abs(tr.tau) <= np.array(r.torque_limits)))
                in_contact = abs(float(np.mean(tr.force_filtered[last])) - run.fx) < 0.1 * run.fx
                stable = finite and within and in_contact and late_losses == 0 and std < 0.1
                rows.append(
                    {
                        "variation": name,
                        "run": run.label,
                        "stable": stable,
                        "force_std_last": std,
                        **m.as_dict(),
                    }
                )
                pr.write(
                    f"{name:22s} {run.label:12s} {'yes' if stable else 'NO':>6s} {m.max_force_N:7.2f} "
                    f"{m.contact_ms:10.0f} {m.mean_force_error_N:9.4f} {std:10.4f} {m.contact_losses:6d} "
                    f"{m.rms_y_mm:8.2f}"
                )
                pr.advance(1, f"{name} {run.label}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "robustness.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
