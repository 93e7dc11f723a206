"""The control loop: it owns time.

One cycle: ``boundary`` (the daemon's mailbox: stops and requests handed to the
supervisor) → ``supervisor.begin_cycle()`` (requests applied at the boundary) → SYNC →
(lockstep: let the plant answer) → ``ArmIO.read()`` → ``controller.update()`` →
``supervisor.end_cycle()`` (faults, torque gate) → ``ArmIO.write()`` → record.

Two clocks, nothing else changes:

* :class:`LockstepClock` — simulated time; the next SYNC as soon as the plant has
  answered (``pump``), deterministic;
* :class:`RealTimeClock` — absolute deadlines on CLOCK_MONOTONIC (k · T_s from the
  start, so sleeps never accumulate drift), with wake-up latency, compute time and
  overruns measured every cycle.

A clock that skips: a wake-up more than one period past its deadline (the process was
stalled: preempted, stopped, swapped) does not run the backlog back to back — the
deadlines that passed are skipped, counted as *missed* (status ``missed``, telemetry
``missed``), and the loop resumes on the next deadline still in the future. A burst of
SYNCs with no period between them would break what the observer assumes (T_s between
samples) and what the drives expect.

What the controller is told about a gap of m skipped deadlines: nothing, while m is
below ``missed_limit``. The next cycle is one observer step after the last, as on the
emulator (its time is SYNCs: in a gap the emulated arm does not move, so this is exact
there). On hardware the arm moved under the held torque for m periods; that motion,
at most ½ (τ_max/J_n)(4 T_s)² ≈ 2e-4 rad for m ≤ 4, is taken by the observer for a
disturbance and decays with its poles (−40 … −48 s⁻¹). Propagating the observer
through the gap instead (exact for hardware) was tried and dropped: on the SYNC-timed
emulator every gap then injected a motion that did not happen, and with the thousands
of stalls of a loaded VM the estimate ran away (the arm left the workspace in
``hpfc daemon --sim`` with two busy processes). The PFC and the force law keep no time
of their own. A gap of ``missed_limit`` or more deadlines is a fault (zero torque,
whatever the reaction), and the observer is reset to the measured pose rather than
carried across a gap its model cannot bridge. The supervisor's overrun cause stays until
``overrun_clear_cycles`` cycles in a row were on time, then ``fault-reset`` works.

:func:`apply_realtime` asks for SCHED_FIFO, CPU affinity and ``mlockall``; each is refused
cleanly (logged with the reason) where not permitted. Garbage collection is frozen and
disabled during the loop so that it cannot run inside a cycle.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from drivers import cia402 as ds
from drivers.arm_io import ArmIO, ArmReading
from hpfc_base.kinematics import Vec3
from hpfc_hil.config.service import RealtimeSettings
from hpfc_hil.control import Command, Controller, Measurement, References
from hpfc_hil.loop.ports import Boundary, TelemetrySink
from hpfc_hil.loop.supervisor import CycleInput, Mode, Supervisor
from hpfc_hil.loop.trace import column_views
from hpfc_hil.service.fault_dumps import FaultDumpWriter, Snapshot, now_utc
from hpfc_hil.service.telemetry import TelemetrySample, encode

log = logging.getLogger(__name__)

MCL_CURRENT, MCL_FUTURE = 1, 2
#: statusword bit 3, set in *fault* and *fault reaction active* (CiA 402) and in neither
#: other state: a cycle whose three statuswords have it clear and no EMCY has no drive fault
_FAULT_BIT = 0x0008
_NO_DRIVE_FAULT = (False, False, False)


def apply_realtime(s: RealtimeSettings) -> list[str]:
    """Ask for what ``s`` says; return one line per request saying what happened.

    The interpreter's switch interval is set too: a thread waiting for the GIL (the loop,
    woken at its deadline) asks the holder to drop it only after this interval, 5 ms by
    default — longer than a cycle."""
    out = []
    if s.fifo_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(s.fifo_priority))
            out.append(f"SCHED_FIFO priority {s.fifo_priority}: granted")
        except (PermissionError, OSError) as e:
            out.append(f"SCHED_FIFO priority {s.fifo_priority}: refused ({e.strerror or e})")
    if s.cpus:
        try:
            os.sched_setaffinity(0, set(s.cpus))
            out.append(f"CPU affinity {list(s.cpus)}: granted")
        except (PermissionError, OSError) as e:
            out.append(f"CPU affinity {list(s.cpus)}: refused ({e.strerror or e})")
    if s.lock_memory:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            out.append("mlockall: granted")
        else:
            out.append(f"mlockall: refused ({os.strerror(ctypes.get_errno())})")
    sys.setswitchinterval(s.switch_interval_us * 1e-6)
    out.append(f"GIL switch interval: {s.switch_interval_us} µs")
    for line in out:
        log.info("real-time: %s", line)
    return out


#: the modes whose torque is the controller's (the others send zero torque)
_CONTROLLER_TORQUE = frozenset({Mode.POSITION, Mode.FORCE, Mode.HOLD})
_NO_SATURATION = (False, False, False)


class LockstepClock:
    """Simulated time: no waiting; ``pump`` lets the plant answer after SYNC."""

    def __init__(self, pump: Callable[[], object] | None = None, read_timeout: float = 0.0):
        self.pump = pump
        self.read_timeout = read_timeout

    def start(self, period: float) -> None:
        pass

    def wait(self) -> tuple[float, bool, int]:
        return 0.0, False, 0

    def done(self) -> float:
        return 0.0


class RealTimeClock:
    """Absolute deadlines k·T_s after :meth:`start`; :meth:`wait` sleeps to the next one."""

    pump = None

    def __init__(self, read_timeout: float = 0.0008):
        self.read_timeout = read_timeout
        self._t0 = 0
        self._k = 0
        self._period_ns = 1_000_000
        self._woke = 0

    def start(self, period: float) -> None:
        self._period_ns = round(period * 1e9)
        self._t0 = time.monotonic_ns()
        self._k = 0

    def wait(self) -> tuple[float, bool, int]:
        """Sleep until the next deadline; return (wake-up latency [s], late, missed).

        ``late``: the deadline had passed before the wait began (the previous cycle ran
        over). ``missed``: deadlines skipped because the wait began more than a period
        after its deadline; the cycle then runs at the next future deadline."""
        self._k += 1
        period = self._period_ns
        deadline = self._t0 + self._k * period
        now = time.monotonic_ns()
        late = now > deadline
        missed = 0
        if now >= deadline + period:  # a stall: skip every deadline that has passed
            missed = (now - deadline) // period + 1
            self._k += missed
            deadline += missed * period
        if now < deadline:
            time.sleep((deadline - now) / 1e9)
        self._woke = time.monotonic_ns()
        return (self._woke - deadline) / 1e9, late, missed

    def done(self) -> float:
        """Compute time of this cycle [s] (from wake-up to now)."""
        return (time.monotonic_ns() - self._woke) / 1e9


class FaultRing:
    """Pre-allocated record of the last ``n`` cycles, written to a file on a fault. One
    row per cycle of one array (a single store per cycle); ``vec`` and ``scalar`` are
    views of its columns by name."""

    VEC = ("q", "dq", "tau_d", "q_ref", "X_ref", "tau")
    SCALAR = ("fx_ref", "force", "latency", "compute")

    def __init__(self, n: int = 500):
        self.n = n
        self.k = 0
        self.cycle = np.zeros(n, dtype=np.int64)
        self.mode = np.zeros(n, dtype="U8")
        self._rows = np.zeros((n, 3 * len(self.VEC) + len(self.SCALAR)))
        self.vec, self.scalar = column_views(self._rows, self.VEC, self.SCALAR)

    def record(
        self,
        cycle: int,
        mode: str,
        q: tuple,
        dq: tuple,
        tau_d: tuple,
        q_ref: tuple,
        X_ref: tuple,
        tau: tuple,
        fx_ref: float,
        force: float,
        latency: float,
        compute: float,
    ) -> None:
        """One cycle: the vectors in :attr:`VEC`'s order, then the scalars in :attr:`SCALAR`'s."""
        i = self.k % self.n
        self.cycle[i] = cycle
        self.mode[i] = mode
        self._rows[i] = (*q, *dq, *tau_d, *q_ref, *X_ref, *tau, fx_ref, force, latency, compute)
        self.k += 1

    def last(self, name: str):
        """The most recent value of a field."""
        i = (self.k - 1) % self.n
        return self.vec[name][i] if name in self.vec else self.scalar[name][i]

    def snapshot(self) -> dict[str, np.ndarray]:
        """Copies of the recorded cycles, oldest first (for a writer on another thread)."""
        m = min(self.k, self.n)
        order = (np.arange(m) + (self.k - m)) % self.n
        return {
            "cycle": self.cycle[order],
            "mode": self.mode[order],
            **{f: a[order] for f, a in self.vec.items()},
            **{f: a[order] for f, a in self.scalar.items()},
        }


@dataclass
class LoopStats:
    cycles: int = 0
    overruns: int = 0
    missed: int = 0  #: deadlines skipped by the clock (stalls), in all
    stalls: int = 0  #: wake-ups that skipped deadlines
    max_missed: int = 0  #: the longest stall, in deadlines
    incomplete_reads: int = 0
    max_latency_s: float = 0.0
    max_compute_s: float = 0.0
    last100_met: int = 0  #: of the last 100 cycles, how many met their deadline


class CycleResult(NamedTuple):
    """What one cycle read, computed and sent (:meth:`ControlLoop.step`'s result)."""

    cycle: int  #: cycles run so far, this one included
    reading: ArmReading
    measurement: Measurement
    command: Command  #: the controller's, before the supervisor's gate
    references: References
    tau: Vec3  #: the torque sent, after the supervisor's gate [N m]
    permille: tuple[int, int, int]  #: what the RPDO(s) carried [per mille of rated torque]
    latency: float  #: wake-up latency [s]
    compute: float  #: wake-up → RPDO sent [s]
    overrun: bool


class ControlLoop:
    def __init__(
        self,
        io: ArmIO,
        controller: Controller,
        supervisor: Supervisor,
        clock: LockstepClock | RealTimeClock,
        fault_dir: Path | None = None,
        ring: int = 500,
        fault_dumps_keep: int = 20,
        period: float | None = None,
        telemetry: TelemetrySink | None = None,
        boundary: Boundary | None = None,
    ):
        self.io, self.controller, self.supervisor, self.clock = io, controller, supervisor, clock
        #: the last ``ring`` cycles for a fault dump; None with ``ring=0`` (a scripted run: no faults)
        self.ring = FaultRing(ring) if ring else None
        self.dumps = FaultDumpWriter(fault_dir, fault_dumps_keep) if fault_dir is not None else None
        self.stats = LoopStats()
        self._met = [True] * 100  #: the last 100 cycles: deadline met
        self._met_count = 100
        self.period = supervisor.robot.sample_time if period is None else period
        #: PFC designs made by the ``tref`` command, swapped in at the next cycle boundary
        self.pending_pfc: tuple | None = None
        #: where each cycle's telemetry sample goes (None: nowhere)
        self.telemetry: TelemetrySink | None = telemetry
        #: the last cycle's reading (statusword, freshness) for the command thread
        self.last_reading: ArmReading | None = None
        #: set by the daemon: fault resets that need the bus brought up again
        self.fault_reset_slot = None
        #: called at every cycle boundary, before the supervisor's ``begin_cycle`` (the
        #: daemon: the shared-memory mailbox, :mod:`hpfc_hil.service.loop_channels`)
        self.boundary: Boundary | None = boundary

    @property
    def fault_files(self) -> list[Path]:
        """Fault dumps written so far (the writer thread appends)."""
        return self.dumps.files if self.dumps is not None else []

    def close(self) -> None:
        """Finish writing fault dumps (bounded)."""
        if self.dumps is not None:
            self.dumps.close()

    def start(self, q0: tuple[float, float, float], freeze_gc: bool = True) -> None:
        """Reset the controller to ``q0``, collect and freeze the heap (tens of ms with
        PyBullet and Zenoh loaded: before the clock starts, not inside its first period;
        ``freeze_gc=False`` for a lockstep run, which has no deadline to keep and may be one
        of many in a process), then start the clock."""
        self.controller.reset(q0)
        if freeze_gc:
            gc.collect()
            gc.freeze()
        self.io.heartbeat()
        self.clock.start(self.period)

    def restart(self) -> None:
        """After a pause (a bus recovery): read where the arm is now, reset the controller
        to that pose, restart the clock. The supervisor keeps its mode."""
        self.io.sync()
        if self.clock.pump is not None:
            self.clock.pump()
        r = self.io.read(max(self.clock.read_timeout, 0.05))
        self.last_reading = r
        self.controller.reset(r.q)
        self.io.heartbeat()
        self.clock.start(self.period)

    def run(
        self, cycles: int, on_cycle: Callable[[ControlLoop], None] | None = None, disable_gc: bool = True
    ) -> LoopStats:
        """``cycles`` cycles; garbage collection off meanwhile unless ``disable_gc=False``
        (a lockstep run of 100 000 cycles has no deadline for a collection to spoil)."""
        gc_was = gc.isenabled()
        if disable_gc:
            gc.disable()
        try:
            for _ in range(cycles):
                self.step()
                if on_cycle is not None:
                    on_cycle(self)
        finally:
            if gc_was:
                gc.enable()
        return self.stats

    def step(self) -> CycleResult:
        """One cycle: the boundary's requests, SYNC, read, control, supervise, write, then
        the accounting, the fault ring, the telemetry sample and (on a new fault) a dump."""
        latency, late, missed = self.clock.wait()
        sup, io = self.supervisor, self.io
        mode_before = sup.mode
        if self.boundary is not None:
            self.boundary(self)
        refs = sup.begin_cycle()
        designs, self.pending_pfc = self.pending_pfc, None
        if designs is not None:
            self.controller.use_designs(designs)  # type: ignore[attr-defined]  # made by the command
        too_long = self._count_missed(missed)
        io.sync()
        if self.clock.pump is not None:
            self.clock.pump()
        r = self.last_reading = io.read(self.clock.read_timeout)
        if too_long:  # the supervisor faults this cycle; start the observer from here
            self.controller.reset(r.q)
        meas = Measurement(r.q, r.force)
        cmd = self.controller.update(meas, refs)
        it = cmd.internals
        # ``late``: the previous cycle's work ran past this cycle's deadline (the lateness
        # of the scheduler itself is in ``latency``, not here)
        inp = CycleInput(
            it.q_hat,
            it.dq_hat,
            r.force,
            r.fresh,
            self._drive_fault(r),
            late,
            missed,
            cell_counter=r.cell_counter,
            cell_frozen=r.cell_frozen,
            cell_overload=r.cell_overload,
        )
        tau = sup.end_cycle(inp, cmd.tau)
        self.controller.torque_applied(tau)
        permille = io.write(tau)
        io.heartbeat_if_due(self.period)
        compute = self.clock.done()  # wake-up → RPDO sent: the cycle's work, TPDO wait included
        overrun = late or compute > self.period  # a skip (missed > 0) is always late too
        self._account(r, overrun, latency, compute)
        cycle = self.stats.cycles
        if self.ring is not None:
            self.ring.record(
                cycle, sup.mode.value, r.q, it.dq_hat, it.tau_d_hat, it.q_ref, it.X_ref, tau, refs.fx,
                r.force, latency, compute,
            )  # fmt: skip
        if self.telemetry is not None:
            self.telemetry.push(self._sample(cmd, refs, tau, latency, compute))
        if sup.mode == Mode.FAULT and mode_before != Mode.FAULT:
            log.error("fault at cycle %d: %s", cycle, sup.fault_reason)
            if self.dumps is not None and self.ring is not None:  # a copy to the writer thread
                self.dumps.submit(Snapshot(cycle, sup.fault_reason, self.ring.snapshot(), now_utc()))
        return CycleResult(cycle, r, meas, cmd, refs, tau, permille, latency, compute, overrun)

    def _count_missed(self, missed: int) -> bool:
        """Count a stall of ``missed`` skipped deadlines; whether it is long enough to fault."""
        if not missed:
            return False
        s = self.stats
        too_long = missed >= self.supervisor.limits.missed_limit
        s.missed += missed
        s.stalls += 1
        s.max_missed = max(s.max_missed, missed)
        if too_long:  # short stalls are only counted: a log line each would add to the load
            log.warning("stall: %d deadlines missed before cycle %d", missed, s.cycles + 1)
        return too_long

    def _drive_fault(self, r: ArmReading) -> tuple[bool, bool, bool]:
        """Per drive: in fault (its statusword) or an EMCY of its own this cycle."""
        sw = r.statusword
        if not r.emcy and not (sw[0] | sw[1] | sw[2]) & _FAULT_BIT:
            return _NO_DRIVE_FAULT  # the usual cycle: no EMCY, no statusword in fault
        f = tuple(
            ds.decode_statusword(w) in (ds.State.FAULT, ds.State.FAULT_REACTION_ACTIVE)
            or any(e.node_id == d.node_id and e.code != 0x0000 for e in r.emcy)  # 0: error reset
            for w, d in zip(sw, self.io.cfg.drives, strict=True)
        )
        return (f[0], f[1], f[2])

    def _account(self, r: ArmReading, overrun: bool, latency: float, compute: float) -> None:
        """The cycle in the loop's counters and the last-100 on-time count."""
        s = self.stats
        s.cycles += 1
        s.overruns += overrun
        s.incomplete_reads += not r.complete
        s.max_latency_s = max(s.max_latency_s, latency)
        s.max_compute_s = max(s.max_compute_s, compute)
        i = s.cycles % 100
        met = not overrun
        self._met_count += met - self._met[i]
        self._met[i] = met
        s.last100_met = self._met_count

    def _sample(self, cmd: Command, refs: References, tau: Vec3, latency: float, compute: float) -> bytes:
        """This cycle's telemetry sample, encoded."""
        s, it, mode = self.stats, cmd.internals, self.supervisor.mode
        return encode(
            TelemetrySample(
                s.cycles,
                (s.cycles + s.missed) * self.period,
                mode.value,
                # idle, stopped, fault send zero torque: no joint is at its limit
                it.saturated if mode in _CONTROLLER_TORQUE else _NO_SATURATION,
                it.q_hat,
                it.dq_hat,
                it.tau_d_hat,
                it.q_ref,
                it.X_hat,
                it.X_ref,
                it.force_filtered,
                refs.fx,
                tau,
                latency,
                compute,
                s.missed,
            )
        )
