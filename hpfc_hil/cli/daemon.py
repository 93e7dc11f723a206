"""``hpfc daemon``: service.yaml with the flags' overrides, then the daemon
(:mod:`hpfc_hil.service.daemon`)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from drivers.bus_config import INTERFACES
from hpfc_base.schema import read_text
from hpfc_hil.cli.args import (
    PROFILE_HELP,
    nonnegative,
    positive,
)
from hpfc_hil.config import ConfigError, default_config_dir
from hpfc_hil.control import CONTROLLER_NAMES
from hpfc_hil.errors import (
    EXIT_CONFIG,
)
from sim_bus.plant_profiles import DEFAULT_PROFILE, profile_argument


def add_parser(sub) -> None:
    """The ``daemon`` verb on ``sub``."""
    dm = sub.add_parser("daemon", help="run the 1 kHz control daemon (bring-up, loop, Zenoh, systemd notify)")
    dm.add_argument(
        "--sim", action="store_true", help="the emulated arm in this process instead of bus.yaml's bus"
    )
    dm.add_argument(
        "--interface",
        choices=INTERFACES,
        default=None,
        help="python-can interface (default: bus.yaml)",
    )
    dm.add_argument("--channel", default=None, help="bus channel, e.g. can0 (default: bus.yaml)")
    dm.add_argument(
        "--config",
        type=Path,
        default=None,
        help="service config (default: service.yaml in the config dir); the flags below override it",
    )
    dm.add_argument(
        "--controller",
        choices=CONTROLLER_NAMES,
        default=None,
        help="proposed, hpfc or drac (default: service.yaml's controller)",
    )
    dm.add_argument("--gain-set", choices=("2N", "5N"), default=None, help="baseline gains (hpfc, drac)")
    dm.add_argument(
        "--listen",
        default=None,
        help="Zenoh endpoint to listen on: local (the Unix socket, the default; the only endpoint served "
        "without credentials), or e.g. tcp/127.0.0.1:7447 with service.yaml's auth_dir; off loopback tls/ or "
        "quic/ with the lab profile's mTLS",
    )
    _add_runtime_flags(dm)


def _add_runtime_flags(dm: argparse.ArgumentParser) -> None:
    """The daemon's real-time, supervisor and emulator flags (each overrides service.yaml)."""
    dm.add_argument("--fifo-priority", type=int, default=None, help="SCHED_FIFO priority 1-99 (0: off)")
    dm.add_argument("--cpus", type=int, nargs="*", default=None, help="CPU affinity")
    dm.add_argument("--mlockall", action="store_true", default=None, help="lock the process's memory")
    dm.add_argument(
        "--fault-reaction", choices=("zero_torque", "quick_stop"), default=None, help="how a fault is met"
    )
    dm.add_argument("--seconds", type=positive("--seconds", 1e7), default=None, help="stop after this long")
    dm.add_argument(
        "--sim-profile", type=profile_argument, default=DEFAULT_PROFILE, help="--sim: " + PROFILE_HELP
    )
    dm.add_argument(
        "--sim-mount-from",
        type=nonnegative("--sim-mount-from", 1e6),
        default=0.0,
        help="--sim: earliest time the mount appears [s]; it waits for the arm to be out of its way",
    )
    dm.add_argument(
        "--overrun-limit",
        type=int,
        default=None,
        help="consecutive overruns that fault the loop (service.yaml; at least 1000 with --sim)",
    )
    dm.add_argument(
        "--missed-limit",
        type=int,
        default=None,
        help="deadlines missed in one stall that fault the loop (service.yaml; 100000 with --sim, "
        "whose emulated arm stalls with the loop: a stall is counted there, not faulted)",
    )
    dm.add_argument(
        "--missing-cycles",
        type=int,
        default=None,
        help="cycles a TPDO may be missing before a fault (service.yaml; at least 50 with --sim, "
        "whose emulator shares this interpreter and its scheduling)",
    )


def service_config(args: argparse.Namespace):
    """service.yaml with the command line's overrides, checked as one config."""

    from hpfc_base.schema import build  # noqa: PLC0415
    from hpfc_hil.config.service import ServiceConfig, load_service  # noqa: PLC0415

    base = load_service(args.config or (args.config_dir / "service.yaml" if args.config_dir else None))
    d = dataclasses.asdict(base)
    top = {"controller": args.controller, "gain_set": args.gain_set}
    d.update({k: v for k, v in top.items() if v is not None})
    if args.listen is not None:
        d["zenoh_listen"] = [args.listen]
    rt = {"fifo_priority": args.fifo_priority, "cpus": args.cpus, "lock_memory": args.mlockall}
    d["realtime"].update({k: v for k, v in rt.items() if v is not None})
    sv = {
        "overrun_limit": args.overrun_limit,
        "missed_limit": args.missed_limit,
        "missing_cycles": args.missing_cycles,
        "fault_reaction": args.fault_reaction,
    }
    d["supervisor"].update({k: v for k, v in sv.items() if v is not None})
    if args.sim:  # the in-process emulator shares this interpreter and its scheduling
        if args.overrun_limit is None:
            d["supervisor"]["overrun_limit"] = max(1000, d["supervisor"]["overrun_limit"])
        if args.missing_cycles is None:
            d["supervisor"]["missing_cycles"] = max(50, d["supervisor"]["missing_cycles"])
        if args.missed_limit is None:  # the emulated arm stalls with the loop (its time is SYNCs):
            d["supervisor"]["missed_limit"] = 100_000  # a stall is counted, not faulted

        # the in-process emulator's own stalls make long on-time runs rare on a busy machine
        d["supervisor"]["overrun_clear_cycles"] = min(10, d["supervisor"]["overrun_clear_cycles"])
    try:
        return build(ServiceConfig, d)
    except ConfigError as e:  # an override out of range: name the flag's key
        raise ConfigError(f"hpfc daemon options: {e.path}", e.value, e.accepted, e.problem) from None


def run(args: argparse.Namespace, robot, cfg) -> int:
    """``hpfc daemon``: config errors here give :data:`EXIT_CONFIG`; after that the code
    of :func:`hpfc_hil.service.daemon.run_daemon`, unchanged (0, 3, 5, 6, 7 or 9)."""
    from drivers.bus_config import load_bus  # noqa: PLC0415
    from hpfc_hil.service.daemon import DaemonOptions, run_daemon  # noqa: PLC0415

    service_dir = args.config.resolve().parent if args.config else (args.config_dir or default_config_dir())
    try:
        bus = load_bus(args.config_dir / "bus.yaml" if args.config_dir else None)
        service = service_config(args)
        zenoh_file = service_dir / service.zenoh_config
        if not zenoh_file.is_file():
            raise ConfigError(
                "service.yaml: zenoh_config",
                service.zenoh_config,
                f"a Zenoh config file in {service_dir}",
                "is not there",
            )
        read_text(zenoh_file, "a readable UTF-8 Zenoh config file")
    except ConfigError as e:
        print(f"hpfc: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    opts = DaemonOptions(
        service=service,
        sim=args.sim,
        interface=args.interface,
        channel=args.channel,
        seconds=args.seconds,
        sim_mount_from=args.sim_mount_from,
        sim_profile=args.sim_profile,
        config_dir=service_dir,
    )
    return run_daemon(robot, cfg, bus, opts)
