"""``hpfc demo``: a controller on the nominal plant or through the emulated bus, and its figures."""

from __future__ import annotations

import argparse
import json
import math
import sys

from hpfc_hil.cli.args import (
    NO_PROGRESS_HELP,
    positive,
)
from hpfc_hil.control import CONTROLLER_NAMES
from hpfc_hil.errors import (
    EXIT_OK,
    EXIT_USAGE,
)
from hpfc_hil.experiments.demo import demo, demo_over_bus


def add_parser(sub) -> None:
    """The ``demo`` verb on ``sub``."""
    demo_help = "run a controller on the in-process nominal plant (IV-B in short) and print figures"
    d = sub.add_parser("demo", help=demo_help, description=demo_help)
    d.add_argument(
        "--controller",
        choices=CONTROLLER_NAMES,
        default="proposed",
        help="proposed (the paper's), hpfc (conventional HPFC) or drac (DOB-based RAC); default proposed",
    )
    d.add_argument("--fx", type=positive("--fx", 50.0), default=2.0, help="F_x^ref [N] (default 2)")
    d.add_argument(
        "--position-seconds",
        type=positive("--position-seconds", 600.0),
        default=4.0,
        help="the joint move to q0_ref before force control [s] (default 4)",
    )
    d.add_argument(
        "--force-seconds",
        type=positive("--force-seconds", 600.0),
        default=30.0,
        help="force control [s] (default 30: the adaptive K_f approaches the wall 3 cm away at "
        "its derived approach speed, about 10 mm/s as shipped, and touches after about 3 s)",
    )
    d.add_argument("--json", action="store_true", help="print the figures as JSON")
    d.add_argument("--no-progress", action="store_true", help=NO_PROGRESS_HELP)
    d.add_argument(
        "--bus",
        action="store_true",
        help="run through the CAN stack: virtual bus, emulated CiA 402 drives and load cell, PyBullet arm",
    )
    d.add_argument(
        "--record", default=None, help="with --bus: write the bus traffic to this candump .log file"
    )


def run(args: argparse.Namespace, robot, cfg) -> int:
    """``hpfc demo``."""
    if args.record and not args.bus:
        print("hpfc demo: --record needs --bus (the nominal plant has no bus)", file=sys.stderr)
        return EXIT_USAGE
    sequence = (robot, cfg, args.controller, args.fx, args.position_seconds, args.force_seconds)
    mode = "off" if args.no_progress else None
    figures = (
        demo_over_bus(
            *sequence,
            record=args.record,
            progress_mode=mode,
            bus_yaml=args.config_dir / "bus.yaml" if args.config_dir else None,
        )
        if args.bus
        else demo(*sequence, progress_mode=mode)
    )
    if args.json:  # NaN (no contact in the run) is not JSON: null
        shown = {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in figures.items()}
        print(json.dumps({"controller": args.controller, "fx_ref": args.fx, **shown}, allow_nan=False))
    else:
        print(
            f"{args.controller} on the {'emulated arm over CAN' if args.bus else 'nominal plant'}: "
            f"joint move {args.position_seconds:g} s, "
            f"then F_x^ref = {args.fx:g} N for {args.force_seconds:g} s"
        )
        for k, v in figures.items():
            print(f"  {k:28s} {figure_text(k, v)}")
    return EXIT_OK


#: demo figures that are counts (printed without decimals)
COUNT_FIGURES = frozenset({"frames_received", "frames_sent", "cycles_with_missing_tpdo"})


def figure_text(name: str, v: float) -> str:
    """One demo figure: a count as a whole number, anything else with four decimals."""
    if name in COUNT_FIGURES or isinstance(v, int):
        return f"{int(v):10d}"
    return f"{v:10.4f}"
