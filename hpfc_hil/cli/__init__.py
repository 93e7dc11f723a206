"""The ``hpfc`` command line: demo, emulator, experiments, the control daemon and its clients.

Bad input ends with one message naming the value and the accepted range, and a documented
exit code (:data:`hpfc_hil.errors.EXIT_TABLE`, also in ``hpfc --help``), never a traceback: flags and
arguments are checked by argparse ``type=`` validators (exit 2), config and scenario files
by :mod:`hpfc_hil.config` (exit 3).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import signal
import sys
import textwrap
import threading
import time
from pathlib import Path

from drivers.bus_config import INTERFACES
from hpfc_base.schema import ENDPOINT_FORMS, NO_VALUE, Bounds, endpoint_problem, field_bounds, read_text
from hpfc_hil.calibration.command import add_parser as add_calibrate_parser
from hpfc_hil.calibration.command import run as run_calibrate
from hpfc_hil.cli.bus import add_bus_parser, run_bus
from hpfc_hil.cli.identify import add_identify_parser, run_identify
from hpfc_hil.config import ConfigError, default_config_dir, load_controller, load_robot
from hpfc_hil.config.controller import PfcConfig
from hpfc_hil.control import CONTROLLER_NAMES
from hpfc_hil.errors import (
    EXIT_BUS,
    EXIT_CLUSTER,
    EXIT_CONFIG,
    EXIT_NO_DAEMON,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_TABLE,
    EXIT_USAGE,
    HpfcError,
)
from hpfc_hil.experiments.demo import demo, demo_over_bus
from sim_bus.plant_profiles import DEFAULT_PROFILE, profile_argument

PROFILE_HELP = (
    "emulator physics: a profile name or a .yaml path (sim_bus/plant_profiles.py; default paper-fit: "
    "fitted to the paper's Table IV-B; steel-mount: the stress case, flexible joints and a 1 MN/m cell; "
    "soft: a cheap quiet plant, rigid joints and a 1 kN/m damped contact)"
)

log = logging.getLogger("hpfc")

NO_PROGRESS_HELP = (
    "no progress on stderr (default: a bar on a terminal, a line per 10 %% elsewhere; "
    "$HPFC_PROGRESS=auto|bar|lines|off)"
)

#: accepted ``--timeout`` of the client commands [s]
TIMEOUT_MAX = 3600.0


def _number(name: str, lo: float, hi: float, lo_open: bool = True, hi_open: bool = False, unit: str = ""):
    """argparse type: a finite number in (lo, hi] (``lo_open``/``hi_open`` choose the
    brackets); the error names the value, what is wrong with it and the range."""
    accepted = (
        "a finite number"
        if (lo, hi) == (-math.inf, math.inf)
        else f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    )
    accepted += f" {unit}" if unit else ""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} = {text!r} is not a number; accepted: {accepted}"
            ) from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} = {text!r} is not finite; accepted: {accepted}")
        if not ((v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)):
            raise argparse.ArgumentTypeError(f"{name} = {text!r} is out of range; accepted: {accepted}")
        return v

    return parse


def _bounded(name: str, b: Bounds, unit: str = ""):
    """argparse type: a number within the config field bounds ``b`` (both ends bounded)."""
    lo, hi = (b.gt if b.gt is not None else b.ge), (b.lt if b.lt is not None else b.le)
    if lo is None or hi is None:
        raise ValueError(f"{name}: bounds {b} are open-ended")  # programming error
    return _number(name, lo, hi, lo_open=b.gt is not None, hi_open=b.lt is not None, unit=unit)


def _positive_int(name: str, hi: int):
    """argparse type: a whole number in [1, hi]; the error names the value and the range."""
    accepted = f"a whole number in [1, {hi}]"

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} = {text!r} is not a whole number; accepted: {accepted}"
            ) from None
        if not 1 <= v <= hi:
            raise argparse.ArgumentTypeError(f"{name} = {text!r} is out of range; accepted: {accepted}")
        return v

    return parse


def _finite(name: str):
    """argparse type: any finite number (the daemon checks the range it accepts)."""
    return _number(name, -math.inf, math.inf, lo_open=True, hi_open=True)


def _endpoint(name: str):
    """argparse type: a Zenoh endpoint (:func:`~hpfc_base.schema.endpoint_problem`)."""

    def parse(text: str) -> str:
        problem = endpoint_problem(text)
        if problem is not None:
            raise argparse.ArgumentTypeError(f"{name} = {text!r} {problem}; accepted: {ENDPOINT_FORMS}")
        return text

    return parse


def _positive(name: str, hi: float, unit: str = ""):
    """argparse type: a finite number in (0, hi]."""
    return _number(name, 0.0, hi, unit=unit)


def _epilog() -> str:
    """The table of exit codes for ``hpfc --help`` (:data:`hpfc_hil.errors.EXIT_TABLE`)."""
    rows = "\n".join(
        textwrap.fill(
            f"{e.meaning} [{e.verbs}]",
            96,
            initial_indent=f"  {e.code.value:<2d}  ",
            subsequent_indent="      ",
        )
        for e in EXIT_TABLE
    )
    return f"exit codes (clients: status ... watch):\n{rows}"


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version  # noqa: PLC0415

    try:
        return f"hpfc-hil {version('hpfc-hil')}"
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "hpfc-hil (not installed)"


DESCRIPTION = (
    "Run the robust hybrid position/force controller (IDOB + PFC with torque constraints + implicit "
    "force law + LM IK) of a planar 3-link arm over CANopen: a demo on the nominal plant or through the "
    "emulated CAN bus, the emulator itself, the paper's experiments, the 1 kHz control daemon, the "
    "clients that command it, its Rerun dashboard and the bus tools. `hpfc VERB --help` tells more."
)


def _global_flags(defaults: bool) -> argparse.ArgumentParser:
    """--config-dir and -v, accepted before the verb (``defaults``: the top parser) and after
    it (no defaults there, so that a flag given before the verb is not reset)."""
    g = argparse.ArgumentParser(add_help=False)
    keep = {} if defaults else {"default": argparse.SUPPRESS}
    g.add_argument(
        "--config-dir",
        type=Path,
        help="directory with robot.yaml, controller.yaml, bus.yaml, service.yaml "
        "(default: the shipped config/)",
        **({"default": None} if defaults else keep),
    )
    g.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="debug logging (also canopen's and python-can's)",
        **({"default": False} if defaults else keep),
    )
    return g


class _Parser(argparse.ArgumentParser):
    """The top parser: the three positionals of ``ref`` and ``tref`` (:func:`_three`) are
    read back as one list, ``args.values``."""

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        ns, rest = super().parse_known_args(args, namespace)
        if hasattr(ns, "_value0"):
            ns.values = [getattr(ns, f"_value{i}") for i in range(3)]
            for i in range(3):
                delattr(ns, f"_value{i}")
        return ns, rest


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="hpfc",
        description=DESCRIPTION,
        epilog=_epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        parents=[_global_flags(defaults=True)],
    )
    p.add_argument("--version", action="version", version=_version())
    top_sub = p.add_subparsers(
        dest="command", required=True, metavar="VERB", help="`hpfc VERB --help` for each"
    )

    class _Sub:
        """``add_subparsers()`` whose verbs' descriptions default to their help."""

        def add_parser(self, name: str, **kw):
            kw.setdefault("description", kw.get("help"))
            return top_sub.add_parser(name, **kw)

    _build_verbs(_Sub())
    _flags_on_nested(p, _global_flags(defaults=False))
    return p


def _flags_on_nested(p: argparse.ArgumentParser, flags: argparse.ArgumentParser) -> None:
    """Give every verb's and sub-verb's parser (``demo``, ``bus scan``, ``config schema``)
    the global flags too, without defaults (a flag given before the verb stays)."""
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                if not any("--config-dir" in a.option_strings for a in child._actions):
                    for a in flags._actions:
                        if a.option_strings and a.option_strings != ["-h", "--help"]:
                            child._add_action(a)
                _flags_on_nested(child, flags)


def _build_verbs(sub) -> None:
    """Every verb of ``hpfc`` on ``sub`` (the verbs' ``add_subparsers``)."""
    demo_help = "run a controller on the in-process nominal plant (IV-B in short) and print figures"
    d = sub.add_parser("demo", help=demo_help, description=demo_help)
    d.add_argument(
        "--controller",
        choices=CONTROLLER_NAMES,
        default="proposed",
        help="proposed (the paper's), hpfc (conventional HPFC) or drac (DOB-based RAC); default proposed",
    )
    d.add_argument("--fx", type=_positive("--fx", 50.0), default=2.0, help="F_x^ref [N] (default 2)")
    d.add_argument(
        "--position-seconds",
        type=_positive("--position-seconds", 600.0),
        default=4.0,
        help="the joint move to q0_ref before force control [s] (default 4)",
    )
    d.add_argument(
        "--force-seconds",
        type=_positive("--force-seconds", 600.0),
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
        type=_positive("--mount-x", 1.0),
        default=None,
        help="mount face x [m] (default: the profile's)",
    )
    s.add_argument("--profile", type=profile_argument, default=DEFAULT_PROFILE, help=PROFILE_HELP)
    s.add_argument(
        "--mount-from",
        type=_nonnegative("--mount-from", 1e6),
        default=0.0,
        help="simulated time when the mount is put in place [s]",
    )
    add_bus_parser(sub)
    add_calibrate_parser(sub, _positive_int, NO_PROGRESS_HELP)
    add_identify_parser(sub)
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
        type=_positive_int("--jobs", 64),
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
    dm.add_argument("--fifo-priority", type=int, default=None, help="SCHED_FIFO priority 1-99 (0: off)")
    dm.add_argument("--cpus", type=int, nargs="*", default=None, help="CPU affinity")
    dm.add_argument("--mlockall", action="store_true", default=None, help="lock the process's memory")
    dm.add_argument(
        "--fault-reaction", choices=("zero_torque", "quick_stop"), default=None, help="how a fault is met"
    )
    dm.add_argument("--seconds", type=_positive("--seconds", 1e7), default=None, help="stop after this long")
    dm.add_argument(
        "--sim-profile", type=profile_argument, default=DEFAULT_PROFILE, help="--sim: " + PROFILE_HELP
    )
    dm.add_argument(
        "--sim-mount-from",
        type=_nonnegative("--sim-mount-from", 1e6),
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
    for name, help_ in (
        ("status", "mode, fault and loop counters of the running daemon"),
        ("position", "joint move to q0_ref"),
        ("stop", "torque off, latched: every motion command is refused until resume"),
        ("resume", "clear a stop (the arm stays at zero torque, idle, until position)"),
        ("fault-reset", "leave fault for idle once the cause is gone (bus faults: bring-up first)"),
    ):
        c = sub.add_parser(name, help=help_)
        _client_args(c, timeout=30.0 if name == "fault-reset" else 5.0)
    c = sub.add_parser("ref", help="workspace reference X Y PHI [m, m, rad], or --joint Q1 Q2 Q3 [rad]")
    _three(
        c,
        ("X|Q1", "Y|Q2", "PHI|Q3"),
        _finite("ref value"),
        (
            "x [m] of the tip; with --joint q1 [rad]",
            "y [m]; with --joint q2 [rad]",
            "phi [rad]; with --joint q3 [rad]",
        ),
    )
    c.add_argument("--joint", action="store_true", help="the three values are joint angles [rad]")
    _client_args(c)
    c = sub.add_parser("force", help="force control: `force on --fx N` or `force off`")
    c.add_argument(
        "state", choices=("on", "off"), help="on: force control along x with --fx; off: back to hold"
    )
    c.add_argument("--fx", type=_finite("--fx"), default=None, help="F_x^ref [N] (with on)")
    _client_args(c)
    t_ref = field_bounds(PfcConfig, "t_ref")  # exactly controller.yaml's range for pfc.t_ref
    c = sub.add_parser("tref", help=f"PFC target response times T1 T2 T3 [s], each {t_ref.describe()}")
    _three(
        c,
        ("T1", "T2", "T3"),
        _bounded("T_ref", t_ref, unit="s"),
        tuple(f"target response time of joint {i} [s]" for i in (1, 2, 3)),
    )
    _client_args(c)
    db = sub.add_parser(
        "dashboard",
        help="the daemon's telemetry, live, in Rerun (or a recorded run to .rrd with --from)",
        description="Subscribe to the daemon's telemetry on Zenoh and stream it to Rerun with the "
        "dashboard's layout: the native viewer (--spawn), a running viewer (--viewer URL), the web "
        "viewer served on 127.0.0.1 (--serve-web), and/or a .rrd file (--save). With --from, turn a "
        "reproduction CSV or a raw telemetry .bin into a .rrd instead.",
    )
    db.add_argument(
        "--connect",
        type=_endpoint("--connect"),
        default="local",
        help="the daemon's Zenoh endpoint: local (its Unix socket, the default) or e.g. tcp/127.0.0.1:7447 "
        "with --credentials (every endpoint but the Unix socket needs them)",
    )
    db.add_argument(
        "--credentials",
        type=Path,
        default=None,
        help="NAME.cred from `hpfc auth init` when the daemon has roles (default: $HPFC_CREDENTIALS)",
    )
    db.add_argument("--spawn", action="store_true", help="start the native Rerun viewer")
    db.add_argument("--viewer", default=None, help="a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    db.add_argument("--serve-web", action="store_true", help="serve the web viewer on 127.0.0.1")
    db.add_argument("--web-port", type=int, default=9090, help="--serve-web: HTTP port (default 9090)")
    db.add_argument("--grpc-port", type=int, default=9876, help="--serve-web: gRPC port (default 9876)")
    db.add_argument("--save", type=Path, default=None, help="write the recording to this .rrd")
    db.add_argument("--record-raw", type=Path, default=None, help="also write the raw samples to this .bin")
    db.add_argument("--mcap", type=Path, default=None, help="write every sample to this .mcap (Foxglove)")
    db.add_argument("--from", dest="source", type=Path, default=None, help="offline: a .csv or .bin")
    db.add_argument(
        "--window", type=_positive("--window", 3600.0), default=10.0, help="seconds the plots show (10)"
    )
    db.add_argument("--seconds", type=_positive("--seconds", 1e7), default=None, help="stop after this long")
    db.add_argument(
        "--mount-x", type=_number("--mount-x", -5.0, 5.0), default=0.48, help="face of the mount drawn [m]"
    )
    db.add_argument("--no-mount", action="store_true", help="draw no mount")
    db.add_argument(
        "--wait", action="store_true", help="start even if no daemon answers yet (default: exit 4 then)"
    )
    db.add_argument(
        "--live-rate",
        type=_positive("--live-rate", 1000.0),
        default=200.0,
        help="samples per second sent to viewers (default 200; 1000 = every cycle); --save keeps every cycle",
    )
    au = sub.add_parser(
        "auth",
        help="roles on the command channel: `auth init DIR --operator NAME --observer NAME`",
        description="Write DIR (0700): users.txt (the daemon's dictionary), roles.json and one NAME.cred "
        "(0600) per user, with new random passwords. Point service.yaml's auth_dir at DIR; give "
        "each NAME.cred to its user (--credentials FILE or $HPFC_CREDENTIALS).",
    )
    au.add_argument("action", choices=("init",), help="init: make the directory")
    au.add_argument("dir", type=Path, help="the directory to write")
    au.add_argument("--operator", nargs="*", default=[], help="users who may command the arm")
    au.add_argument("--observer", nargs="*", default=[], help="users who may only read status and telemetry")
    au.add_argument(
        "--lab",
        action="store_true",
        help="the lab profile: a private CA, the daemon's certificate and one client certificate per user "
        "(mTLS; identities are certificate names)",
    )
    au.add_argument(
        "--host", nargs="*", default=[], help="--lab: names or addresses the daemon is reached at"
    )
    c = sub.add_parser("watch", help="print the daemon's status twice a second")
    c.add_argument(
        "--seconds",
        type=_positive("--seconds", 1e7, unit="s"),
        default=None,
        help="stop after this long (default: until Ctrl-C)",
    )
    _client_args(c)
    cf = sub.add_parser(
        "config",
        help="config files: `config schema [--out DIR]` writes a JSON Schema for each",
        description="Write NAME.schema.json for each config file (robot, controller, bus, service and the "
        "scenario files), generated from the same definitions the loader checks with; YAML language "
        "servers complete and check a config file whose first line names its schema.",
    )
    cf_sub = cf.add_subparsers(
        dest="config_command", required=True, metavar="ACTION", help="schema: the JSON Schemas"
    )
    cs = cf_sub.add_parser(
        "schema",
        help="write the schemas (default: schema/ in the config dir)",
        description="Write the JSON Schemas (default: schema/ in the config dir) and print their paths.",
    )
    cs.add_argument(
        "--out",
        type=Path,
        default=None,
        help="directory to write the schemas to (default: CONFIG_DIR/schema)",
    )


def _three(c: argparse.ArgumentParser, names: tuple[str, ...], kind, helps: tuple[str, ...]) -> None:
    """Three positionals, each with its own name in the usage (``X|Q1 Y|Q2 PHI|Q3``), read
    back as ``args.values`` (:class:`_Parser`). One ``nargs=3`` argument would show ``V V V``,
    and a tuple metavar breaks Python 3.11's help for positionals."""
    for i, (name, help_) in enumerate(zip(names, helps, strict=True)):
        c.add_argument(f"_value{i}", type=kind, metavar=name, help=help_)


def _client_args(c: argparse.ArgumentParser, timeout: float = 5.0) -> None:
    """--connect, --json and --timeout of the client commands, each checked on parsing."""
    c.add_argument(
        "--connect",
        type=_endpoint("--connect"),
        default="local",
        help="the daemon's Zenoh endpoint: local (its Unix socket, the default) or e.g. tcp/127.0.0.1:7447 "
        "with --credentials (every endpoint but the Unix socket needs them)",
    )
    c.add_argument(
        "--credentials",
        type=Path,
        default=None,
        help="NAME.cred from `hpfc auth init` when the daemon has roles (default: $HPFC_CREDENTIALS)",
    )
    c.add_argument("--json", action="store_true", help="print the reply as JSON")
    c.add_argument(
        "--timeout",
        type=_positive("--timeout", TIMEOUT_MAX, unit="s"),
        default=timeout,
        help=f"seconds to wait for the daemon, (0, {TIMEOUT_MAX:g}] (default {timeout:g})",
    )


def _client_zenoh_file() -> Path:
    """``zenoh.json5`` of the config dir, the base of every client session (what
    :func:`hpfc_hil.service.zenoh_io.session_config` reads by default), once it is known to be
    readable UTF-8; else :class:`HpfcError` with :data:`EXIT_CONFIG`."""
    zfile = default_config_dir() / "zenoh.json5"
    try:
        read_text(zfile, "a Zenoh JSON5 config file")
    except ConfigError as e:
        raise HpfcError(EXIT_CONFIG, f"hpfc: config error: {e}") from None
    return zfile


def _open_session(verb: str, endpoint: str, user_password: tuple[str, str | dict] | None = None):
    """A Zenoh client session to the daemon at ``endpoint`` (already checked by
    :func:`_endpoint`), with ``config/zenoh.json5`` as its base.

    Raises :class:`HpfcError`: :data:`EXIT_CONFIG` when that file cannot be read, is not
    UTF-8 or is refused by Zenoh; :data:`EXIT_NO_DAEMON` when the session cannot open.
    """
    import zenoh  # noqa: PLC0415 - only the client commands need it

    from hpfc_hil.service.zenoh_io import error_text, session_config  # noqa: PLC0415

    zfile = _client_zenoh_file()
    try:
        cfg = session_config(connect=[endpoint], path=zfile)
        if user_password is not None:
            from hpfc_hil.service.access import apply_client  # noqa: PLC0415

            apply_client(cfg, *user_password)
    except zenoh.ZError as e:
        problem = f"is refused by Zenoh ({error_text(e)})"
        err = ConfigError(str(zfile), NO_VALUE, "a Zenoh JSON5 config file", problem)
        raise HpfcError(EXIT_CONFIG, f"hpfc: config error: {err}") from None
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as e:
        raise HpfcError(
            EXIT_NO_DAEMON,
            f"hpfc {verb}: no Zenoh session to reach the daemon at {endpoint} could be opened: "
            f"{error_text(e)}",
        ) from None


def _client(args: argparse.Namespace, robot) -> int:
    import zenoh  # noqa: PLC0415 - only the client commands need it

    from hpfc_hil.service.zenoh_io import NoDaemonError, command, error_text  # noqa: PLC0415

    name, payload = {
        "status": ("status", None),
        "position": ("position", None),
        "stop": ("stop", None),
        "resume": ("resume", None),
        "fault-reset": ("fault_reset", None),
        "tref": ("tref", {"t_ref": getattr(args, "values", None)}),
        "watch": ("status", None),
    }.get(args.command, (None, None))
    if args.command == "ref":
        v = args.values
        name, payload = (
            ("ref_joint", {"q": v}) if args.joint else ("ref", {"x": v[0], "y": v[1], "phi": v[2]})
        )
    elif args.command == "force":
        if args.state == "on" and args.fx is None:
            print("hpfc force on: --fx is required (F_x^ref in N)", file=sys.stderr)
            return EXIT_USAGE
        name, payload = ("force_on", {"fx": args.fx}) if args.state == "on" else ("force_off", None)
    session = _open_session(args.command, args.connect, args.user_password)
    user = args.user_password[0] if args.user_password else None
    latest: list[bytes] = []
    if args.command == "watch":
        from hpfc_hil.service.zenoh_io import TELEMETRY_KEY  # noqa: PLC0415

        def keep(sample) -> None:
            latest[:] = [bytes(sample.payload.to_bytes())]

        session.declare_subscriber(TELEMETRY_KEY, keep)
    try:
        deadline = (
            None if args.command != "watch" or args.seconds is None else time.monotonic() + args.seconds
        )
        while True:
            try:
                reply = command(session, name, payload, timeout=args.timeout, user=user)
            except zenoh.ZError as e:
                print(f"hpfc {args.command}: Zenoh failed: {error_text(e)}", file=sys.stderr)
                return EXIT_NO_DAEMON
            except NoDaemonError as e:
                print(
                    f"hpfc {args.command}: {e} (is `hpfc daemon` running and listening on {args.connect}?)",
                    file=sys.stderr,
                )
                return EXIT_NO_DAEMON
            if args.json:
                print(json.dumps(reply))
            elif not reply.get("ok"):
                pass
            elif args.command in ("status", "watch"):
                print(
                    f"mode {reply['mode']}"
                    + (f" (fault: {reply['fault']})" if reply["fault"] else "")
                    + f"  cycles {reply['cycles']}  on time (last 100) {reply['deadline_met_last_100']}%"
                    + f"  overruns {reply['overruns']}",
                    flush=True,
                )
            else:
                print("ok")
            if args.command == "watch" and latest and not args.json:
                print("  " + _telemetry_line(latest[-1], robot.torque_limits), flush=True)
            if not reply.get("ok"):
                print(f"hpfc {args.command}: refused: {reply.get('error')}", file=sys.stderr)
                return EXIT_REFUSED
            if args.command != "watch" or (deadline is not None and time.monotonic() >= deadline):
                return EXIT_OK
            time.sleep(0.5)
    except KeyboardInterrupt:
        return EXIT_OK
    finally:
        session.close()


def _telemetry_line(data: bytes, lim: tuple[float, ...]) -> str:
    """The latest sample in one line: forces, workspace against references, torques
    against limits, loop timing."""
    from hpfc_hil.service.telemetry import decode  # noqa: PLC0415

    s = decode(data)
    taus = " ".join(
        f"{t:+6.2f}/{m:.1f}{'!' if sat else ''}" for t, m, sat in zip(s.tau, lim, s.saturated, strict=True)
    )
    return (
        f"F {s.force:6.3f} N (ref {s.fx_ref:.2f})  X ({s.X_hat[0]:.4f}, {s.X_hat[1]:+.4f}, {s.X_hat[2]:+.4f})"
        f" ref ({s.X_ref[0]:.4f}, {s.X_ref[1]:+.4f}, {s.X_ref[2]:+.4f})  tau {taus} N m"
        f"  latency {s.latency * 1e6:5.0f} us  compute {s.compute * 1e6:4.0f} us"
    )


def _nonnegative(name: str, hi: float):
    return _number(name, 0.0, hi, lo_open=False)


def _auth(args: argparse.Namespace) -> int:
    from hpfc_hil.service import access  # noqa: PLC0415

    try:
        made = access.init(args.dir, args.operator, args.observer, lab=args.lab, hosts=tuple(args.host))
    except access.AccessError as e:
        print(f"hpfc auth: {e}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:
        print(f"hpfc auth: cannot write {args.dir}: {e.strerror or e}", file=sys.stderr)
        return EXIT_CONFIG
    for path in made:
        print(path)
    print(f"set auth_dir: {args.dir.resolve()} in service.yaml; give each NAME.cred to its user")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Run ``hpfc`` with ``argv``; return the exit code (:data:`hpfc_hil.errors.EXIT_TABLE`). A usage
    error raises ``SystemExit(2)`` from argparse after printing its message."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    # canopen logs every SDO timeout at ERROR ("Transfer aborted by client"); bring-up
    # reports the one that matters with its node and object, so the rest is for -v only
    logging.getLogger("canopen").setLevel(logging.DEBUG if args.verbose else logging.CRITICAL)
    if args.command == "config":  # before robot.yaml is loaded: a broken one must not block it
        from hpfc_hil.config.schemas import run_config_schema  # noqa: PLC0415

        out = args.out or (args.config_dir / "schema" if args.config_dir else None)
        return _guard_stdout(lambda: run_config_schema(out))
    if getattr(args, "connect", None) is not None:
        from hpfc_hil.service import access, endpoints  # noqa: PLC0415

        args.connect = endpoints.resolve([args.connect])[0]
        try:
            endpoints.check_for_client(args.connect)
        except endpoints.EndpointError as e:
            print(f"hpfc {args.command}: {e}", file=sys.stderr)
            return EXIT_NO_DAEMON
        cred = getattr(args, "credentials", None) or os.environ.get("HPFC_CREDENTIALS")
        try:
            args.user_password = access.read_credentials(Path(cred)) if cred else None
        except access.AccessError as e:
            print(f"hpfc {args.command}: {e}", file=sys.stderr)
            return EXIT_CONFIG
    try:
        robot = load_robot(args.config_dir / "robot.yaml" if args.config_dir else None)
        cfg = load_controller(args.config_dir / "controller.yaml" if args.config_dir else None)
    except ConfigError as e:
        print(f"hpfc: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    return _guard_stdout(lambda: _run(args, robot, cfg))


def _guard_stdout(run) -> int:
    """``run()``'s exit code, its output flushed here; the errors every verb may meet on
    the way: :class:`HpfcError`, a config error found late (a bus.yaml or EDS that only
    this verb reads), and a reader that closed stdout (`hpfc watch --json | head`)."""
    try:
        code = run()
        sys.stdout.flush()  # here, not at exit: a reader that is gone is met below
        return code
    except HpfcError as e:
        print(e.message, file=sys.stderr)
        return e.code
    except ConfigError as e:
        print(f"hpfc: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    except BrokenPipeError:
        if not _stdout_gone():
            raise  # another pipe broke (a socket, a worker): that is an error, not the reader
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # the interpreter's final flush must not fail too
        return EXIT_OK


def _stdout_gone() -> bool:
    """Is standard output a pipe or socket whose reader has closed it?"""
    import select  # noqa: PLC0415

    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poller.poll(0))
    except (OSError, ValueError):
        return False


#: the optional extras (pyproject.toml) and every module of each that its verbs import (an
#: install from before ``mcap`` joined the dashboard extra has rerun without it)
EXTRA_MODULES = {
    "emulator": ("pybullet",),
    "plots": ("matplotlib",),
    "dashboard": ("rerun", "mcap"),
    "calibrate": ("optuna", "cmaes"),
    "cluster": ("distributed",),
}


def extras_needed(args: argparse.Namespace) -> tuple[str, ...]:
    """The extras a parsed command needs beyond the controller PC's install."""
    c = args.command
    cluster = ("cluster",) if getattr(args, "cluster", None) else ()
    if c == "sim" or (c == "demo" and args.bus) or (c in ("daemon", "identify") and args.sim):
        return ("emulator",)
    if c == "calibrate":
        return ("emulator", "plots", "calibrate", *cluster)
    if c == "reproduce":
        return ("emulator", "plots", *cluster)
    if c == "dashboard":
        return ("dashboard",)
    return ()


def missing_extras(args: argparse.Namespace) -> list[tuple[str, str]]:
    """(extra, module) of each module a parsed command needs that is not installed."""
    import importlib.util  # noqa: PLC0415

    return [
        (e, m) for e in extras_needed(args) for m in EXTRA_MODULES[e] if importlib.util.find_spec(m) is None
    ]


def _run(args: argparse.Namespace, robot, cfg) -> int:
    """Dispatch the parsed command (config already loaded)."""
    missing = missing_extras(args)
    if missing:
        names = ", ".join(f"{e} ({m} is not installed)" for e, m in missing)
        extras = ",".join(dict.fromkeys(e for e, _ in missing))
        print(
            f"hpfc {args.command}: needs the extra {names}; accepted: "
            f"pip install 'hpfc-hil[{extras}]' (or [all])",
            file=sys.stderr,
        )
        return EXIT_CONFIG
    if args.command in (
        "status",
        "position",
        "stop",
        "resume",
        "fault-reset",
        "ref",
        "force",
        "tref",
        "watch",
    ):
        return _client(args, robot)
    if args.command == "daemon":
        return _daemon(args, robot, cfg)
    if args.command == "auth":
        return _auth(args)
    if args.command == "dashboard":
        return _dashboard(args, robot)
    if args.command == "identify":
        return run_identify(args)
    if args.command == "calibrate":
        return run_calibrate(args, robot, cfg, args.config_dir / "bus.yaml" if args.config_dir else None)
    if args.command == "reproduce":
        return _reproduce(args, robot, cfg)
    if args.command == "sim":
        return _sim(args, robot)
    if args.command == "bus":
        return run_bus(args, args.config_dir)
    if args.command == "demo":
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
            shown = {
                k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in figures.items()
            }
            print(json.dumps({"controller": args.controller, "fx_ref": args.fx, **shown}, allow_nan=False))
        else:
            print(
                f"{args.controller} on the {'emulated arm over CAN' if args.bus else 'nominal plant'}: "
                f"joint move {args.position_seconds:g} s, "
                f"then F_x^ref = {args.fx:g} N for {args.force_seconds:g} s"
            )
            for k, v in figures.items():
                print(f"  {k:28s} {_figure(k, v)}")
    return EXIT_OK


#: demo figures that are counts (printed without decimals)
COUNT_FIGURES = frozenset({"frames_received", "frames_sent", "cycles_with_missing_tpdo"})


def _figure(name: str, v: float) -> str:
    """One demo figure: a count as a whole number, anything else with four decimals."""
    if name in COUNT_FIGURES or isinstance(v, int):
        return f"{int(v):10d}"
    return f"{v:10.4f}"


def service_config(args: argparse.Namespace):
    """service.yaml with the command line's overrides, checked as one config."""
    import dataclasses  # noqa: PLC0415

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


def _daemon(args: argparse.Namespace, robot, cfg) -> int:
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


def _daemon_answers(endpoint: str, timeout: float = 2.0, user_password=None) -> bool:
    """Whether a daemon answers ``status`` at ``endpoint``; :class:`HpfcError` as
    :func:`_open_session`."""
    from hpfc_hil.service.zenoh_io import NoDaemonError, command  # noqa: PLC0415

    session = _open_session("dashboard", endpoint, user_password)
    try:
        command(session, "status", timeout=timeout, user=user_password[0] if user_password else None)
        return True
    except NoDaemonError:
        return False
    finally:
        session.close()


def _unwritable(path: Path | None) -> str:
    """Why ``path`` cannot be written ("" if it looks writable, or if there is none), found
    before any viewer, session or input is opened, and without creating anything: the file
    if it exists, else its nearest existing directory. (The write itself may still fail:
    see :func:`_output_error`.)"""
    if path is None:
        return ""
    try:
        if path.is_dir():
            return "it is a directory"
        if path.exists():
            return "" if os.access(path, os.W_OK) else "not writable"
        parent = path.parent
        while not parent.exists():
            parent = parent.parent
    except PermissionError as e:  # a directory on the way that this user may not enter
        return f"{e.filename or path} is not accessible"
    if not parent.is_dir():
        return f"{parent} is not a directory"
    return "" if os.access(parent, os.W_OK | os.X_OK) else f"{parent} is not writable"


def _output_error(e: OSError, *paths: Path | None) -> str:
    """The message for an output of ``paths`` that failed as it was written ("" if ``e``
    is about something else)."""
    failed = [Path(f).absolute() for f in (e.filename, e.filename2) if f]
    for p in paths:
        if p is None:
            continue
        out = p.absolute()
        # the file itself, or a directory on its way that could not be made
        if any(f == out or out.is_relative_to(f) for f in failed):
            return f"cannot write {p}: {e.strerror or e}"
    return ""


def _dashboard(args: argparse.Namespace, robot) -> int:
    mount = None if args.no_mount else args.mount_x
    for flag, port in (("--web-port", args.web_port), ("--grpc-port", args.grpc_port)):
        if not 1 <= port <= 65535:
            print(f"hpfc dashboard: {flag} = {port}; accepted: 1-65535", file=sys.stderr)
            return EXIT_USAGE
    for flag, path in (("--save", args.save), ("--mcap", args.mcap), ("--record-raw", args.record_raw)):
        problem = _unwritable(path)
        if problem:
            print(f"hpfc dashboard: {flag} {path}: cannot write it ({problem})", file=sys.stderr)
            return EXIT_CONFIG
    if args.source is not None:
        if (args.save is None and args.mcap is None) or args.spawn or args.viewer or args.serve_web:
            msg = "hpfc dashboard --from FILE: give --save OUT.rrd and/or --mcap OUT.mcap (and no live sink)"
            print(msg, file=sys.stderr)
            return EXIT_USAGE
        if not args.source.is_file():
            print(f"hpfc dashboard: --from {args.source}: no such file", file=sys.stderr)
            return EXIT_USAGE
        from hpfc_hil.dashboard.offline import convert  # noqa: PLC0415 - Rerun loads only here

        try:
            out = convert(
                args.source, robot, rrd=args.save, mcap=args.mcap, window=args.window, mount_x=mount
            )
        except ValueError as e:
            print(f"hpfc dashboard: {e}", file=sys.stderr)
            return EXIT_USAGE
        except OSError as e:
            problem = _output_error(e, args.save, args.mcap)
            if not problem:
                raise
            print(f"hpfc dashboard: {problem}", file=sys.stderr)
            return EXIT_CONFIG
        written = " and ".join(str(p) for p in (args.save, args.mcap) if p is not None)
        print(f"{out.rows} cycles of {args.source} written to {written}")
        return EXIT_OK
    if not (args.spawn or args.viewer or args.serve_web or args.save or args.mcap):
        msg = (
            "hpfc dashboard: choose --spawn, --viewer URL, --serve-web, --save FILE.rrd "
            "and/or --mcap FILE.mcap"
        )
        print(msg, file=sys.stderr)
        return EXIT_USAGE
    if args.spawn and args.serve_web:
        print("hpfc dashboard: --spawn and --serve-web each start a viewer; choose one", file=sys.stderr)
        return EXIT_USAGE
    _client_zenoh_file()  # run_live opens its own session on it
    if not args.wait and not _daemon_answers(args.connect, user_password=args.user_password):
        print(
            f"hpfc dashboard: no daemon answered on {args.connect}: no daemon there (start `hpfc daemon`, "
            "or pass --wait to wait for it), or this client is not authorised (--credentials: "
            "Zenoh drops a query its access control denies without a reply)",
            file=sys.stderr,
        )
        return EXIT_NO_DAEMON
    from hpfc_hil.dashboard.live import LiveOptions, run_live  # noqa: PLC0415 - Rerun loads only here
    from hpfc_hil.dashboard.sinks import ViewerError  # noqa: PLC0415

    opts = LiveOptions(
        connect=args.connect,
        credentials=args.user_password,
        spawn=args.spawn,
        viewer=args.viewer,
        serve_web=(args.grpc_port, args.web_port) if args.serve_web else None,
        save=args.save,
        record_raw=args.record_raw,
        window=args.window,
        seconds=args.seconds,
        mount_x=mount,
        live_rate=args.live_rate,
        mcap=args.mcap,
    )
    try:
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())  # SIGTERM as Ctrl-C: send what is queued
        counters = run_live(robot, opts, stop=stop, announce=lambda line: print(line, flush=True))
    except OSError as e:
        problem = _output_error(e, args.save, args.mcap, args.record_raw)
        if problem:
            print(f"hpfc dashboard: {problem}", file=sys.stderr)
            return EXIT_CONFIG
        if not isinstance(e, FileNotFoundError):
            raise
        print(f"hpfc dashboard: the Rerun viewer could not be started: {e}", file=sys.stderr)
        return EXIT_REFUSED
    except ViewerError as e:
        print(f"hpfc dashboard: the Rerun viewer could not be started: {e}", file=sys.stderr)
        return EXIT_REFUSED
    sinks = [name for name, on in (("Rerun", opts.rerun), (str(args.mcap), args.mcap is not None)) if on]
    print(
        f"{counters.received} samples received, {counters.sent} sent to {' and '.join(sinks)}, "
        f"{counters.gaps} missing in the stream, {counters.rejected} rejected"
    )
    return EXIT_OK


def _reproduce(args: argparse.Namespace, robot, cfg) -> int:
    from drivers.bus_config import load_bus  # noqa: PLC0415 - PyBullet loads only here
    from hpfc_hil.experiments.engine import EngineError, default_jobs  # noqa: PLC0415
    from hpfc_hil.experiments.figures import write_figures  # noqa: PLC0415 - matplotlib loads only here
    from hpfc_hil.experiments.reproduce import (  # noqa: PLC0415
        format_markdown,
        format_push_table,
        format_table,
        run_many,
    )
    from hpfc_hil.experiments.scenario import load_experiment  # noqa: PLC0415

    if args.out.exists() and not args.out.is_dir():
        print(f"hpfc reproduce: --out {args.out} is not a directory; accepted: a directory", file=sys.stderr)
        return EXIT_USAGE
    try:
        bus = load_bus(args.config_dir / "bus.yaml" if args.config_dir else None)
        experiments = [load_experiment(s) for s in args.scenarios]
        if args.profile:
            experiments = [
                dataclasses.replace(e, plant=dataclasses.replace(e.plant, profile=args.profile))
                for e in experiments
            ]
    except ConfigError as e:
        print(f"hpfc: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    names = [e.name for e in experiments]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:  # their runs would write the same files at the same time
        print(
            f"hpfc reproduce: scenario {', '.join(repr(n) for n in twice)} given more than once "
            "(by name or by two files of that name); accepted: each scenario once",
            file=sys.stderr,
        )
        return EXIT_USAGE
    labels = sorted({r.label for e in experiments for r in e.runs})
    unknown = sorted(set(args.only or []) - set(labels))
    if unknown:
        print(
            f"hpfc reproduce: --only {' '.join(unknown)}: no such run in {', '.join(names)}; "
            f"accepted: {', '.join(labels)}",
            file=sys.stderr,
        )
        return EXIT_USAGE
    runs = [(e, r) for e in experiments for r in e.runs if not args.only or r.label in args.only]
    if not runs:
        print(f"hpfc reproduce: {', '.join(names)} hold no run", file=sys.stderr)
        return EXIT_USAGE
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
        print(f"hpfc reproduce: {e}", file=sys.stderr)
        return EXIT_CLUSTER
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
    return EXIT_OK


def _sim(args: argparse.Namespace, robot) -> int:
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
