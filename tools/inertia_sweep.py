#!/usr/bin/env python3
"""IV-B over the arm's true inertia: the same scenario through the whole CAN stack with the
emulated arm's inertia at q0_ref set to a fraction of J_n (the controller keeps J_n).

How much of J_n is the rotor the paper does not say (docs/method.md, "The emulated
hardware"); this runs the scenario's runs at each ``--scales`` value and prints, per run,
the peak force, the time to contact, the contact losses, the mean force error over the
scenario's window and the rms of y, with the time each run took. The plant is the
scenario's (``--profile``: another profile under the scenario's own values) but for the
inertia. The runs go to ``--jobs`` local processes or the Dask scheduler at
``--cluster``; each is seeded and builds its own plant, bus and controller, so the table
is the same wherever they run (but for the wall times).

    python tools/inertia_sweep.py [--scenario iv_b] [--scales 0.05 0.1 0.2 0.3 0.5 1.0]
        [--only proposed-2N hpfc-2N drac-2N] [--short] [--profile paper-fit]
        [--jobs N | --cluster tcp://HOST:8786]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys

from drivers.bus_config import load_bus
from hpfc_base.schema import ConfigError
from hpfc_hil.config import load_controller, load_robot
from hpfc_hil.errors import EXIT_CLUSTER, EXIT_CONFIG, EXIT_OK
from hpfc_hil.experiments.engine import Engine, EngineError, EngineSpec, add_engine_arguments, default_jobs
from hpfc_hil.experiments.progress import Progress
from hpfc_hil.experiments.reproduce import RunResult, run_one_task
from hpfc_hil.experiments.scenario import ExperimentCfg, load_experiment
from hpfc_hil.paper import q0_reference
from sim_bus.plant_profiles import profile_argument
from sim_bus.rigid_arm import reflected_inertia

TOOL = "inertia_sweep"


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="iv_b", help="a name in config/scenarios or a .yaml path")
    ap.add_argument("--scales", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.3, 0.5, 1.0])
    ap.add_argument("--only", nargs="+", default=None, help="run labels (default: every run)")
    ap.add_argument("--short", action="store_true", help="the scenario's short variant")
    ap.add_argument(
        "--profile",
        type=profile_argument,
        default=None,
        help="emulator profile, a name in config/profiles or a .yaml path (default: the scenario's)",
    )
    add_engine_arguments(ap)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = parser()
    args = ap.parse_args(argv)
    robot, ctrl_cfg, bus = load_robot(), load_controller(), load_bus()
    try:
        exp = load_experiment(args.scenario)
    except ConfigError as e:
        print(f"{TOOL}: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    if args.profile is not None:
        exp = dataclasses.replace(exp, plant=dataclasses.replace(exp.plant, profile=args.profile))
    runs = [r for r in exp.runs if args.only is None or r.label in args.only]
    unknown = sorted(set(args.only or []) - {r.label for r in exp.runs})
    if unknown:
        ap.error(f"--only {' '.join(unknown)}: no such run; accepted: {', '.join(r.label for r in exp.runs)}")
    rows = plan(exp, runs, args.scales, robot, ctrl_cfg, bus, args.short)
    try:
        engine = Engine(EngineSpec(args.jobs or default_jobs(), args.cluster))
    except EngineError as e:
        print(f"{TOOL}: {e}", file=sys.stderr)
        return EXIT_CLUSTER
    print(
        f"{exp.name} ({'short' if args.short else 'full'}), plant {exp.plant.describe()} except the inertia, "
        f"on {engine.spec.describe()}"
    )
    print(
        "| inertia × J_n | run | max F [N] | contact [ms] | losses | mean F error [N] | rms y [mm] "
        "| wall [s] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    try:
        with engine, Progress(len(rows), TOOL, "runs") as pr:
            sweep(engine, rows, pr)
    except EngineError as e:
        print(f"{TOOL}: {e}", file=sys.stderr)
        return EXIT_CLUSTER
    return EXIT_OK


def plan(exp: ExperimentCfg, runs: list, scales: list[float], robot, ctrl_cfg, bus, short: bool) -> list:
    """The table's rows in order, a run each scale: (scale, label, ``run_one_task``'s
    arguments), or (scale, label, why not) for a scale the rigid links alone exceed."""
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    rows: list[tuple[float, str, tuple | str]] = []
    for scale in scales:
        e = dataclasses.replace(exp, plant=dataclasses.replace(exp.plant, inertia_scale=scale))
        try:  # what the plant would find when it is built, found here without building it
            reflected_inertia(robot, q0, scale)
        except ValueError as err:
            rows.extend((scale, run.label, str(err)) for run in runs)
            continue
        rows.extend((scale, run.label, (e, run, robot, ctrl_cfg, bus, short, None)) for run in runs)
    return rows


def table_row(scale: float, label: str, r: RunResult | str) -> str | None:
    """The row of one run (None for a run without force control: nothing to show)."""
    if isinstance(r, str):
        return f"| {scale:g} | {label} | not possible: {r} | | | | | |"
    m = r.metrics
    if m is None:
        return None
    contact = "none" if math.isnan(m.contact_ms) else f"{m.contact_ms:.0f}"
    return (
        f"| {scale:g} | {label} | {m.max_force_N:.2f} | {contact} | {m.contact_losses} "
        f"| {m.mean_force_error_N:.4f} | {m.rms_y_mm:.2f} | {r.wall_s:.0f} |"
    )


def sweep(engine: Engine, rows: list, pr: Progress) -> list[RunResult | str]:
    """The runs of ``rows`` on ``engine``; each row printed once it and every row before it
    are in, ``pr`` moved on as each run finishes (or is found not possible)."""
    tasks = [(i, row[2]) for i, row in enumerate(rows) if isinstance(row[2], tuple)]
    out: list[RunResult | str] = [row[2] for row in rows]
    ready = {i for i, row in enumerate(rows) if isinstance(row[2], str)}
    printed = 0

    def flush() -> None:
        nonlocal printed
        while printed in ready:
            scale, label, _ = rows[printed]
            text = table_row(scale, label, out[printed])
            if text is not None:
                pr.write(text)
            printed += 1

    pr.advance(len(ready))
    flush()

    def done(j: int, r: RunResult) -> None:
        i = tasks[j][0]
        scale, label, _ = rows[i]
        out[i] = r
        ready.add(i)
        pr.advance(1, f"× {scale:g} {label} in {r.wall_s:.0f} s")
        flush()

    engine.map(run_one_task, [t for _, t in tasks], done)
    return out


if __name__ == "__main__":
    sys.exit(main())
