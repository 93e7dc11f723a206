"""``hpfc bus``: look at the CAN bus without the daemon.

* ``hpfc bus scan [--interface I] [--channel C] [--timeout S] [--json]``: the CANopen
  nodes that answer (:mod:`drivers.bus_scan`: device type, identity, NMT state from their
  heartbeats), in at most ``--timeout`` seconds; nothing is written to the devices and no
  NMT command is sent. The bus is bus.yaml's unless ``--interface``/``--channel`` say
  otherwise, opened as the daemon opens it (:func:`drivers.bus_open.open_bus`).
* ``hpfc bus dbc [-o FILE]``: a DBC of bus.yaml's cyclic traffic in SI units
  (:mod:`drivers.dbc`), for candump logs in DBC tools; stdout unless ``-o``.

Exit codes (the same numbers as :data:`hpfc_hil.errors.EXIT_TABLE`): 0 nodes found / DBC
written; 2 a bad option, or udp_multicast outside a private network namespace; 3
bus.yaml or robot.yaml unreadable or invalid, or the DBC file cannot be written; 5 the bus
cannot be opened or used (no such interface, a CAN error), or no node answered the scan.
Each error is one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from drivers.bus_config import INTERFACES
from hpfc_hil.errors import EXIT_BUS, EXIT_CONFIG, EXIT_OK, EXIT_REFUSED, EXIT_USAGE

#: accepted ``--timeout`` of ``bus scan`` [s]
SCAN_TIMEOUT_MAX = 60.0


def _scan_timeout(text: str) -> float:
    """argparse type: the scan's bound in (0, SCAN_TIMEOUT_MAX] seconds."""
    accepted = f"a number of seconds in (0, {SCAN_TIMEOUT_MAX:g}]"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--timeout = {text!r} is not a number; accepted: {accepted}"
        ) from None
    if not (math.isfinite(v) and 0.0 < v <= SCAN_TIMEOUT_MAX):
        raise argparse.ArgumentTypeError(f"--timeout = {text!r} is out of range; accepted: {accepted}")
    return v


def add_bus_parser(sub: Any) -> Any:
    """Add the verb ``bus`` to ``sub`` (the ``add_subparsers`` of ``hpfc``); returns its own
    sub-verbs' ``add_subparsers`` object, for more sub-verbs (``info``)."""
    b = sub.add_parser(
        "bus",
        help="the CAN bus without the daemon: scan for CANopen nodes, write a DBC of the cyclic traffic",
        description="Look at the CAN bus of bus.yaml: which nodes answer, and a DBC of its PDOs.",
    )
    verbs = b.add_subparsers(
        dest="bus_command", required=True, metavar="ACTION", help="what to do on the bus"
    )
    s = verbs.add_parser(
        "scan",
        help="list the CANopen nodes that answer (device type, identity, NMT state); writes nothing",
        description="Send an SDO read of 0x1000 to node ids 1-127 at once, read 0x1018:1-4 of each node "
        "that answers, note heartbeats; in at most --timeout seconds. No NMT command, no SDO write. "
        "Exit 5 if no node answered.",
    )
    _bus_args(
        s, 1.5, "bound on the whole scan [s] (default 1.5; a node has a third of it to answer each request)"
    )
    s.add_argument("--json", action="store_true", help="print the nodes as JSON")
    d = verbs.add_parser(
        "dbc",
        help="write a DBC of bus.yaml's cyclic traffic (SYNC, PDOs, EMCY, heartbeats) in SI units",
        description="A DBC generated from bus.yaml and the PDO layouts the master uses, for reading "
        "candump logs (hpfc demo --bus --record, hpfc sim --record) in DBC tools.",
    )
    d.add_argument("-o", "--output", type=Path, default=None, help="the DBC file (default: stdout)")
    i = verbs.add_parser(
        "info",
        help="read back every object of a node's EDS over SDO (reads only)",
        description="Read every readable object of NODE's EDS (bus.yaml's eds: of that node) over SDO "
        "and print index, name, type, access and value, or the node's abort. Reads only. Exit 5 if "
        "the bus cannot be opened or the node does not answer, 1 if it refused some objects.",
    )
    i.add_argument("node", type=_node_id, help="the node id (one of bus.yaml's drives or the load cell)")
    _bus_args(
        i, 0.3, "how long each SDO read may wait [s] (default 0.3; three unanswered reads in a row end it)"
    )
    i.add_argument("--json", action="store_true", help="print the objects as JSON")
    return verbs


def _bus_args(p: argparse.ArgumentParser, timeout: float, timeout_help: str) -> None:
    """--interface, --channel (bus.yaml's by default) and --timeout of a sub-verb on the bus."""
    p.add_argument(
        "--interface", choices=INTERFACES, default=None, help="python-can interface (default: bus.yaml)"
    )
    p.add_argument("--channel", default=None, help="bus channel, e.g. can0 (default: bus.yaml)")
    p.add_argument("--timeout", type=_scan_timeout, default=timeout, help=timeout_help)


def _node_id(text: str) -> int:
    """argparse type: a CANopen node id, 1-127."""
    try:
        v = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"NODE = {text!r} is not a whole number; accepted: 1-127") from None
    if not 1 <= v <= 127:
        raise argparse.ArgumentTypeError(f"NODE = {text!r} is out of range; accepted: 1-127")
    return v


def _fail(verb: str, code: int, message: str) -> int:
    print(f"hpfc bus {verb}: {message}", file=sys.stderr)
    return code


def run_bus(args: argparse.Namespace, config_dir: Path | None) -> int:
    """Run ``hpfc bus ...`` (parsed by :func:`add_bus_parser`); returns the exit code."""
    from drivers.bus_config import load_bus  # noqa: PLC0415
    from hpfc_base.schema import ConfigError  # noqa: PLC0415

    try:
        cfg = load_bus(config_dir / "bus.yaml" if config_dir else None)
    except ConfigError as e:
        print(f"hpfc: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    if args.bus_command == "scan":
        return _scan(args, cfg)
    if args.bus_command == "dbc":
        return _dbc(args, cfg, config_dir)
    if args.bus_command == "info":
        return _info(args, cfg)
    return _fail(args.bus_command, EXIT_USAGE, "unknown sub-verb; accepted: scan, info, dbc")


def _info(args: argparse.Namespace, cfg: Any) -> int:
    import json  # noqa: PLC0415

    import can  # noqa: PLC0415

    from drivers.bus_info import format_info, read_back  # noqa: PLC0415
    from hpfc_base.schema import ConfigError  # noqa: PLC0415
    from hpfc_hil.service.bus_hints import silent_bus  # noqa: PLC0415

    known = [d.node_id for d in cfg.drives] + [cfg.load_cell.node_id]
    if args.node not in known:
        accepted = ", ".join(str(n) for n in known)
        return _fail("info", EXIT_USAGE, f"NODE = {args.node} is not in bus.yaml; accepted: {accepted}")
    interface, channel, bus = _open("info", args, cfg)
    if isinstance(bus, int):
        return bus
    try:
        readings = read_back(bus, cfg, args.node, timeout=args.timeout)
    except ConfigError as e:
        return _fail("info", EXIT_CONFIG, str(e))
    except (OSError, can.CanError) as e:
        return _fail("info", EXIT_BUS, f"the bus ({interface} {channel}) failed: {_error_text(e)}")
    finally:
        bus.shutdown()
    if args.json:
        rows = [
            {
                "index": r.index,
                "subindex": r.subindex,
                "name": r.name,
                "type": r.data_type_name,
                "access": r.access,
                "value": r.value if not isinstance(r.value, bytes) else r.value.hex(),
                "error": r.error,
            }
            for r in readings
        ]
        print(json.dumps(rows, indent=1))
    else:
        print(format_info(readings))
    if not any(r.ok for r in readings):
        return _fail("info", EXIT_BUS, f"node {args.node} did not answer: {silent_bus(interface, channel)}")
    refused = sum(not r.ok for r in readings)
    if refused:
        return _fail(
            "info", EXIT_REFUSED, f"node {args.node} answered, but {refused} object(s) were not read (above)"
        )
    return EXIT_OK


def _open(verb: str, args: argparse.Namespace, cfg: Any) -> tuple[str, str, Any]:
    """(interface, channel, the open bus) for ``bus scan``/``bus info``, or the exit code in
    the bus's place, its message printed: 2 for an interface refused here (udp_multicast off
    a private namespace, an unknown one), 5 for one that does not open."""
    import can  # noqa: PLC0415

    from drivers.bus_open import UnsafeNetworkError, open_bus  # noqa: PLC0415
    from hpfc_hil.service.bus_hints import open_failure  # noqa: PLC0415

    interface = args.interface or cfg.interface
    channel = args.channel or cfg.channel
    try:
        return interface, channel, open_bus(cfg, "master", interface, channel)
    except (UnsafeNetworkError, ValueError) as e:
        return interface, channel, _fail(verb, EXIT_USAGE, str(e))
    except (OSError, can.CanError) as e:
        return interface, channel, _fail(verb, EXIT_BUS, open_failure(interface, channel, _error_text(e)))


def _scan(args: argparse.Namespace, cfg: Any) -> int:
    import can  # noqa: PLC0415

    from drivers.bus_scan import format_scan, scan_bus, scan_json_text  # noqa: PLC0415
    from hpfc_hil.service.bus_hints import silent_bus  # noqa: PLC0415

    interface, channel, bus = _open("scan", args, cfg)
    if isinstance(bus, int):
        return bus
    where = f"{interface} {channel}"
    try:
        nodes = scan_bus(bus, timeout=args.timeout)
    except (OSError, can.CanError) as e:
        return _fail("scan", EXIT_BUS, f"the bus ({where}) failed during the scan: {_error_text(e)}")
    finally:
        bus.shutdown()
    print(scan_json_text(nodes) if args.json else format_scan(nodes))
    if not nodes:
        return _fail(
            "scan", EXIT_BUS, f"no node answered within {args.timeout:g} s: {silent_bus(interface, channel)}"
        )
    return EXIT_OK


def _error_text(e: BaseException) -> str:
    strerror = getattr(e, "strerror", None)
    return strerror or str(e) or type(e).__name__


def _sync_period_ms(config_dir: Path | None) -> int | None:
    """robot.yaml's controller period in whole ms (the SYNC period), else None."""
    from hpfc_hil.config import load_robot  # noqa: PLC0415

    ms = load_robot(config_dir / "robot.yaml" if config_dir else None).sample_time * 1000.0
    return round(ms) if ms >= 1.0 and abs(ms - round(ms)) < 1e-9 else None


def _dbc(args: argparse.Namespace, cfg: Any, config_dir: Path | None) -> int:
    from drivers.dbc import dbc_text  # noqa: PLC0415
    from hpfc_base.schema import ConfigError  # noqa: PLC0415

    try:
        period = _sync_period_ms(config_dir)
    except ConfigError as e:
        print(f"hpfc: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    text = dbc_text(cfg, period)
    if args.output is None:
        sys.stdout.write(text)
        return EXIT_OK
    try:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text, encoding="utf-8", newline="")
    except OSError as e:
        return _fail("dbc", EXIT_CONFIG, f"cannot write {args.output}: {_error_text(e)}")
    print(f"wrote {args.output} ({len(text.splitlines())} lines)", file=sys.stderr)
    return EXIT_OK
