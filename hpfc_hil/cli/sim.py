"""``hpfc sim``: the emulated arm on a bus until stopped."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from drivers.bus_config import INTERFACES
from hpfc_hil.cli.args import (
    PROFILE_HELP,
    nonnegative,
    positive,
)
from hpfc_hil.config import ConfigError
from hpfc_hil.errors import (
    EXIT_BUS,
    EXIT_CONFIG,
    EXIT_OK,
    EXIT_USAGE,
)
from sim_bus.plant_profiles import DEFAULT_PROFILE, profile_argument


def add_parser(sub) -> None:
    """The ``sim`` verb on ``sub``."""
    s = sub.add_parser(
        "sim",
        help="run the emulated arm (3 CiA 402 drives + load cell around PyBullet) on a bus until stopped",
        description="Run the emulated arm on a bus until SIGINT/SIGTERM; point the master or candump at it.",
    )
    s.add_argument(
        "--interface",
        choices=INTERFACES,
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
    s.add_argument(
        "--mount-x",
        type=positive("--mount-x", 1.0),
        default=None,
        help="mount face x [m] (default: the profile's)",
    )
    s.add_argument("--profile", type=profile_argument, default=DEFAULT_PROFILE, help=PROFILE_HELP)
    s.add_argument(
        "--mount-from",
        type=nonnegative("--mount-from", 1e6),
        default=0.0,
        help="simulated time when the mount is put in place [s]",
    )


def run(args: argparse.Namespace, robot, cfg) -> int:
    from drivers.bus_config import load_bus  # noqa: PLC0415 - PyBullet loads only for sim
    from drivers.bus_open import UnsafeNetworkError  # noqa: PLC0415
    from sim_bus.plant_profiles import plant_options  # noqa: PLC0415
    from sim_bus.scenario import EmulatorScenario, load_emulator_scenario  # noqa: PLC0415
    from sim_bus.standalone import SimOptions, run_emulator  # noqa: PLC0415

    try:
        bus = load_bus(args.config_dir / "bus.yaml" if args.config_dir else None)
        scenario = load_emulator_scenario(args.scenario, bus) if args.scenario else EmulatorScenario()
    except ConfigError as e:
        print(f"hpfc: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    opts = SimOptions(
        interface=args.interface,
        channel=args.channel,
        record=args.record,
        plant=plant_options(
            args.profile,
            **({} if args.mount_x is None else {"mount_x": args.mount_x}),
            mount_from=args.mount_from,
            pushes=scenario.plant_pushes(),
        ),
        faults=scenario.fault_plan(),
    )
    import can  # noqa: PLC0415

    from hpfc_hil.service.bus_hints import open_failure  # noqa: PLC0415

    try:
        run_emulator(robot, bus, opts)  # a ConfigError (an EDS it cannot serve): _guard_stdout
    except UnsafeNetworkError as e:
        print(f"hpfc sim: {e}", file=sys.stderr)
        return EXIT_USAGE
    except (OSError, can.CanError) as e:
        interface, channel = args.interface or bus.interface, args.channel or bus.channel
        print(f"hpfc sim: {open_failure(interface, channel, e)}", file=sys.stderr)
        return EXIT_BUS
    return EXIT_OK
