"""The ``hpfc`` command line."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path

from hpfc_hil.config import ConfigError, load_controller, load_robot
from hpfc_hil.control import CONTROLLER_NAMES
from hpfc_hil.demo import demo, demo_over_bus

log = logging.getLogger("hpfc")

EXIT_OK, EXIT_USAGE, EXIT_CONFIG = 0, 2, 3


def _number(name: str, lo: float, hi: float, lo_open: bool = True):
    """argparse type: a finite number in (lo, hi] (or [lo, hi]); the error says the range."""
    accepted = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}]"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {text!r}; accepted: {accepted}") from None
        if not (math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi):
            raise argparse.ArgumentTypeError(f"{name} = {text!r}; accepted: {accepted}")
        return v

    return parse


def _positive(name: str, hi: float):
    return _number(name, 0.0, hi)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hpfc", description=__doc__)
    p.add_argument("--config-dir", type=Path, default=None, help="directory with robot.yaml, controller.yaml")
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="command", required=True)
    demo_help = "run a controller on the in-process nominal plant (IV-B in short) and print figures"
    d = sub.add_parser("demo", help=demo_help, description=demo_help)
    d.add_argument("--controller", choices=CONTROLLER_NAMES, default="proposed")
    d.add_argument("--fx", type=_positive("--fx", 50.0), default=2.0, help="F_x^ref [N] (default 2)")
    d.add_argument("--position-seconds", type=_positive("--position-seconds", 600.0), default=4.0)
    d.add_argument("--force-seconds", type=_positive("--force-seconds", 600.0), default=4.0)
    d.add_argument("--json", action="store_true", help="print the figures as JSON")
    d.add_argument(
        "--bus",
        action="store_true",
        help="run through the CAN stack: virtual bus, emulated CiA 402 drives and load cell, PyBullet arm",
    )
    d.add_argument(
        "--record", default=None, help="with --bus: write the bus traffic to this candump .log file"
    )
    s = sub.add_parser(
        "sim",
        help="run the emulated arm (3 CiA 402 drives + load cell around PyBullet) on a bus until stopped",
        description="Run the emulated arm on a bus until SIGINT/SIGTERM; point the master or candump at it.",
    )
    s.add_argument(
        "--interface",
        choices=("virtual", "socketcan", "udp_multicast"),
        default=None,
        help="python-can interface (default: bus.yaml)",
    )
    s.add_argument("--channel", default=None, help="channel, e.g. vcan0 (default: bus.yaml)")
    s.add_argument("--record", default=None, help="write the bus traffic to this candump .log file")
    s.add_argument(
        "--scenario",
        type=Path,
        default=None,
        help="YAML with faults: and pushes: for the emulator (config/scenarios/faults_example.yaml)",
    )
    s.add_argument("--mount-x", type=_positive("--mount-x", 1.0), default=0.48, help="mount face x [m]")
    s.add_argument(
        "--mount-from",
        type=_nonnegative("--mount-from", 1e6),
        default=0.0,
        help="simulated time when the mount is put in place [s]",
    )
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
    r.add_argument("--out", type=Path, default=Path("runs"), help="output directory (default: runs/)")
    return p


def _nonnegative(name: str, hi: float):
    return _number(name, 0.0, hi, lo_open=False)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    logging.getLogger("canopen").setLevel(logging.DEBUG if args.verbose else logging.WARNING)
    try:
        robot = load_robot(args.config_dir / "robot.yaml" if args.config_dir else None)
        cfg = load_controller(args.config_dir / "controller.yaml" if args.config_dir else None)
    except ConfigError as e:
        print(f"hpfc: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    if args.command == "reproduce":
        return _reproduce(args, robot, cfg)
    if args.command == "sim":
        return _sim(args, robot)
    if args.command == "demo":
        if args.record and not args.bus:
            print("hpfc demo: --record needs --bus (the nominal plant has no bus)", file=sys.stderr)
            return EXIT_USAGE
        sequence = (robot, cfg, args.controller, args.fx, args.position_seconds, args.force_seconds)
        figures = demo_over_bus(*sequence, record=args.record) if args.bus else demo(*sequence)
        if args.json:
            print(json.dumps({"controller": args.controller, "fx_ref": args.fx, **figures}))
        else:
            print(
                f"{args.controller} on the {'emulated arm over CAN' if args.bus else 'nominal plant'}: "
                f"joint move {args.position_seconds:g} s, "
                f"then F_x^ref = {args.fx:g} N for {args.force_seconds:g} s"
            )
            for k, v in figures.items():
                print(f"  {k:28s} {v:10.4f}")
    return EXIT_OK


def _reproduce(args: argparse.Namespace, robot, cfg) -> int:
    from drivers.bus_config import load_bus  # noqa: PLC0415 - PyBullet loads only here
    from hpfc_hil.experiments.figures import write_figures  # noqa: PLC0415 - matplotlib loads only here
    from hpfc_hil.experiments.reproduce import format_push_table, format_table, run_one  # noqa: PLC0415
    from hpfc_hil.experiments.scenario import load_experiment  # noqa: PLC0415

    try:
        bus = load_bus(args.config_dir / "bus.yaml" if args.config_dir else None)
        experiments = [load_experiment(s) for s in args.scenarios]
    except ConfigError as e:
        print(f"hpfc: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    runs = [(e, r) for e in experiments for r in e.runs if not args.only or r.label in args.only]
    if not runs:
        print(f"hpfc reproduce: no run matches --only {' '.join(args.only or [])}", file=sys.stderr)
        return EXIT_USAGE
    results = []
    for i, (exp, run) in enumerate(runs, 1):
        print(f"[{i}/{len(runs)}] {exp.name} {run.label} ...", file=sys.stderr, flush=True)
        results.append(run_one(exp, run, robot, cfg, bus, short=args.short, out_dir=args.out))
    table = format_table(results)
    for exp in experiments:
        pushed = [r for r in results if r.experiment == exp.name and r.run.pushes]
        if pushed:
            table += "\n\n" + format_push_table(pushed, exp.short if args.short else exp.timing)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.txt").write_text(table + "\n")
    figures = [p for exp in experiments for p in write_figures(exp, results, args.out, args.short)]
    metrics = {
        f"{r.experiment}/{r.run.label}": {**(r.metrics.as_dict() if r.metrics else {}), "wall_s": r.wall_s}
        for r in results
    }
    (args.out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    print(table)
    print(
        f"wrote {len(results)} CSV files, {len(figures)} figures, metrics.json and table.txt to {args.out}/",
        file=sys.stderr,
    )
    return EXIT_OK


def _sim(args: argparse.Namespace, robot) -> int:
    from drivers.bus_config import load_bus  # noqa: PLC0415 - PyBullet loads only for sim
    from drivers.bus_open import UnsafeNetworkError  # noqa: PLC0415
    from sim_bus.pybullet_arm import PybulletOptions  # noqa: PLC0415
    from sim_bus.scenario import EmulatorScenario, load_emulator_scenario  # noqa: PLC0415
    from sim_bus.standalone import SimOptions, run_emulator  # noqa: PLC0415

    try:
        bus = load_bus(args.config_dir / "bus.yaml" if args.config_dir else None)
        scenario = load_emulator_scenario(args.scenario) if args.scenario else EmulatorScenario()
    except ConfigError as e:
        print(f"hpfc: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    opts = SimOptions(
        interface=args.interface,
        channel=args.channel,
        record=args.record,
        plant=PybulletOptions(
            mount_x=args.mount_x, mount_from=args.mount_from, pushes=scenario.plant_pushes()
        ),
        faults=scenario.fault_plan(),
    )
    try:
        run_emulator(robot, bus, opts)
    except UnsafeNetworkError as e:
        print(f"hpfc sim: {e}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:
        print(f"hpfc sim: cannot open the bus: {e}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
