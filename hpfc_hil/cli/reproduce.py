"""``hpfc reproduce``: the paper's experiments through the CAN stack, their tables and figures."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from pathlib import Path

from hpfc_hil.cli.args import (
    NO_PROGRESS_HELP,
    PROFILE_HELP,
    positive_int,
)
from hpfc_hil.errors import EXIT_CLUSTER, EXIT_OK, EXIT_USAGE, HpfcError
from sim_bus.plant_profiles import profile_argument


def add_parser(sub) -> None:
    """The ``reproduce`` verb on ``sub``."""
    r = sub.add_parser(
        "reproduce",
        help="run the paper's experiments (config/scenarios/iv_*.yaml) through the CAN stack",
        description="Run experiment scenarios in lockstep through the whole CAN stack and write full-rate "
        "CSV per run, metrics.json and the metrics table beside the paper's numbers.",
    )
    r.add_argument(
        "scenarios", nargs="*", default=["iv_b"], help="scenario names or YAML paths (default: iv_b)"
    )
    r.add_argument("--short", action="store_true", help="the short variant of each scenario (seconds)")
    r.add_argument("--only", nargs="+", default=None, help="run only these run labels")
    r.add_argument("--no-progress", action="store_true", help=NO_PROGRESS_HELP)
    r.add_argument("--out", type=Path, default=Path("runs"), help="output directory (default: runs/)")
    r.add_argument(
        "--jobs",
        type=positive_int("--jobs", 64),
        default=None,
        help="runs at once, each in a process of its own (default: the CPUs this process may use)",
    )
    r.add_argument(
        "--cluster",
        default=None,
        help="a Dask scheduler's address (tcp://HOST:8786): the runs go to its workers",
    )
    r.add_argument(
        "--profile",
        type=profile_argument,
        default=None,
        help="the plant of every scenario (default: each one's); " + PROFILE_HELP,
    )


def run(args: argparse.Namespace, robot, cfg) -> int:
    """``hpfc reproduce``: the runs chosen, run (in processes of their own or on a cluster),
    then the table, the figures and the metrics written to ``--out``."""
    from drivers.bus_config import load_bus  # noqa: PLC0415 - PyBullet loads only here
    from hpfc_hil.experiments.engine import EngineError, default_jobs  # noqa: PLC0415
    from hpfc_hil.experiments.reproduce import run_many  # noqa: PLC0415

    if args.out.exists() and not args.out.is_dir():
        raise HpfcError(
            EXIT_USAGE, f"hpfc reproduce: --out {args.out} is not a directory; accepted: a directory"
        )
    bus = load_bus(args.config_dir / "bus.yaml" if args.config_dir else None)  # ConfigError: exit 3
    experiments = _experiments(args)
    runs = _chosen_runs(args, experiments)
    jobs = args.jobs or default_jobs()
    if not args.verbose:  # 17 bring-ups of the same emulated arm: their lines would bury the progress
        logging.getLogger("drivers.bring_up").setLevel(logging.WARNING)
    where = f"on the Dask cluster at {args.cluster}" if args.cluster else f"{min(jobs, len(runs))} at a time"
    print(f"{len(runs)} run(s), {where}", file=sys.stderr, flush=True)
    try:
        results = run_many(
            runs,
            robot,
            cfg,
            bus,
            args.short,
            args.out.resolve(),
            jobs,
            progress_mode="off" if args.no_progress else None,
            cluster=args.cluster,
        )
    except EngineError as e:
        raise HpfcError(EXIT_CLUSTER, f"hpfc reproduce: {e}") from None
    _write_outputs(args, experiments, results)
    return EXIT_OK


def _experiments(args: argparse.Namespace) -> list:
    """The scenarios named (``--profile``: every one on that plant), each once."""
    from hpfc_hil.experiments.scenario import load_experiment  # noqa: PLC0415

    experiments = [load_experiment(s) for s in args.scenarios]  # ConfigError: exit 3
    if args.profile:
        experiments = [
            dataclasses.replace(e, plant=dataclasses.replace(e.plant, profile=args.profile))
            for e in experiments
        ]
    names = [e.name for e in experiments]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:  # their runs would write the same files at the same time
        raise HpfcError(
            EXIT_USAGE,
            f"hpfc reproduce: scenario {', '.join(repr(n) for n in twice)} given more than once "
            "(by name or by two files of that name); accepted: each scenario once",
        )
    return experiments


def _chosen_runs(args: argparse.Namespace, experiments: list) -> list:
    """(experiment, run) of every run ``--only`` keeps (all without it)."""
    names = [e.name for e in experiments]
    labels = sorted({r.label for e in experiments for r in e.runs})
    unknown = sorted(set(args.only or []) - set(labels))
    if unknown:
        raise HpfcError(
            EXIT_USAGE,
            f"hpfc reproduce: --only {' '.join(unknown)}: no such run in {', '.join(names)}; "
            f"accepted: {', '.join(labels)}",
        )
    runs = [(e, r) for e in experiments for r in e.runs if not args.only or r.label in args.only]
    if not runs:
        raise HpfcError(EXIT_USAGE, f"hpfc reproduce: {', '.join(names)} hold no run")
    return runs


def _write_outputs(args: argparse.Namespace, experiments: list, results: list) -> None:
    """table.txt (printed too), results.md, the figures and metrics.json in ``--out``."""
    from hpfc_hil.experiments.figures import write_figures  # noqa: PLC0415 - matplotlib loads only here
    from hpfc_hil.experiments.reproduce import (  # noqa: PLC0415
        format_markdown,
        format_push_table,
        format_table,
    )

    table = format_table(results)
    for exp in experiments:
        pushed = [r for r in results if r.experiment == exp.name and r.run.pushes]
        if pushed:
            table += "\n\n" + format_push_table(pushed, exp.short if args.short else exp.timing)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.txt").write_text(table + "\n")
    (args.out / "results.md").write_text(format_markdown(results) + "\n")
    figures = [
        p
        for exp in experiments
        for p in write_figures(
            exp, results, args.out, args.short, exp.plant.describe(exp.second_phase == "force")
        )
    ]
    metrics = {
        f"{r.experiment}/{r.run.label}": {**(r.metrics.as_dict() if r.metrics else {}), "wall_s": r.wall_s}
        for r in results
    }
    (args.out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    print(table)
    print(
        f"wrote {len(results)} CSV files, {len(figures)} figures, metrics.json, table.txt and results.md "
        f"to {args.out}/",
        file=sys.stderr,
    )
