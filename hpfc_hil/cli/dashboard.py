"""``hpfc dashboard``: the daemon's telemetry in Rerun (live), or a recorded run to .rrd / .mcap."""

from __future__ import annotations

import argparse
import os
import signal
import threading
from pathlib import Path

from hpfc_hil.cli.args import (
    endpoint,
    number,
    positive,
)
from hpfc_hil.cli.client import daemon_answers, zenoh_file
from hpfc_hil.errors import EXIT_CONFIG, EXIT_NO_DAEMON, EXIT_OK, EXIT_REFUSED, EXIT_USAGE, HpfcError


def add_parser(sub) -> None:
    """The ``dashboard`` verb on ``sub``."""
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
        type=endpoint("--connect"),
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
        "--window", type=positive("--window", 3600.0), default=10.0, help="seconds the plots show (10)"
    )
    db.add_argument("--seconds", type=positive("--seconds", 1e7), default=None, help="stop after this long")
    db.add_argument(
        "--mount-x", type=number("--mount-x", -5.0, 5.0), default=0.48, help="face of the mount drawn [m]"
    )
    db.add_argument("--no-mount", action="store_true", help="draw no mount")
    db.add_argument(
        "--wait", action="store_true", help="start even if no daemon answers yet (default: exit 4 then)"
    )
    db.add_argument(
        "--live-rate",
        type=positive("--live-rate", 1000.0),
        default=200.0,
        help="samples per second sent to viewers (default 200; 1000 = every cycle); --save keeps every cycle",
    )


def unwritable(path: Path | None) -> str:
    """Why ``path`` cannot be written ("" if it looks writable, or if there is none), found
    before any viewer, session or input is opened, and without creating anything: the file
    if it exists, else its nearest existing directory. (The write itself may still fail:
    see :func:`output_error`.)"""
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


def output_error(e: OSError, *paths: Path | None) -> str:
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


def run(args: argparse.Namespace, robot, cfg) -> int:
    """``hpfc dashboard``: its flags checked, then a recorded run converted (``--from``) or
    the daemon's telemetry streamed live."""
    _check_flags(args)
    mount = None if args.no_mount else args.mount_x
    if args.source is not None:
        return _convert(args, robot, mount)
    return _live(args, robot, mount)


def _check_flags(args: argparse.Namespace) -> None:
    """HpfcError for a port out of range or an output that cannot be written, before
    anything is opened."""
    for flag, port in (("--web-port", args.web_port), ("--grpc-port", args.grpc_port)):
        if not 1 <= port <= 65535:
            raise HpfcError(EXIT_USAGE, f"hpfc dashboard: {flag} = {port}; accepted: 1-65535")
    for flag, path in (("--save", args.save), ("--mcap", args.mcap), ("--record-raw", args.record_raw)):
        problem = unwritable(path)
        if problem:
            raise HpfcError(EXIT_CONFIG, f"hpfc dashboard: {flag} {path}: cannot write it ({problem})")


def _convert(args: argparse.Namespace, robot, mount: float | None) -> int:
    """``--from FILE``: a reproduction CSV or a raw telemetry .bin to .rrd and/or .mcap."""
    if (args.save is None and args.mcap is None) or args.spawn or args.viewer or args.serve_web:
        raise HpfcError(
            EXIT_USAGE,
            "hpfc dashboard --from FILE: give --save OUT.rrd and/or --mcap OUT.mcap (and no live sink)",
        )
    if not args.source.is_file():
        raise HpfcError(EXIT_USAGE, f"hpfc dashboard: --from {args.source}: no such file")
    from hpfc_hil.dashboard.offline import convert  # noqa: PLC0415 - Rerun loads only here

    try:
        out = convert(args.source, robot, rrd=args.save, mcap=args.mcap, window=args.window, mount_x=mount)
    except ValueError as e:
        raise HpfcError(EXIT_USAGE, f"hpfc dashboard: {e}") from None
    except OSError as e:
        problem = output_error(e, args.save, args.mcap)
        if not problem:
            raise
        raise HpfcError(EXIT_CONFIG, f"hpfc dashboard: {problem}") from None
    written = " and ".join(str(p) for p in (args.save, args.mcap) if p is not None)
    print(f"{out.rows} cycles of {args.source} written to {written}")
    return EXIT_OK


def _live(args: argparse.Namespace, robot, mount: float | None) -> int:
    """The daemon's telemetry to the sinks chosen, until Ctrl-C, SIGTERM or ``--seconds``."""
    if not (args.spawn or args.viewer or args.serve_web or args.save or args.mcap):
        raise HpfcError(
            EXIT_USAGE,
            "hpfc dashboard: choose --spawn, --viewer URL, --serve-web, --save FILE.rrd "
            "and/or --mcap FILE.mcap",
        )
    if args.spawn and args.serve_web:
        raise HpfcError(EXIT_USAGE, "hpfc dashboard: --spawn and --serve-web each start a viewer; choose one")
    zenoh_file()  # run_live opens its own session on it
    if not args.wait and not daemon_answers(args.connect, user_password=args.user_password):
        raise HpfcError(
            EXIT_NO_DAEMON,
            f"hpfc dashboard: no daemon answered on {args.connect}: no daemon there (start `hpfc daemon`, "
            "or pass --wait to wait for it), or this client is not authorised (--credentials: "
            "Zenoh drops a query its access control denies without a reply)",
        )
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
        problem = output_error(e, args.save, args.mcap, args.record_raw)
        if problem:
            raise HpfcError(EXIT_CONFIG, f"hpfc dashboard: {problem}") from None
        if not isinstance(e, FileNotFoundError):
            raise
        raise HpfcError(EXIT_REFUSED, f"hpfc dashboard: the Rerun viewer could not be started: {e}") from None
    except ViewerError as e:
        raise HpfcError(EXIT_REFUSED, f"hpfc dashboard: the Rerun viewer could not be started: {e}") from None
    sinks = [name for name, on in (("Rerun", opts.rerun), (str(args.mcap), args.mcap is not None)) if on]
    print(
        f"{counters.received} samples received, {counters.sent} sent to {' and '.join(sinks)}, "
        f"{counters.gaps} missing in the stream, {counters.rejected} rejected"
    )
    return EXIT_OK
