"""A fault campaign: every fault of the fault table against ``hpfc sim`` and ``hpfc daemon``.

    sudo .venv/bin/python tools/fault_campaign.py [--only NAME[,NAME]] [--seconds-after S]
        [--missing-cycles N] [--missed-limit N] [--sched fifo|other] [--json] [--workdir DIR]

Each case runs the emulator (``hpfc sim``: PyBullet behind the emulated drives and load
cell) and the daemon as processes of their own on a ``udp_multicast`` bus — so the tool
needs a private network namespace with ``lo`` alone; run as root it makes one itself
(``unshare -n``) — while this process holds a Zenoh subscriber to the daemon's telemetry
for the whole case. A case:

1. brings the arm into its starting state: ``position`` and the joint move settled (the
   supervisor's settle tolerance for ``settle_cycles`` cycles in a row, read from
   telemetry; a case record may ask for force mode at 2 N after that instead); a fault
   that comes first (a loaded machine) is reset, and noted;
2. injects the fault: from the emulator's scenario file (``hpfc sim --scenario``) at a
   SYNC count — the daemon's cycle number, the emulator being started first; a bus
   recovery (fault reset) puts the emulator one SYNC ahead, which is counted — or, at
   the cycle last seen in telemetry once the starting state holds: SIGSTOP/SIGCONT to
   the daemon, SIGKILL to the emulator, or a workspace reference behind the mount's face
   (the collision: the load-cell force above ``collision_force``; a push from the
   scenario file would fling an arm that is not held at that moment);
3. watches ``--seconds-after`` seconds of cycles and reads the status, whose
   ``fault_kinds`` says whether the fault is the one injected (:data:`Case.expect`; the
   ``fault`` sentence is shown, never parsed); then ``hpfc
   fault-reset``, retried (bounded) while the reply says the cause is still present, and
   ``hpfc position`` (a new fault between the two is reset in its turn, and noted); then
   SIGTERM to the daemon and to the emulator, whose last log line says which state each
   drive was left in.

A run that measured nothing — the starting state not had at the injection (a fault of
the loaded machine came first; after a fault mid-move the arm coasts at zero torque and
may leave the workspace box for good), or a stall fault (the whole VM frozen) before the
fault under test — is made again from the start with new processes, FRESH_STARTS times
at most; the spoiled runs are listed under the table.

Columns of the table printed on stdout (Markdown; ``--json``: one JSON object a case too):

* detected after: cycles from the injection to the first telemetry sample in ``fault``
  mode, with the fault the daemon reported;
* zero torque after: cycles from the injection to the first sample at or after the fault
  whose torque is (0, 0, 0);
* drives at the end: ``hpfc sim``'s "drive states at exit" after SIGTERM to the daemon
  (its shutdown disables the drives), then to the emulator;
* daemon alive: the daemon still running after the fault, before it was stopped;
* recovered by fault-reset: ``hpfc fault-reset`` accepted once the cause was gone, the
  status then ``idle``, and ``hpfc position`` accepted;
* telemetry samples lost: cycle numbers missing at the subscriber between its first
  sample (after 500 cycles of warm-up: Zenoh may still be declaring the subscription)
  and its last, and the daemon's own ``telemetry.dropped``.

Under the table: the faults that came before an injection, the injections spoiled by
them, and figures that explain a row; ``--workdir`` keeps, per case, the scenario file,
the logs, the daemon's fault dumps and the telemetry received (``telemetry.npz``).

Everything is decided on cycle counts and states (telemetry, status, replies, log lines);
the wall clock only bounds each wait, generously, so that a loaded machine makes a case
slower, not different. The daemon runs as shipped (config/service.yaml, and with
``--sched fifo`` at SCHED_FIFO 80 with ``--mlockall`` as config/hpfc.service runs it)
except ``--overrun-limit 100000``: late cycles are not in the fault table and a loaded
machine has them. ``--missing-cycles`` and ``--missed-limit`` change the two limits a
loaded machine trips over (defaults: service.yaml's, 3 and 5).

Every process is started in a process group of its own and the whole group is killed on
every way out (a case's end, an error, SIGTERM or SIGINT to this tool).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harness import PY, reexec_in_netns  # noqa: E402 - tools/harness.py

from drivers.bus_open import only_loopback  # noqa: E402
from hpfc_base.process_group import Proc, ProcessTimeoutError  # noqa: E402
from hpfc_hil.config.service import SupervisorLimits, load_service  # noqa: E402
from hpfc_hil.experiments.progress import Progress  # noqa: E402
from hpfc_hil.loop.faults import FaultKind, fault_kinds_of  # noqa: E402
from hpfc_hil.service.telemetry import TelemetrySample, decode  # noqa: E402

log = logging.getLogger("fault_campaign")

FX = 2.0  #: force reference of the force-mode cases [N]
DAEMON_PRIORITY = 80  #: SCHED_FIFO priority of the daemon's loop (config/hpfc.service)
SIM_PRIORITY = 70  #: SCHED_FIFO priority of the emulator: below the loop
FORCE_SETTLED = 300  #: samples in a row in force mode within FORCE_TOLERANCE of FX
FORCE_TOLERANCE = 0.2  #: [N], on the telemetry's low-passed force
RESEND_CYCLES = 1000  #: cycles before a request that changed nothing is sent again
BEFORE = 100  #: cycles before the injection that must be in the starting state
WARMUP = 500  #: cycles of a new subscription before telemetry losses are counted
#: the fault kind of a stalled loop: with ``--overrun-limit 100000`` only a stall (deadlines
#: the clock skipped) trips the overrun cause, and it stays until the loop is on time again
STALL = FaultKind.OVERRUNS
FRESH_STARTS = 4  #: times a case is made again from the start when a run measured nothing
NEW_FAULTS = 3  #: new faults between a fault reset and position that are reset in their turn
RESET_TRIES = 30  #: fault-reset attempts while the cause is still present
RESET_RETRY_CYCLES = 300  #: cycles between two attempts
START_TIMEOUT = 240.0  #: [s] to reach the starting state (a bound only)
READY_TIMEOUT = 90.0  #: [s] for the emulator to be ready and the daemon to answer (a bound only)
STOP_TIMEOUT = 30.0  #: [s] for a process to exit after SIGTERM (a bound only)
#: what a refused fault reset says while the cause (or the quick stop) is still there
RETRYABLE = (
    "cause is still present",
    "bring-up to recover failed",
    "still braking",
    "did not finish the recovery",
    "already running",
    "no daemon answered",  # the CLI's 10 s passed (a loaded machine): kept in the replies
)


# --- the cases ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Case:
    """One row of the fault table.

    ``inject``: scenario faults at SYNC ``inject_at`` — ``drop`` (the TPDOs of ``node``
    lost for ``length`` cycles), ``drive_fault`` (EMCY and fault of drive ``node``, the
    cause present ``length`` cycles), ``freeze_load_cell`` (the cell stops updating for
    ``length`` cycles) — or faults injected at the first cycle >= ``inject_at`` once the
    starting state holds: ``sigstop_daemon`` (the daemon stopped for ``length`` ms),
    ``sigkill_sim`` (the emulator killed; after the fault reset has been refused, started
    again), ``ref_into_mount`` (the workspace reference ``ref``, behind the mount's face:
    the arm, in hold mode, presses the load cell into the mount)."""

    name: str
    fault: str  #: the table's "fault" column
    inject: str
    expect: FaultKind  #: the kind the daemon's fault is expected to have (status ``fault_kinds``)
    setup: str = "position"  #: starting state: "position" or "force" (at FX)
    inject_at: int = 6000  #: [cycles]
    length: int = 0  #: cycles (ms for sigstop_daemon) the cause lasts
    node: int = 0
    ref: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: ref_into_mount: x, y [m], phi [rad]
    daemon_args: tuple[str, ...] = ()  #: more flags for the daemon (they override the others)

    def scenario(self) -> dict | None:
        """The emulator's scenario file for a scenario fault (None for a process fault)."""
        a, b = self.inject_at, self.inject_at + self.length
        if self.inject == "drop":
            return {"faults": {"drop": [{"node": self.node, "start": a, "stop": b}]}}
        if self.inject == "drive_fault":
            return {"faults": {"drive_faults": [{"node": self.node, "at": a, "cause_cycles": self.length}]}}
        if self.inject == "freeze_load_cell":
            return {"faults": {"freeze_load_cell": [{"start": a, "stop": b}]}}
        return None


CASES: tuple[Case, ...] = (
    Case(
        "tpdo_lost",
        "drive 2's TPDOs lost for 200 cycles",
        "drop",
        FaultKind.TPDO_MISSING,
        node=2,
        length=200,
    ),
    Case(
        "drive_fault",
        "drive 3 in fault (EMCY), the cause present 100 cycles",
        "drive_fault",
        FaultKind.DRIVE_FAULT,
        node=3,
        length=100,
    ),
    Case(
        "load_cell_frozen",
        "load cell frozen for 500 cycles",
        "freeze_load_cell",
        FaultKind.CELL_STALE,
        length=500,
    ),
    Case(
        "collision",
        "collision: a workspace reference 7 cm behind the mount's face (x = 0.55 m; the face is at 0.48)",
        "ref_into_mount",
        FaultKind.COLLISION,
        ref=(0.55, 0.0, 0.0),
    ),
    Case(
        "stall",
        "daemon stalled: SIGSTOP 200 ms, then SIGCONT",
        "sigstop_daemon",
        STALL,
        length=200,
    ),
    Case(
        "sim_killed",
        "emulator killed (SIGKILL), started again after a refused fault-reset",
        "sigkill_sim",
        FaultKind.TPDO_MISSING,
    ),
)


def status_fault_kinds(status: dict) -> frozenset[FaultKind]:
    """The kinds of the daemon's present fault in a status reply (``fault_kinds``)."""
    return fault_kinds_of(status.get("fault_kinds", []))


def stall_came_first(case: Case, kinds: frozenset[FaultKind]) -> bool:
    """The daemon's fault after the injection is a stall of the whole VM, not the fault
    under test: the run measured nothing (made again afresh)."""
    return STALL in kinds and case.expect not in kinds


@dataclass
class Result:
    """What one case found: the row, and more for ``--json``."""

    case: str
    fault: str
    daemon_flags: list[str] = field(default_factory=list)
    injected: str = ""
    injection_cycle: int | None = None
    start_state_ok: bool | None = None  #: the BEFORE cycles before the injection in the setup's mode
    fault_cycle: int | None = None
    fault_text: str = ""  #: the daemon's fault (status ``fault``) after the injection, for people
    fault_kinds: list[str] = field(default_factory=list)  #: its kinds (status ``fault_kinds``)
    expected_cause: bool = False  #: fault_kinds has the case's ``expect``
    detected_after: int | None = None
    zero_torque_after: int | None = None
    daemon_alive: bool | None = None
    reset_refused_while_gone: str = ""  #: sim_killed: the reply to fault-reset without the emulator
    recovered: bool | None = None  #: None: not tried (no fault, or the case stopped before)
    recovery: str = ""
    reset_tries: int = 0
    reset_replies: list[str] = field(default_factory=list)  #: the replies to the fault resets after it
    position_after_reset: bool | None = None
    stall_cycles: int | None = None  #: the longest stall of the daemon (status)
    threshold_cycle: int | None = None  #: collision: the first cycle above the threshold (fault dump)
    drive_states: list[str] = field(default_factory=list)
    daemon_exit: int | None = None
    sim_exit: int | None = None
    samples: int = 0
    lost_at_subscriber: int | None = None
    daemon_dropped: int | None = None
    spurious_faults: list[str] = field(default_factory=list)  #: faults during the set-up; spoiled runs
    notes: list[str] = field(default_factory=list)
    sched: str = ""  #: "fifo" or "other" (see :func:`run_case`)
    syncs_lost: int | None = None  #: SYNCs the daemon sent that the emulator never counted
    udp_rcvbuf_errors: int | None = None  #: datagrams dropped at full socket receive buffers
    steal_ms: int | None = None  #: CPU time the hypervisor took from this VM during the case
    error: str = ""  #: the case could not be run to its end: why
    seconds: float = 0.0


class CaseError(RuntimeError):
    """A case could not be run as planned; the message says where it stopped."""


class SpoiledError(CaseError):
    """The run measured nothing: the starting state was not had at the injection, or a
    stall fault came before the fault under test. The case is made again afresh."""


class NotReadyError(SpoiledError):
    """The starting state was not reached before a scenario's injection."""


# --- processes ---------------------------------------------------------------------------
#: spawn(args, cwd=...): a started process (this module's spawn, or tests/processes.py's:
#: the same Proc either way)
Spawn = Callable[..., Proc]


_started: list[Proc] = []  #: what :func:`spawn` started, for :func:`kill_all`
_started_lock = threading.Lock()


def spawn(args: Sequence[str], *, cwd: Path | None = None, env: dict | None = None) -> Proc:
    """The default spawner: a :class:`Proc`, remembered for :func:`kill_all`."""
    p = Proc(args, cwd=cwd, env=env)
    with _started_lock:
        _started.append(p)
    return p


def kill_all() -> None:
    """SIGKILL the group of everything :func:`spawn` started."""
    with _started_lock:
        procs = list(_started)
        _started.clear()
    for p in procs:
        p.kill_group()


def _wait(p: Proc, timeout: float) -> int | None:
    """``p``'s exit status within ``timeout`` seconds, or None."""
    try:
        return p.wait(timeout)
    except (subprocess.TimeoutExpired, TimeoutError, ProcessTimeoutError):
        return None


def fifo_permitted() -> bool:
    """SCHED_FIFO can be had here (root, or RLIMIT_RTPRIO high enough) and chrt exists."""
    import resource  # noqa: PLC0415
    import shutil  # noqa: PLC0415

    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return shutil.which("chrt") is not None and (os.geteuid() == 0 or soft >= DAEMON_PRIORITY)


def steal_ticks() -> int | None:
    """CPU time stolen from this (virtual) machine by its hypervisor so far [USER_HZ ticks]."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8])
    except (OSError, IndexError, ValueError):
        return None


def udp_counters() -> dict[str, int]:
    """This network namespace's UDP counters (/proc/net/snmp): datagrams in, and those
    dropped because a socket's receive buffer was full."""
    try:
        lines = [x.split() for x in Path("/proc/net/snmp").read_text().splitlines() if x.startswith("Udp:")]
        return dict(zip(lines[0][1:], map(int, lines[1][1:]), strict=True))
    except (OSError, IndexError, ValueError):
        return {}


# --- one case ----------------------------------------------------------------------------
class _Run:
    """The processes, the telemetry and the counters of one case."""

    def __init__(self, case: Case, spawn_: Spawn, workdir: Path, flags: list[str], fifo: bool, watch: int):
        self.case, self.spawn, self.wd = case, spawn_, workdir
        self.flags, self.fifo, self.watch = flags, fifo, watch
        self.limits: SupervisorLimits = load_service().supervisor
        # the daemon's command channel: its Unix socket, in a short runtime directory of this
        # run's own (0700; a socket path has at most 107 bytes, a --workdir may be longer)
        self.runtime_dir = Path(tempfile.mkdtemp(prefix="hpfc-rt-"))
        self.endpoint = f"unixsock-stream/{self.runtime_dir / 'zenoh.sock'}"
        self.procs: list[Proc] = []
        self.sims: list[Proc] = []
        self.daemon: Proc | None = None
        self.stopped = False  #: the daemon is SIGSTOPped
        self.samples: list[TelemetrySample] = []
        self.spurious: list[str] = []
        self.session = None
        self._sub = None
        self._half_recoveries = 0  #: bus recoveries that brought the bus up, then found the cause
        self.reset_sent_at = 0  #: the last cycle seen before the last fault-reset was sent

    # processes
    def start_sim(self, scenario: Path | None) -> Proc:
        # soft: the profile of the README's table (the faults, not the contact, are the point)
        args = [*PY, "sim", "--interface", "udp_multicast", "--profile", "soft"]
        if scenario is not None:
            args += ["--scenario", str(scenario)]
        # the emulator stands in for the drives, hardware with timing of its own: under
        # fifo it gets SCHED_FIFO too, below the loop (as tools/bench_daemon.py does)
        sim = self.spawn([*(["chrt", "-f", str(SIM_PRIORITY)] if self.fifo else []), *args], cwd=self.wd)
        self.procs.append(sim)
        self.sims.append(sim)
        if not sim.wait_for_line("emulator ready", READY_TIMEOUT):
            raise CaseError(f"hpfc sim not ready in {READY_TIMEOUT:g} s: {sim.stderr_text[-800:]}")
        return sim

    def start_daemon(self) -> None:
        """The daemon, and this process's Zenoh session to it with the telemetry subscriber."""
        import zenoh  # noqa: PLC0415

        from hpfc_hil.service.zenoh_io import TELEMETRY_KEY, session_config  # noqa: PLC0415

        args = [*PY, "daemon", "--interface", "udp_multicast", "--listen", self.endpoint, *self.flags]
        log.info("  $ hpfc %s", shlex.join(args[len(PY) :]))
        d = self.daemon = self.spawn(args, cwd=self.wd)
        self.procs.append(d)
        if not d.wait_for_line("daemon ready", READY_TIMEOUT):  # Zenoh listens from before bring-up
            raise CaseError(
                f"the daemon not ready in {READY_TIMEOUT:g} s ({d.popen.poll()}): {d.stderr_text[-800:]}"
            )
        self.session = zenoh.open(session_config(connect=[self.endpoint]))
        self._sub = self.session.declare_subscriber(
            TELEMETRY_KEY, lambda s: self.samples.append(decode(bytes(s.payload.to_bytes())))
        )

    def command(self, name: str, payload: dict | None = None) -> dict:
        """One command over this process's session (the function the CLI uses)."""
        from hpfc_hil.service.zenoh_io import NoDaemonError, command  # noqa: PLC0415

        for _ in range(5):
            with contextlib.suppress(NoDaemonError):
                return command(self.session, name, payload, timeout=5.0)
        raise CaseError(f"the daemon does not answer {name}")

    def cli(self, *args: str, timeout: float = 60.0) -> tuple[int | None, dict]:
        """``hpfc ARGS --connect EP --json`` as a process of its own: exit status, reply."""
        p = self.spawn([*PY, *args, "--connect", self.endpoint, "--json"], cwd=self.wd)
        try:
            rc = _wait(p, timeout)
        finally:
            p.kill_group()
        out = p.stdout_text.strip().splitlines()
        try:
            reply = json.loads(out[-1]) if out else {"error": p.stderr_text.strip()[-300:]}
        except json.JSONDecodeError:
            reply = {"error": out[-1]}
        if rc is None:
            reply.setdefault("error", f"no reply in {timeout:g} s")
        return rc, reply

    def in_fault(self) -> bool:
        """The daemon's status says it is in fault (a request it refused may have been
        refused for that: its mode, not its refusal's sentence, says so)."""
        return self.command("status").get("mode") == "fault"

    def daemon_alive(self) -> bool:
        return self.daemon is not None and self.daemon.popen.poll() is None

    def sigstop(self, ms: int) -> None:
        assert self.daemon is not None
        self.daemon.signal(signal.SIGSTOP)
        self.stopped = True
        try:
            time.sleep(ms / 1000)
        finally:
            self.daemon.signal(signal.SIGCONT)
            self.stopped = False

    def stop(self, p: Proc | None, what: str) -> int | None:
        """SIGTERM, then its exit status (bounded); SIGKILL to the group if it hangs."""
        if p is None:
            return None
        if p.popen.poll() is not None:
            return p.popen.returncode
        p.signal(signal.SIGTERM)
        rc = _wait(p, STOP_TIMEOUT)
        if rc is None:
            p.kill_group()
            raise CaseError(f"{what} did not exit within {STOP_TIMEOUT:g} s of SIGTERM (killed)")
        return rc

    def close(self) -> None:
        if self._sub is not None:
            with contextlib.suppress(Exception):
                self._sub.undeclare()
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
        for p in self.procs:
            if self.stopped and p is self.daemon:
                with contextlib.suppress(Exception):
                    p.signal(signal.SIGCONT)
            p.kill_group()
        shutil.rmtree(self.runtime_dir, ignore_errors=True)

    # telemetry
    def last(self) -> TelemetrySample | None:
        return self.samples[-1] if self.samples else None

    def cycle(self) -> int:
        s = self.last()
        return s.cycle if s is not None else 0

    def wait_cycle(self, target: int, what: str) -> TelemetrySample:
        """Until telemetry shows cycle ``target``; bounded (generously) by the wall clock."""
        bound = 60.0 + 20.0 * max(0, target - self.cycle()) / 1000
        t0 = said = time.monotonic()
        while True:
            s = self.last()
            if s is not None and s.cycle >= target:
                return s
            if not self.daemon_alive():
                raise CaseError(f"the daemon exited ({self.daemon.popen.poll()}) waiting for {what}")  # type: ignore[union-attr]
            now = time.monotonic()
            if now - t0 > bound:
                raise CaseError(
                    f"no cycle {target} in {bound:.0f} s ({what}; last cycle seen: {self.cycle()})"
                )
            if now - said > 10:
                log.info("  … waiting for cycle %d (%s); now at %d", target, what, self.cycle())
                said = now
            time.sleep(0.05)

    def wait_mode(self, mode: str, after: int, within: int) -> TelemetrySample | None:
        """The first sample in ``mode`` after cycle ``after``, waiting up to ``within`` cycles."""
        end = after + within
        while True:
            for s in reversed(self.samples):
                if s.cycle <= after:
                    break
                if s.mode == mode:
                    return s
            if self.cycle() >= end:
                return None
            self.wait_cycle(min(end, self.cycle() + 20), f"mode {mode}")

    def tail(self, n: int) -> list[TelemetrySample]:
        """The last ``n`` samples if they are ``n`` consecutive cycles, else []."""
        t = self.samples[-n:]
        return t if len(t) == n and t[-1].cycle - t[0].cycle == n - 1 else []

    def position_settled(self) -> bool:
        lim = self.limits
        t = self.tail(lim.settle_cycles)
        return bool(t) and all(
            s.mode == "position"
            and all(abs(q - r) < lim.settle_tolerance for q, r in zip(s.q_hat, s.q_ref, strict=True))
            and all(abs(v) < lim.settle_velocity for v in s.dq_hat)
            for s in t
        )

    def force_settled(self) -> bool:
        t = self.tail(FORCE_SETTLED)
        return bool(t) and all(s.mode == "force" and abs(s.force - FX) < FORCE_TOLERANCE for s in t)

    def ready(self) -> bool:
        return self.force_settled() if self.case.setup == "force" else self.position_settled()

    @property
    def bus_resyncs(self) -> int:
        """SYNCs the emulator got beyond the daemon's cycles: one in each bus recovery that
        brought the bus up (the loop's restart reads the pose with a SYNC of its own)."""
        text = self.daemon.stderr_text if self.daemon is not None else ""
        return text.count("bus recovered") + self._half_recoveries

    # the starting state
    def reach_start(self, sync: int | None = None) -> None:
        """Into the case's starting state, resetting faults that come first; CaseError if
        that cannot be done (before the scenario's SYNC ``sync``, or in START_TIMEOUT)."""
        deadline = time.monotonic() + START_TIMEOUT
        sent: dict[str, int] = {}
        while not self.ready():
            s = self.last()
            if s is not None and sync is not None and s.cycle >= sync - self.bus_resyncs - 1:
                raise NotReadyError(
                    f"not in the starting state before the injection at SYNC {sync} "
                    f"(mode {s.mode} at cycle {s.cycle}; {len(self.spurious)} faults before)"
                )
            if time.monotonic() > deadline:
                raise CaseError(f"not in the starting state in {START_TIMEOUT:g} s (last: {s})")
            if not self.daemon_alive():
                raise CaseError(f"the daemon exited ({self.daemon.popen.poll()}) before the injection")  # type: ignore[union-attr]
            if s is None:
                time.sleep(0.1)
                continue
            cyc = s.cycle
            if s.mode == "fault":
                text = self.command("status").get("fault", "")
                found = re.findall(r"fault at cycle (\d+):", self.daemon.stderr_text)  # type: ignore[union-attr]
                at = found[-1] if found else f"~{cyc}"
                self.spurious.append(f"fault during the set-up, at cycle {at}: {text}")
                log.warning("  fault during the set-up, at cycle %s: %s; resetting it", at, text)
                ok, _, replies = self.fault_reset()
                if not ok:
                    raise CaseError(
                        f"a fault before the injection ({text}) could not be reset: {replies[-1]}"
                    )
                sent.clear()
            elif (
                s.mode in ("idle", "stopped") and cyc - sent.get("position", -RESEND_CYCLES) >= RESEND_CYCLES
            ):
                r = self.command("position")
                if r.get("ok"):
                    sent["position"] = cyc
                    log.info("  position at cycle %d", cyc)
                elif not self.in_fault():  # a fault: reset in the next round
                    raise CaseError(f"position refused: {r}")
            elif (
                self.case.setup == "force"
                and s.mode == "position"
                and self.position_settled()
                and cyc - sent.get("force", -RESEND_CYCLES) >= RESEND_CYCLES
            ):
                r = self.command("force_on", {"fx": FX})
                if r.get("ok"):
                    sent["force"] = cyc
                    log.info("  force on at %g N at cycle %d", FX, cyc)
                elif "not settled" not in r.get("error", "") and not self.in_fault():
                    raise CaseError(f"force_on refused: {r}")
            time.sleep(0.1)

    def hold_start(self, until: Callable[[], int], sync: int | None = None) -> None:
        """The starting state, kept (faults reset, the mode set again) until telemetry
        shows cycle ``until()``; NotReadyError if it is lost and not back before SYNC ``sync``."""
        self.reach_start(sync)
        while self.cycle() < until():
            s = self.last()
            if s is None or s.mode != self.case.setup:
                self.reach_start(sync)
            if not self.daemon_alive():
                raise CaseError(f"the daemon exited ({self.daemon.popen.poll()}) before the injection")  # type: ignore[union-attr]
            time.sleep(0.05)

    def held_before(self, inj: int) -> bool:
        """The BEFORE cycles before ``inj`` were all in the starting state's mode."""
        before = [s for s in self.samples if inj - BEFORE <= s.cycle < inj]
        return len(before) >= BEFORE // 2 and all(s.mode == self.case.setup for s in before)

    def fault_reset(self) -> tuple[bool, int, list[str]]:
        """``hpfc fault-reset`` until accepted, while the reply says the cause (or the
        quick stop) is still there, RESET_TRIES times at most, RESET_RETRY_CYCLES cycles
        apart: (accepted, tries, replies)."""
        replies: list[str] = []
        for i in range(1, RESET_TRIES + 1):
            self.reset_sent_at = self.cycle()
            rc, r = self.cli("fault-reset")
            err = r.get("error", "")
            replies.append("ok" if rc == 0 else err or f"exit {rc}")
            self._half_recoveries += "bus brought up, but" in err
            if rc == 0:
                return True, i, replies
            if not any(m in err for m in RETRYABLE):
                return False, i, replies
            self.wait_cycle(self.cycle() + RESET_RETRY_CYCLES, "the next fault-reset attempt")
        return False, RESET_TRIES, replies


def run_case(
    case: Case,
    *,
    seconds_after: float = 2.0,
    missing_cycles: int | None = None,
    missed_limit: int | None = None,
    fifo: bool = True,
    spawn_: Spawn | None = None,
    workdir: Path | None = None,
) -> Result:
    """Run ``case`` (in a private network namespace); its :class:`Result`. A case that
    cannot be run to its end has ``error`` set, and the columns it got to.

    ``missing_cycles``, ``missed_limit``: the daemon's flags (None: service.yaml's).
    ``fifo``: the daemon at SCHED_FIFO 80 with ``--mlockall`` (config/hpfc.service) and the
    emulator at SCHED_FIFO 70 (chrt), where permitted; else both at SCHED_OTHER.
    ``spawn_``: starts every process (default: this module's :func:`spawn`)."""
    t0 = time.monotonic()
    fifo = fifo and fifo_permitted()
    flags = ["--overrun-limit", "100000"]
    if missing_cycles is not None:
        flags += ["--missing-cycles", str(missing_cycles)]
    if missed_limit is not None:
        flags += ["--missed-limit", str(missed_limit)]
    if fifo:  # as config/hpfc.service runs it
        flags += ["--fifo-priority", str(DAEMON_PRIORITY), "--mlockall"]
    flags += case.daemon_args
    udp0, steal0 = udp_counters(), steal_ticks()
    earlier: list[str] = []
    with contextlib.ExitStack() as stack:
        if workdir is None:
            workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="fault-campaign-")))
        for n in range(FRESH_STARTS + 1):
            res = Result(case.name, case.fault, daemon_flags=flags, sched="fifo" if fifo else "other")
            res.spurious_faults += earlier
            wd = workdir / case.name / (f"afresh-{n}" if n else "")
            wd.mkdir(parents=True, exist_ok=True)
            run = _Run(case, spawn_ or spawn, wd, flags, fifo, round(seconds_after * 1000))
            run.spurious = res.spurious_faults
            spoiled = _one_run(case, run, res)
            if not (spoiled or (res.error and res.injection_cycle is None)) or n == FRESH_STARTS:
                break
            earlier = [*res.spurious_faults, f"run {n + 1} spoiled ({res.error}): made again afresh"]
            log.warning("  %s: run %d spoiled; again afresh", case.name, n + 1)
    _bus_counts(run, res, udp0)
    steal1 = steal_ticks()
    if steal0 is not None and steal1 is not None:
        res.steal_ms = (steal1 - steal0) * 1000 // os.sysconf("SC_CLK_TCK")
    res.seconds = round(time.monotonic() - t0, 1)
    return res


def _one_run(case: Case, run: _Run, res: Result) -> bool:
    """The case with one emulator and one daemon; every process killed at the end.
    Whether the run was spoiled (:class:`SpoiledError`)."""
    spoiled = False
    try:
        try:
            _run(case, run, res)
        except CaseError as e:
            res.error = str(e)
            spoiled = isinstance(e, SpoiledError)
            log.error("  %s: %s", case.name, e)
        try:
            _finish(run, res)
        except CaseError as e:
            res.error = f"{res.error}; {e}" if res.error else str(e)
            log.error("  %s: %s", case.name, e)
    finally:
        run.close()
        for name, p in (("daemon", run.daemon), *((f"sim{i}", s) for i, s in enumerate(run.sims))):
            if p is not None:
                (run.wd / f"{name}.log").write_text(p.stderr_text)
        _save_telemetry(run.samples, run.wd / "telemetry.npz")
    return spoiled


def _run(case: Case, run: _Run, res: Result) -> None:
    scenario = case.scenario()
    path = None
    if scenario is not None:
        path = run.wd / f"{case.name}.yaml"
        path.write_text(yaml.safe_dump(scenario, sort_keys=False))
    log.info("%s: %s", case.name, case.fault)
    run.start_sim(path)
    run.start_daemon()
    log.info("  emulator and daemon up")

    # the starting state, the injection, the watch
    inj = _scenario_injection(case, run, res) if scenario is not None else _inject(case, run, res)
    res.injection_cycle = inj
    run.wait_cycle(inj + run.watch, "the end of the watch")
    res.start_state_ok = run.held_before(inj)
    if not res.start_state_ok:
        modes = sorted({s.mode for s in run.samples if inj - BEFORE <= s.cycle < inj})
        raise SpoiledError(
            f"not in the starting state at the injection (modes in the {BEFORE} cycles before: {modes})"
        )
    after = [s for s in run.samples if s.cycle >= inj]
    fault = next((s for s in after if s.mode == "fault"), None)
    st = run.command("status")
    text = st.get("fault", "") if fault is not None else ""
    kinds = status_fault_kinds(st) if fault is not None else frozenset()
    if stall_came_first(case, kinds):  # the VM froze before the fault under test
        raise SpoiledError(f"a stall fault came first, at cycle {fault.cycle}: {text}")  # type: ignore[union-attr]
    res.daemon_alive = run.daemon_alive()
    if fault is not None:
        res.fault_cycle = fault.cycle
        res.detected_after = fault.cycle - inj
        res.fault_text = text
        res.fault_kinds = sorted(kinds)
        res.expected_cause = case.expect in kinds
        zero = next((s for s in after if s.cycle >= fault.cycle and s.tau == (0.0, 0.0, 0.0)), None)
        res.zero_torque_after = zero.cycle - inj if zero is not None else None
        log.info("  fault at cycle %d (+%d): %s", fault.cycle, res.detected_after, text)
    else:
        log.info("  no fault in the %d cycles after the injection (mode %s)", run.watch, st.get("mode"))
    _case_notes(case, run, res, inj, st)

    # the recovery
    if case.inject == "sigkill_sim":
        rc, r = run.cli("fault-reset")
        res.reset_refused_while_gone = "accepted" if rc == 0 else r.get("error", f"exit {rc}")
        log.info("  fault-reset without the emulator: %s", res.reset_refused_while_gone)
        res.daemon_alive = res.daemon_alive and run.daemon_alive()
        log.info("  the emulator started again")
        run.start_sim(None)
    if fault is None:
        res.recovery = "n/a (no fault)"
        return
    ok, tries, replies = run.fault_reset()
    res.reset_tries, res.reset_replies = tries, replies
    if not ok:
        res.recovered = False
        res.recovery = f"no, {tries} tries: {replies[-1]}"
    else:
        res.recovered, res.recovery = _position_after_reset(run, res, tries)
    log.info("  fault-reset: %s", res.recovery)


def _inject(case: Case, run: _Run, res: Result) -> int:
    """A fault injected now (at the first cycle >= ``inject_at`` in the starting state):
    the cycle last seen in telemetry."""
    run.hold_start(lambda: case.inject_at)
    if not run.ready():  # the mode held, but not settled: settled again
        run.reach_start()
    inj = run.cycle()
    if case.inject == "sigstop_daemon":
        log.info("  SIGSTOP to the daemon at cycle %d for %d ms, then SIGCONT", inj, case.length)
        run.sigstop(case.length)
        res.injected = f"cycle {inj} (SIGSTOP {case.length} ms)"
    elif case.inject == "sigkill_sim":
        log.info("  SIGKILL to the emulator at cycle %d", inj)
        run.sims[-1].kill_group()
        res.injected = f"cycle {inj} (SIGKILL)"
    elif case.inject == "ref_into_mount":
        x, y, phi = case.ref
        log.info("  ref x=%g y=%g phi=%g at cycle %d", x, y, phi, inj)
        r = run.command("ref", {"x": x, "y": y, "phi": phi})
        if not r.get("ok"):
            raise CaseError(f"ref refused: {r}")
        res.injected = f"cycle {inj} (ref {x:g} {y:g} {phi:g})"
    else:
        raise ValueError(f"inject = {case.inject!r}")
    return inj


def _position_after_reset(run: _Run, res: Result, tries: int) -> tuple[bool, str]:
    """After an accepted fault reset: idle (telemetry and status), then ``hpfc position``
    accepted. A new fault between the two (the hypervisor freezing this VM for a second
    trips the missed limit) is reset in its turn, NEW_FAULTS times at most, and noted."""
    new: list[str] = []
    for _ in range(NEW_FAULTS + 1):
        # the reply comes once the reset is done (bus recovery) or queued (the supervisor's
        # alone): idle in telemetry after the request, then in the status
        mark = run.reset_sent_at
        if run.wait_mode("idle", mark, 3000 + run.cycle() - mark) is None:
            return (
                False,
                f"fault-reset ok, but no idle in telemetry; status {run.command('status').get('mode')}",
            )
        st = run.command("status")
        sent = run.cycle()
        rc, r = run.cli("position")
        res.position_after_reset = rc == 0
        if rc == 0:
            run.wait_mode("position", sent, 3000 + run.cycle() - sent)
            text = "yes" if tries == 1 else f"yes, at try {tries}"
            if new:
                text += f" (then a new fault before position, reset too: {'; '.join(new)})"
            if st.get("mode") != "idle":
                return (
                    False,
                    f"fault-reset ok, position accepted, but the status said {st.get('mode')}, not idle",
                )
            return True, text
        now = run.command("status")
        if now.get("mode") != "fault":  # refused for another reason than a new fault
            return False, f"fault-reset ok, status {st.get('mode')}; position refused: {r.get('error')}"
        fault = f"{now.get('fault', '')} [{', '.join(sorted(status_fault_kinds(now)))}]"
        new.append(fault)
        res.notes.append(f"a new fault between the reset and position: {fault}")
        log.warning("  a new fault between the reset and position: %s; resetting it", fault)
        ok, _, replies = run.fault_reset()
        res.reset_replies += replies
        if not ok:
            return False, f"fault-reset ok, then a new fault ({fault}) not reset: {replies[-1]}"
    return False, f"fault-reset ok, but {len(new)} new faults before position: {'; '.join(new)}"


def _scenario_injection(case: Case, run: _Run, res: Result) -> int:
    """The daemon's cycle of the scenario's injection, met in the starting state."""

    def at() -> int:
        return case.inject_at - run.bus_resyncs  # the emulator's SYNC count is one ahead a recovery

    run.hold_start(lambda: at() - 1, case.inject_at)
    inj = at()
    log.info("  starting state held to cycle %d; the fault comes at cycle %d", run.cycle(), inj)
    run.wait_cycle(inj + 1, "the injection")
    res.injected = f"cycle {inj} (scenario)"
    return inj


def _missing(cycles: list[int]) -> int:
    """Cycle numbers missing between the first and the last of ``cycles``."""
    return max(cycles) - min(cycles) + 1 - len(set(cycles)) if cycles else 0


def _finish(run: _Run, res: Result) -> None:
    """The telemetry counts, then SIGTERM to the daemon and to the emulator (as far as
    the case got); the drives' states from the emulator's last log line."""
    if run.daemon_alive() and run.session is not None:
        res.daemon_dropped = run.command("status").get("telemetry", {}).get("dropped")
    cycles = [s.cycle for s in run.samples]
    res.samples = len(cycles)
    if cycles:  # counted once the subscription is WARMUP cycles old; gaps before it noted
        first = cycles[0] + WARMUP
        res.lost_at_subscriber = _missing([c for c in cycles if c >= first])
        early = _missing([c for c in cycles if c < first])
        if early:
            res.notes.append(
                f"{early} samples missing in the first {WARMUP} cycles of the subscription "
                "(Zenoh still declaring it): not counted"
            )
    if run.daemon is not None:
        res.daemon_exit = run.stop(run.daemon, "the daemon")
    live = run.sims[-1] if run.sims else None
    if live is not None and live.popen.poll() is None:
        res.sim_exit = run.stop(live, "hpfc sim")
        m = re.search(r"drive states at exit: (.*?); NMT", live.stderr_text)
        res.drive_states = [x.split(": ", 1)[1] for x in m.group(1).split(", ")] if m else []
    log.info(
        "  stopped: daemon exit %s, drives %s; %d samples, %s lost, %s dropped",
        res.daemon_exit,
        res.drive_states,
        res.samples,
        res.lost_at_subscriber,
        res.daemon_dropped,
    )


def _case_notes(case: Case, run: _Run, res: Result, inj: int, st: dict) -> None:
    """Figures that explain a row (in ``--json`` and under the table)."""
    window = [s for s in run.samples if inj <= s.cycle < inj + max(case.length, 1)]
    if case.inject == "sigstop_daemon":
        res.stall_cycles = st.get("longest_stall_cycles")
        res.notes.append(f"longest stall {res.stall_cycles} cycles, {st.get('stalls')} stalls in all")
    if case.inject == "ref_into_mount":
        window = [s for s in run.samples if inj <= s.cycle <= (res.fault_cycle or inj + run.watch)]
        if res.fault_cycle is not None:
            res.threshold_cycle = _first_above(run, res.fault_cycle, run.limits.collision_force)
            if res.threshold_cycle is not None:
                res.notes.append(
                    f"raw load-cell force first above {run.limits.collision_force:g} N at cycle "
                    f"{res.threshold_cycle} (the daemon's fault dump): the fault came "
                    f"{res.fault_cycle - res.threshold_cycle} cycles after it; the rest is the move "
                    "into the mount"
                )
    if case.inject in ("ref_into_mount", "freeze_load_cell") and window:
        f = [s.force for s in window]
        res.notes.append(f"force (low-passed, telemetry) over the window: {min(f):.2f} to {max(f):.2f} N")
    if res.fault_cycle is not None and not res.expected_cause:
        res.notes.append(f"expected a fault of kind {case.expect}, got {', '.join(res.fault_kinds)}")
    if res.fault_cycle is None:
        causes = st.get("causes")
        res.notes.append(
            f"no fault: mode {st.get('mode')}, causes {causes} (expected a fault of kind {case.expect})"
        )


def _first_above(run: _Run, fault_cycle: int, limit: float) -> int | None:
    """The first cycle of the daemon's fault dump for ``fault_cycle`` whose raw load-cell
    force is above ``limit`` (the dump is written by a thread: waited for, bounded)."""
    import numpy as np  # noqa: PLC0415

    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        for f in (run.wd / "runs" / "faults").glob(f"*-cycle{fault_cycle}.npz"):
            with contextlib.suppress(OSError, ValueError, KeyError, EOFError):
                d = np.load(f)
                above = np.flatnonzero(np.abs(d["force"]) > limit)
                return int(d["cycle"][above[0]]) if above.size else None
        time.sleep(0.2)
    return None


def _bus_counts(run: _Run, res: Result, udp0: dict[str, int]) -> None:
    """SYNCs the emulator never got, and datagrams dropped at full receive buffers."""
    udp1 = udp_counters()
    if udp0 and udp1:
        res.udp_rcvbuf_errors = udp1["RcvbufErrors"] - udp0["RcvbufErrors"]
    if run.daemon is None:
        return
    text = run.daemon.stderr_text
    if run.fifo and f"SCHED_FIFO priority {DAEMON_PRIORITY}: granted" not in text:
        res.notes.append("SCHED_FIFO was not granted to the daemon's loop (see its log)")
    d = re.search(r"daemon stopped after (\d+) cycles", text)
    e = (
        re.search(r"emulator stopped after (\d+) SYNCs", run.sims[0].stderr_text)
        if len(run.sims) == 1
        else None
    )
    if d and e:  # a killed emulator says nothing at its end
        res.syncs_lost = int(d.group(1)) + run.bus_resyncs - int(e.group(1))
        if res.syncs_lost:
            res.notes.append(
                f"{res.syncs_lost} SYNCs never reached the emulator ({res.udp_rcvbuf_errors} UDP "
                "datagrams dropped at full receive buffers): the scenario's SYNC count fell behind the "
                f"daemon's cycles, so 'detected after' may be up to {res.syncs_lost} cycles too long"
            )


def _save_telemetry(samples: list[TelemetrySample], path: Path) -> None:
    """What the subscriber got, for a look afterwards (numpy arrays)."""
    if not samples:
        return
    import numpy as np  # noqa: PLC0415

    s = list(samples)
    np.savez_compressed(
        path,
        cycle=np.array([x.cycle for x in s]),
        mode=np.array([x.mode for x in s]),
        force=np.array([x.force for x in s]),
        fx_ref=np.array([x.fx_ref for x in s]),
        tau=np.array([x.tau for x in s]),
        q_hat=np.array([x.q_hat for x in s]),
        dq_hat=np.array([x.dq_hat for x in s]),
        q_ref=np.array([x.q_ref for x in s]),
        X_hat=np.array([x.X_hat for x in s]),
        missed=np.array([x.missed for x in s]),
    )


# --- the table ---------------------------------------------------------------------------
HEADER = (
    "| fault | injected | detected after [cycles] | zero torque after [cycles] | drives at the end "
    "| daemon alive | recovered by fault-reset | telemetry samples lost |"
)


def _cell(x: Any) -> str:
    return str(x).replace("|", "\\|").replace("\n", " ")


def _drives(states: list[str]) -> str:
    if not states:
        return "—"
    if len(set(states)) == 1:
        return f"{states[0]} ×{len(states)}"
    return ", ".join(f"{i + 1}: {s}" for i, s in enumerate(states))


def row(r: Result) -> str:
    """One Markdown row of the table."""
    if r.fault_cycle is not None:
        detected = f"{r.detected_after} ({r.fault_text})"
        if not r.expected_cause:
            detected += " — not the fault injected"
    elif r.injection_cycle is not None and not r.error:
        detected = "not detected"
    else:
        detected = "—"
    if r.error:
        detected += f" [case stopped: {r.error}]"
    zero = "—" if r.zero_torque_after is None else str(r.zero_torque_after)
    alive = "—" if r.daemon_alive is None else ("yes" if r.daemon_alive else "no")
    recovery = r.recovery or "—"
    if r.reset_refused_while_gone:
        recovery += f"; refused while the emulator was gone: {r.reset_refused_while_gone}"
    lost = (
        "—" if r.lost_at_subscriber is None else f"{r.lost_at_subscriber} (daemon dropped {r.daemon_dropped})"
    )
    cells = (r.fault, r.injected or "—", detected, zero, _drives(r.drive_states), alive, recovery, lost)
    return "| " + " | ".join(_cell(c) for c in cells) + " |"


def table(results: Sequence[Result]) -> str:
    return "\n".join([HEADER, "|" + "---|" * 8, *(row(r) for r in results)])


def main(argv: Sequence[str] | None = None) -> int:
    names = [c.name for c in CASES]
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default="", help=f"comma-separated cases: {', '.join(names)}")
    ap.add_argument(
        "--seconds-after", type=float, default=2.0, help="watch this long after the injection [s]"
    )
    ap.add_argument(
        "--missing-cycles", type=int, default=None, help="the daemon's flag (default: service.yaml's)"
    )
    ap.add_argument(
        "--missed-limit", type=int, default=None, help="the daemon's flag (default: service.yaml's)"
    )
    ap.add_argument(
        "--sched",
        choices=("fifo", "other"),
        default="fifo",
        help="fifo (default): the daemon at SCHED_FIFO 80 with --mlockall, as config/hpfc.service runs "
        "it, and the emulator at SCHED_FIFO 70; other: both at SCHED_OTHER",
    )
    ap.add_argument("--json", action="store_true", help="one JSON object a case too, after the table")
    ap.add_argument("--workdir", type=Path, default=None, help="keep scenario files, logs and telemetry here")
    args = ap.parse_args(argv)
    only = [x for x in args.only.split(",") if x]
    unknown = sorted(set(only) - set(names))
    if unknown:
        ap.error(f"--only: unknown case {unknown[0]!r}; accepted: {', '.join(names)}")
    if not 0.1 <= args.seconds_after <= 600:
        ap.error(f"--seconds-after: {args.seconds_after:g}; accepted: 0.1 to 600 s")
    if not only_loopback()[0]:
        return reexec_in_netns(__file__, "fault_campaign")
    logging.basicConfig(
        level=logging.INFO, stream=sys.stderr, format="%(asctime)s fault_campaign: %(message)s", datefmt="%X"
    )
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # the finally blocks kill what runs
    results = []
    chosen = [c for c in CASES if not only or c.name in only]
    pr = Progress(len(chosen), "fault_campaign", "cases", delay=0.0)
    try:
        for case in chosen:
            r = run_case(
                case,
                seconds_after=args.seconds_after,
                missing_cycles=args.missing_cycles,
                missed_limit=args.missed_limit,
                fifo=args.sched == "fifo",
                workdir=args.workdir,
            )
            log.info("%s: done in %.0f s", case.name, r.seconds)
            results.append(r)
            pr.advance(1, f"{case.name} in {r.seconds:.0f} s")
    finally:
        pr.close()
        kill_all()
    print(table(results))
    notes = [(r.case, n) for r in results for n in (*r.spurious_faults, *r.notes)]
    if notes:
        print()
        for name, n in notes:
            print(f"- {name}: {n}")
    if args.json:
        for r in results:
            print(json.dumps(dataclasses.asdict(r)))
    return 0 if all(not r.error for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
