"""The ``hpfc`` command line: demo, emulator, experiments, the control daemon and its clients.

Bad input ends with one message naming the value and the accepted range, and a documented
exit code (:data:`hpfc_hil.errors.EXIT_TABLE`, also in ``hpfc --help``), never a traceback: flags and
arguments are checked by argparse ``type=`` validators (exit 2), config and scenario files
by :mod:`hpfc_hil.config` (exit 3).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

from hpfc_hil.calibration.command import add_parser as add_calibrate_parser
from hpfc_hil.calibration.command import run as run_calibrate
from hpfc_hil.cli import auth, client, config_schema, daemon, dashboard, demo, reproduce, sim
from hpfc_hil.cli.args import NO_PROGRESS_HELP, positive_int
from hpfc_hil.cli.bus import add_bus_parser, run_bus
from hpfc_hil.cli.identify import add_identify_parser, run_identify
from hpfc_hil.config import ConfigError, ControllerConfig, RobotConfig, load_controller, load_robot
from hpfc_hil.errors import EXIT_CONFIG, EXIT_NO_DAEMON, EXIT_OK, EXIT_TABLE, HpfcError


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


def _calibrate(args: argparse.Namespace, robot, cfg) -> int:
    return run_calibrate(args, robot, cfg, args.config_dir / "bus.yaml" if args.config_dir else None)


#: each verb's parser, in the order ``hpfc --help`` lists them
VERB_PARSERS = (
    demo.add_parser,
    sim.add_parser,
    add_bus_parser,
    lambda sub: add_calibrate_parser(sub, positive_int, NO_PROGRESS_HELP),
    add_identify_parser,
    reproduce.add_parser,
    daemon.add_parser,
    client.add_parser,
    dashboard.add_parser,
    auth.add_parser,
    client.add_watch_parser,
    config_schema.add_parser,
)

#: each verb's handler, ``(args, robot, cfg) -> exit code``, once the config is loaded
#: (``config`` runs before: :func:`main`)
VERBS: dict[str, Callable[[argparse.Namespace, RobotConfig, ControllerConfig], int]] = {
    **dict.fromkeys(client.CLIENT_VERBS, client.run),
    "demo": demo.run,
    "sim": sim.run,
    "bus": lambda args, robot, cfg: run_bus(args, args.config_dir),
    "calibrate": _calibrate,
    "identify": lambda args, robot, cfg: run_identify(args),
    "reproduce": reproduce.run,
    "daemon": daemon.run,
    "dashboard": dashboard.run,
    "auth": auth.run,
}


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

    for add in VERB_PARSERS:
        add(_Sub())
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
        return _guard_stdout(lambda: config_schema.run(args))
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
    return VERBS[args.command](args, robot, cfg)
