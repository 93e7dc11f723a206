#!/usr/bin/env python3
"""What a fit costs: evaluations per minute of a calibration spec (each evaluation: every
run the reference names, from rest, as ``hpfc calibrate`` runs them), with 1 and 2 local
workers and through a local Dask cluster, side by side in one run.

    python tools/bench_calibrate.py [--spec paper_iv_b] [--evaluations 8] [--cluster-workers 2]

The points evaluated are the spec's start point, nudged a little each (the same points on
every engine); the first evaluation of each engine (process start, imports) is counted.
"""

from __future__ import annotations

import argparse
import sys
import time

from drivers.bus_config import load_bus
from hpfc_hil.calibration.evaluate import Configs
from hpfc_hil.calibration.fit import evaluate_points
from hpfc_hil.calibration.spec import load_spec
from hpfc_hil.config import load_controller, load_robot
from hpfc_hil.experiments.engine import Engine, EngineSpec


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", default="paper_iv_b")
    ap.add_argument("--evaluations", type=int, default=8)
    ap.add_argument("--cluster-workers", type=int, default=2, help="0: no cluster row")
    args = ap.parse_args(argv)
    cal = load_spec(args.spec)
    cfgs = Configs(load_robot(), load_controller(), load_bus())
    start = {n: p.middle() for n, p in cal.spec.parameters.items()}
    points = [{n: v * (1 + 1e-3 * k) for n, v in start.items()} for k in range(args.evaluations)]
    print(
        f"{cal.spec.name}: {len(cal.runs)} runs an evaluation, {cal.spec.simulation.seconds:g} s each "
        f"({cal.spec.simulation.loop} loop), {args.evaluations} evaluations per engine"
    )
    print("| engine | workers | wall [s] | evaluations/min | vs 1 worker |")
    print("|---|---|---|---|---|")
    rows: list[tuple[str, int, float]] = []
    for jobs in (1, 2):
        rows.append(
            (
                f"local, {jobs} process{'es' if jobs > 1 else ''}",
                jobs,
                _time(cal, cfgs, EngineSpec(jobs), points),
            )
        )
        _print(rows, args.evaluations)
    if args.cluster_workers:
        from distributed import LocalCluster  # noqa: PLC0415

        with LocalCluster(
            n_workers=args.cluster_workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster:
            wall = _time(cal, cfgs, EngineSpec(cluster=cluster.scheduler_address), points)
        rows.append(("local Dask cluster", args.cluster_workers, wall))
        _print(rows, args.evaluations)
    return 0


def _time(cal, cfgs, spec: EngineSpec, points) -> float:
    t0 = time.perf_counter()
    with Engine(spec) as engine:
        evaluate_points(cal, cfgs, engine, points)
    return time.perf_counter() - t0


def _print(rows: list[tuple[str, int, float]], n: int) -> None:
    name, workers, wall = rows[-1]
    per_min = 60.0 * n / wall
    base = 60.0 * n / rows[0][2]
    print(f"| {name} | {workers} | {wall:.1f} | {per_min:.1f} | {per_min / base:.2f}× |", flush=True)


if __name__ == "__main__":
    sys.exit(main())
