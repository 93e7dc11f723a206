"""The exit codes of every ``hpfc`` verb and the error that carries one: one table for the
CLI, the daemon, the service process and the bus tools. ``hpfc --help`` prints it,
docs/cli.md shows it, and the daemon's and the service process's docstrings list their
codes from it (tests/cli/test_cli.py checks all three against :data:`EXIT_TABLE`)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class ExitCode(IntEnum):
    """What an ``hpfc`` process returns (the meaning of each: :data:`EXIT_TABLE`)."""

    OK = 0
    REFUSED = 1
    USAGE = 2
    CONFIG = 3
    NO_DAEMON = 4
    BUS = 5
    ZENOH = 6
    INTERNAL = 7
    LOOP_GONE = 8
    BUS_TAKEN = 9
    CLUSTER = 10
    ABORTED = 11


@dataclass(frozen=True)
class ExitSpec:
    """One row of the exit-code table."""

    code: ExitCode
    meaning: str  #: plain text (docs/cli.md's table is made from it)
    verbs: str  #: who returns it


#: every exit code, what it means and who returns it
EXIT_TABLE: tuple[ExitSpec, ...] = (
    ExitSpec(
        ExitCode.OK,
        "ok; the daemon: stopped by SIGTERM/SIGINT or --seconds, drives disabled; a reader that closes "
        "the pipe (hpfc watch --json | head)",
        "all, service process",
    ),
    ExitSpec(
        ExitCode.REFUSED,
        "refused: the daemon answered and refused the command (the message says why and what is "
        "accepted); dashboard: the viewer could not be started; bus info: the node refused some objects; "
        "identify: refused before anything moved",
        "clients, dashboard, bus info, identify",
    ),
    ExitSpec(
        ExitCode.USAGE,
        "usage: a bad flag or argument (the message names it and the accepted range); sim, bus: "
        "udp_multicast outside a private network namespace",
        "all",
    ),
    ExitSpec(
        ExitCode.CONFIG,
        "config: a config, scenario or EDS file missing, unreadable, not UTF-8, not YAML or out of "
        "range; the optional extra a verb needs is not installed; daemon: the Zenoh config, fault_dir "
        "not writable, no shared memory, an endpoint other than the Unix socket without authentication "
        "and access control (off loopback: mTLS), the bus lock file cannot be made or opened - nothing "
        "started; service process: the spec or the segments are not what was expected; bus dbc, config "
        "schema, auth init: the output cannot be written",
        "all, service process",
    ),
    ExitSpec(
        ExitCode.NO_DAEMON,
        "no daemon answered within --timeout, or this client is not authorised (Zenoh drops a denied "
        "query without a reply), or the runtime directory is not the daemon's",
        "clients, watch, dashboard",
    ),
    ExitSpec(
        ExitCode.BUS,
        "bus: no such CAN interface, nobody on the bus, a device refused at bring-up (identity, device "
        "type, CST in 0x6502, rated torque, encoder, gear, a fault) - drives left disabled; bus scan, "
        "bus info: the bus cannot be opened, or no node answered",
        "daemon, sim, bus scan, bus info, identify",
    ),
    ExitSpec(
        ExitCode.ZENOH,
        "Zenoh: the session cannot open (port taken, endpoint refused, a broken zenoh.json5, something "
        "already listening on the socket path) - checked before any drive is touched",
        "daemon, service process",
    ),
    ExitSpec(
        ExitCode.INTERNAL,
        "internal error after the drives were enabled: zero torque, drives disabled and read back, then exit",
        "daemon",
    ),
    ExitSpec(
        ExitCode.LOOP_GONE,
        "the loop's process ended under the service process (systemd sees the daemon gone and acts)",
        "service process",
    ),
    ExitSpec(
        ExitCode.BUS_TAKEN,
        "the bus has a master already: another daemon holds its lock (named by pid), or another "
        "master's SYNC, RPDO, NMT or SDO frames were heard - no frame was sent",
        "daemon, identify",
    ),
    ExitSpec(
        ExitCode.CLUSTER,
        "the Dask scheduler named by --cluster cannot be reached, or has no workers",
        "calibrate, reproduce, the sweeps",
    ),
    ExitSpec(
        ExitCode.ABORTED,
        "the identification was cut short once started (a stop, a fault, a position that did not "
        "settle, an excitation that did not run to its end); the arm was left at zero torque or holding "
        "q0_ref",
        "identify",
    ),
)

EXIT_OK = ExitCode.OK
EXIT_REFUSED = ExitCode.REFUSED
EXIT_USAGE = ExitCode.USAGE
EXIT_CONFIG = ExitCode.CONFIG
EXIT_NO_DAEMON = ExitCode.NO_DAEMON
EXIT_BUS = ExitCode.BUS
EXIT_ZENOH = ExitCode.ZENOH
EXIT_INTERNAL = ExitCode.INTERNAL
EXIT_LOOP_GONE = ExitCode.LOOP_GONE
EXIT_BUS_TAKEN = ExitCode.BUS_TAKEN
EXIT_CLUSTER = ExitCode.CLUSTER
EXIT_ABORTED = ExitCode.ABORTED


class HpfcError(Exception):
    """The root of the errors that end a verb: ``message`` on stderr, exit ``code``."""

    def __init__(self, code: ExitCode, message: str):
        super().__init__(message)
        self.code = ExitCode(code)
        self.message = message


def exit_table_markdown() -> str:
    """:data:`EXIT_TABLE` as the Markdown table docs/cli.md shows."""
    rows = [f"| {s.code.value} | {s.meaning.replace('|', chr(92) + '|')} | {s.verbs} |" for s in EXIT_TABLE]
    return "\n".join(["| code | meaning | who returns it |", "|---|---|---|", *rows])


def exit_codes_of(who: str) -> tuple[ExitCode, ...]:
    """The codes whose row names ``who`` ("all" names every ``hpfc`` verb, not the service
    process, which no one runs by hand)."""
    out = []
    for s in EXIT_TABLE:
        names = {v.strip() for v in s.verbs.split(",")}
        if who in names or ("all" in names and who != "service process"):
            out.append(s.code)
    return tuple(out)
