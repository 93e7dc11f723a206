"""The client verbs (``status``, ``position``, ``stop``, ``resume``, ``fault-reset``, ``ref``,
``force``, ``tref``, ``watch``): one command to the daemon over Zenoh, its reply printed."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from hpfc_base.schema import NO_VALUE, field_bounds, read_text
from hpfc_hil.cli.args import (
    bounded,
    client_args,
    finite,
    positive,
    three,
)
from hpfc_hil.config import ConfigError, default_config_dir
from hpfc_hil.config.controller import PfcConfig
from hpfc_hil.errors import (
    EXIT_CONFIG,
    EXIT_NO_DAEMON,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_USAGE,
    HpfcError,
)
from hpfc_hil.loop.requests import BY_VERB, RequestKind

#: the client verbs: one command to the daemon each (``watch``: status twice a second); the
#: requests' verbs are the request table's (tests/cli/test_cli.py checks the two agree)
CLIENT_VERBS = ("status", "position", "stop", "resume", "fault-reset", "ref", "force", "tref", "watch")


def add_parser(sub) -> None:
    """The client verbs but ``watch`` on ``sub``."""
    for name, help_ in (
        ("status", "mode, fault and loop counters of the running daemon"),
        ("position", "joint move to q0_ref"),
        ("stop", "torque off, latched: every motion command is refused until resume"),
        ("resume", "clear a stop (the arm stays at zero torque, idle, until position)"),
        ("fault-reset", "leave fault for idle once the cause is gone (bus faults: bring-up first)"),
    ):
        c = sub.add_parser(name, help=help_)
        client_args(c, timeout=30.0 if name == "fault-reset" else 5.0)
    c = sub.add_parser("ref", help="workspace reference X Y PHI [m, m, rad], or --joint Q1 Q2 Q3 [rad]")
    three(
        c,
        ("X|Q1", "Y|Q2", "PHI|Q3"),
        finite("ref value"),
        (
            "x [m] of the tip; with --joint q1 [rad]",
            "y [m]; with --joint q2 [rad]",
            "phi [rad]; with --joint q3 [rad]",
        ),
    )
    c.add_argument("--joint", action="store_true", help="the three values are joint angles [rad]")
    client_args(c)
    c = sub.add_parser("force", help="force control: `force on --fx N` or `force off`")
    c.add_argument(
        "state", choices=("on", "off"), help="on: force control along x with --fx; off: back to hold"
    )
    c.add_argument("--fx", type=finite("--fx"), default=None, help="F_x^ref [N] (with on)")
    client_args(c)
    t_ref = field_bounds(PfcConfig, "t_ref")  # exactly controller.yaml's range for pfc.t_ref
    c = sub.add_parser("tref", help=f"PFC target response times T1 T2 T3 [s], each {t_ref.describe()}")
    three(
        c,
        ("T1", "T2", "T3"),
        bounded("T_ref", t_ref, unit="s"),
        tuple(f"target response time of joint {i} [s]" for i in (1, 2, 3)),
    )
    client_args(c)


def add_watch_parser(sub) -> None:
    """The ``watch`` verb on ``sub``."""
    c = sub.add_parser("watch", help="print the daemon's status twice a second")
    c.add_argument(
        "--seconds",
        type=positive("--seconds", 1e7, unit="s"),
        default=None,
        help="stop after this long (default: until Ctrl-C)",
    )
    client_args(c)


def zenoh_file() -> Path:
    """``zenoh.json5`` of the config dir, the base of every client session (what
    :func:`hpfc_hil.service.zenoh_io.session_config` reads by default), once it is known to be
    readable UTF-8; else :class:`HpfcError` with :data:`EXIT_CONFIG`."""
    zfile = default_config_dir() / "zenoh.json5"
    try:
        read_text(zfile, "a Zenoh JSON5 config file")
    except ConfigError as e:
        raise HpfcError(EXIT_CONFIG, f"hpfc: config error: {e}") from None
    return zfile


def open_session(verb: str, endpoint: str, user_password: tuple[str, str | dict] | None = None):
    """A Zenoh client session to the daemon at ``endpoint`` (already checked by
    :func:`endpoint`), with ``config/zenoh.json5`` as its base.

    Raises :class:`HpfcError`: :data:`EXIT_CONFIG` when that file cannot be read, is not
    UTF-8 or is refused by Zenoh; :data:`EXIT_NO_DAEMON` when the session cannot open.
    """
    import zenoh  # noqa: PLC0415 - only the client commands need it

    from hpfc_hil.service.zenoh_io import error_text, session_config  # noqa: PLC0415

    zfile = zenoh_file()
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


def daemon_answers(endpoint: str, timeout: float = 2.0, user_password=None) -> bool:
    """Whether a daemon answers ``status`` at ``endpoint``; :class:`HpfcError` as
    :func:`open_session`."""
    from hpfc_hil.service.zenoh_io import NoDaemonError, command  # noqa: PLC0415

    session = open_session("dashboard", endpoint, user_password)
    try:
        command(session, "status", timeout=timeout, user=user_password[0] if user_password else None)
        return True
    except NoDaemonError:
        return False
    finally:
        session.close()


def verb_of(args: argparse.Namespace) -> str:
    """The client verb as the request table spells it (``ref --joint``, ``force on``)."""
    if args.command == "ref":
        return "ref --joint" if args.joint else "ref"
    if args.command == "force":
        return f"force {args.state}"
    return args.command


def request_of(args: argparse.Namespace) -> tuple[str, dict | None]:
    """The daemon command a client verb sends and its payload (the request table,
    :data:`hpfc_hil.loop.requests.BY_VERB`); HpfcError for ``force on`` without ``--fx``."""
    if args.command in ("status", "watch"):
        return "status", None  # a query, not a request
    spec = BY_VERB[verb_of(args)]
    if spec.kind is RequestKind.FORCE_ON:
        if args.fx is None:
            raise HpfcError(EXIT_USAGE, "hpfc force on: --fx is required (F_x^ref in N)")
        values = [args.fx]
    else:
        values = list(getattr(args, "values", None) or ())
    assert spec.command is not None  # every client verb's kind is a command
    if not spec.fields:
        return spec.command, None
    if len(spec.fields) == len(values):  # one field per value: ref's x, y, phi
        return spec.command, dict(zip(spec.fields, values, strict=True))
    return spec.command, {spec.fields[0]: values}  # one list: ref --joint's q, tref's t_ref


def run(args: argparse.Namespace, robot, cfg) -> int:
    """A client verb: its command sent, the reply printed (``watch``: again every 0.5 s)."""
    import zenoh  # noqa: PLC0415 - only the client commands need it

    from hpfc_hil.service.zenoh_io import NoDaemonError, command, error_text  # noqa: PLC0415

    name, payload = request_of(args)
    session = open_session(args.command, args.connect, args.user_password)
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
            _print_reply(args, reply)
            if args.command == "watch" and latest and not args.json:
                print("  " + telemetry_line(latest[-1], robot.torque_limits), flush=True)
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


def telemetry_line(data: bytes, lim: tuple[float, ...]) -> str:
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


def _print_reply(args: argparse.Namespace, reply: dict) -> None:
    """The reply on stdout: JSON with ``--json``, else a status line or "ok" (nothing for
    a refusal: that goes to stderr)."""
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
