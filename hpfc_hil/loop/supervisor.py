"""The supervisor: modes, validated transitions applied at cycle boundaries, faults.

Pure logic — no I/O, no clock, no threads — so that the daemon's real-time loop, the
lockstep runner and the tests drive the same object:

* :meth:`Supervisor.submit` (command threads) validates an operator request against the
  ranges and the current mode and queues it; a refused request changes nothing and says why;
* :meth:`Supervisor.begin_cycle` (the loop) applies what is queued and returns the
  references for this cycle, an immutable snapshot;
* :meth:`Supervisor.end_cycle` checks the cycle's measurement and the controller's torque
  for faults and returns the torque to send: inside the limits, rate-limited if asked,
  finite, and zero in idle, fault and stopped.

The request queue (what a stop must never wait behind):

* ``stop`` is not queued: it raises a flag that the next cycle boundary reads first, and
  it empties the queue — STOPPED one cycle after it was accepted, whatever was waiting. A
  fault empties the queue too.
* A stop **latches** (the restart rule of stop functions, IEC 60204-1 §9.2.5.3: resetting
  a stop must not itself restart motion). From the moment it is accepted every motion
  request (:data:`~hpfc_hil.loop.requests.MOTION`: a reference, ``force_on``, ``force_off``,
  ``excite``; the loop refuses
  ``tref`` by the same flag, :attr:`Supervisor.stop_latched`) is refused with "stopped:
  send resume first", and one accepted just before it but not yet applied is dropped at its
  boundary. Only ``resume``, an operator's explicit request, clears the latch; it moves
  nothing: the arm stays at zero torque (``idle``) until a new ``position``.
* The queue is bounded (``request_queue``); a full queue refuses with "busy".
* A newer reference replaces a queued one of its kind (``position``/``joint`` are one kind,
  joint references; ``workspace`` the other), and so do ``force_on`` and ``force_off``;
  ``force_off`` cancels a queued ``force_on``, so a stale ``force_on`` can never put the
  arm back into force mode (:attr:`~hpfc_hil.loop.requests.RequestSpec.replaces`).
  ``force_on`` is refused while a reference is still queued.
* One request is applied per cycle, in order; one that is no longer valid when its
  boundary comes (the mode changed) is dropped, logged and counted (``dropped``).
* The loop side never blocks: it takes the queue's lock with a try (a command thread
  holds it for microseconds); if that fails the queue waits one cycle — the stop flag and
  the fault do not need the lock.

"Settled" (the gate of ``force_on``) restarts from zero on every new reference: joint
references settle in joint space (|q − q_ref| < ``settle_tolerance`` rad), workspace
references in the workspace (|x − x_ref|, |y − y_ref| < ``settle_tolerance`` m, |φ − φ_ref|
< ``settle_tolerance`` rad), and in both the joints slower than ``settle_velocity``.

The excitation of commissioning (``excite``, what ``hpfc identify`` sends; docs/identify.md):

* ``excite`` (joint, amplitude [rad], f_start, f_stop [Hz], duration [s]) is accepted only
  in ``position`` mode holding q0_ref, settled, with no excitation running, no stop latched,
  no fault, and the torque limits set (three finite values > 0); the amplitude, band and
  duration within :data:`EXCITE_MAX_AMPLITUDE`, :data:`EXCITE_MAX_FREQUENCY` and
  :data:`EXCITE_DURATION`; and the swept joint range inside the joint limits, with the tip
  inside the workspace box all along it.
* From its boundary on, each cycle's joint reference is q0_ref with the excited joint offset
  by :meth:`Excitation.offset` of the cycles since then (a faded linear chirp); the other
  joints are held at q0_ref by the controller. The mode stays ``position``; every check of
  :meth:`end_cycle` (workspace, torque saturation and rate limit, TPDOs, …) applies as
  always, and one more while it runs: a joint faster than :data:`EXCITE_MAX_SPEED` is a
  fault (kind ``speed``).
* It ends after ``duration`` (the reference back at q0_ref, held; ``excitations`` counts
  it), or at once on a stop, a fault, or any other request applied (a new reference).
  ``force_on`` is refused while it runs.

Modes: ``idle`` (torque off) → ``position`` (joint move to q0_ref) → ``force`` (only from
a settled position) ⇄ ``hold`` (workspace hold of the current reference); any → ``fault``
(on a detected fault) → ``idle`` by an explicit ``fault_reset`` once the cause is gone;
``stopped`` by ``stop`` (torque off; latched until ``resume``, which leads to ``idle``).

Fault reaction (``fault_reaction`` in the service config):

* ``zero_torque`` — zero torque from the cycle the fault is seen;
* ``quick_stop`` — the joints are braked to rest with τ = −D q̂̇ (saturated, D =
  ``quick_stop_damping``) until every joint is slower than ``settle_velocity`` or
  ``quick_stop_time`` has passed, then zero torque. Braking needs a state that can be
  trusted, so a fault with a bus cause (a TPDO missing, a drive in fault) or a non-finite
  state is always met with zero torque, whatever the setting.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

from hpfc_base.kinematics import PlanarArm3, UnreachableError, Vec3
from hpfc_hil.config import RobotConfig
from hpfc_hil.config.service import SupervisorLimits
from hpfc_hil.control import References, RefMode
from hpfc_hil.control.saturation import saturate
from hpfc_hil.loop.faults import (
    UNTRUSTED_STATE,
    Cause,
    FaultKind,
    detect_cell_overload,
    detect_cell_stale,
    detect_command_path,
    detect_drive_fault,
    detect_force,
    detect_non_finite,
    detect_overruns,
    detect_speed,
    detect_tpdo_missing,
    detect_workspace,
    overrun_tripped,
    recovery_after,
)
from hpfc_hil.loop.requests import (
    MOTION,
    REFERENCES,
    SUPERVISOR_KINDS,
    Request,
    RequestKind,
    spec_of,
)

log = logging.getLogger(__name__)


#: the safe range of an ``excite`` request (docs/identify.md): the largest joint-reference
#: amplitude [rad], the highest chirp frequency [Hz], the shortest and longest duration [s]
EXCITE_MAX_AMPLITUDE = 0.3
EXCITE_MAX_FREQUENCY = 3.0
EXCITE_DURATION = (1.0, 120.0)
#: while an excitation runs, a joint rate |q̂̇_i| above this is a fault (kind ``speed``) [rad/s]
EXCITE_MAX_SPEED = 3.0
#: the share of :data:`EXCITE_MAX_SPEED` a chirp's reference may ask for (the joint runs past it)
EXCITE_PEAK_SHARE = 0.8
#: the raised-cosine fade in and out of an excitation [s] (at most a quarter of its duration)
EXCITE_FADE = 0.5
#: points of the swept range checked against the joint and workspace limits
_SWEEP_POINTS = 21


@dataclass(frozen=True)
class Excitation:
    """The joint-reference excitation of one joint: a linear chirp, faded in and out,

        r(t) = A w(t) sin(2π (f₀ t + (f₁ - f₀) t² / (2 T))),   t = k T_s,  0 ≤ t < T,
        w(t) = ½ (1 - cos(π min(t, T - t) / t_f))  for min(t, T - t) < t_f, else 1,

    with t_f = min(:data:`EXCITE_FADE`, T / 4): |r| ≤ A, r and ṙ start and end at 0."""

    joint: int  #: 1, 2 or 3
    amplitude: float  #: A [rad]
    f_start: float  #: f₀ [Hz]
    f_stop: float  #: f₁ [Hz]
    cycles: int  #: T / T_s
    Ts: float  #: [s]

    def offset(self, k: int) -> float:
        """r at cycle k of the excitation (0 outside 0 ≤ k < cycles) [rad]."""
        if not 0 <= k < self.cycles:
            return 0.0
        T, t = self.cycles * self.Ts, k * self.Ts
        fade = min(EXCITE_FADE, T / 4)
        edge = min(t, T - t)
        w = 0.5 * (1.0 - math.cos(math.pi * edge / fade)) if edge < fade else 1.0
        phase = 2.0 * math.pi * (self.f_start * t + (self.f_stop - self.f_start) * t * t / (2.0 * T))
        return self.amplitude * w * math.sin(phase)


class Mode(StrEnum):
    IDLE = "idle"
    POSITION = "position"
    FORCE = "force"
    HOLD = "hold"
    FAULT = "fault"
    STOPPED = "stopped"


@dataclass(frozen=True)
class Verdict:
    ok: bool
    error: str = ""


class CycleInput(NamedTuple):
    """What the loop measured this cycle, in SI units (from ``ArmReading`` and the IDOB).
    Immutable; a NamedTuple rather than a frozen dataclass because the loop makes one
    every cycle (0.5 µs against 1.5 µs here)."""

    q: Vec3
    dq: Vec3
    force: float
    fresh: tuple[bool, bool, bool, bool]
    drive_fault: tuple[bool, bool, bool] = (False, False, False)  #: statusword fault or EMCY
    overrun: bool = False  #: this cycle started late or its work ran past the period
    missed: int = 0  #: deadlines the clock skipped before this cycle (a stall)
    #: the load cell's sample counter (0x2001); None: no counter (a plant without the bus)
    cell_counter: int | None = None
    cell_frozen: bool = False  #: the cell's status says its value is not updated
    cell_overload: bool = False  #: the cell's status says the force is beyond its range


@dataclass
class _Watch:
    missing: list[int] = field(default_factory=lambda: [0, 0, 0, 0])
    overruns: int = 0
    on_time: int = 0  #: cycles in a row with no overrun and no missed deadline
    overrun_tripped: bool = False  #: an overrun cause is present until on_time reaches the clear count
    settled: int = 0
    cell_counter: int | None = None  #: the counter of the last fresh load-cell TPDO
    cell_same: int = 0  #: fresh load-cell TPDOs in a row with that counter unchanged


#: Recovery after a workspace fault (see :meth:`Supervisor.recovering`): how much further out
#: than the closest it has come back the tip may get before it faults again [m, m, rad].
RECOVERY_MARGIN: Vec3 = (0.005, 0.005, 0.05)


def _named_values(kind: str, v: tuple[float, ...]) -> str:
    """The request's values that are not finite, by name: ``fx = inf``, ``q2 = nan``."""
    spec = spec_of(kind)
    names = spec.value_names if spec is not None else ()
    if len(names) != len(v):
        names = tuple(f"value {i + 1}" for i in range(len(v)))
    return ", ".join(f"{n} = {x:g}" for n, x in zip(names, v, strict=True) if not math.isfinite(x))


class Supervisor:
    def __init__(self, robot: RobotConfig, q0_ref: Vec3, limits: SupervisorLimits | None = None):
        self.robot = robot
        self.limits = limits or SupervisorLimits()
        self.arm = PlanarArm3.from_lengths(robot.links.lengths)
        self.q0_ref = q0_ref
        self.mode = Mode.IDLE
        self.refs = References(RefMode.JOINT, q=q0_ref)
        self.fault_reason = ""
        self.causes: list[str] = []  #: fault causes seen in the last cycle
        self.cause_kinds: frozenset[FaultKind] = frozenset()  #: their kinds
        self.fault_kinds: frozenset[FaultKind] = frozenset()  #: the kinds that caused the present fault
        self.reaction = ""  #: "zero torque" or "quick stop": how the present fault was met
        self._brake_cycles = 0  # pragma: no mutate (equivalent: only read in fault, and _fault sets it)
        self.braked = False  #: this cycle's torque came from the quick stop
        self._queue: deque[Request] = deque()
        self._lock = threading.Lock()  #: guards _queue; the loop only ever tries it
        self._stop_flag = False  #: a stop accepted, for the next cycle boundary (no lock)
        #: a stop was accepted and no resume since: every motion request is refused
        self.stop_latched = False
        self.stops = 0  #: stops accepted (a counter: what a request sent before one compares with)
        #: why the command path to the operators is down ("": it is up); a fault cause
        self._command_path_lost = ""
        self._flush = False  #: the loop wants the queue emptied (a fault) when it gets the lock
        self.dropped = 0  #: accepted requests dropped at their boundary (no longer valid)
        self._watch = _Watch()
        self._last_tau: Vec3 = (0.0, 0.0, 0.0)
        self._excess: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: of the tip, last cycle
        self._at_rest = True  #: every |q̂̇_i| below settle_velocity in the last cycle
        #: while recovering from a workspace fault: how far outside the box the tip has been at
        #: the least, per coordinate (None: not recovering)
        self._recovery: list[float] | None = None
        self.cycle = 0
        #: the excitation running (None: none); see :class:`Excitation`
        self.excitation: Excitation | None = None
        self._excite_k = 0  #: cycles of it applied so far
        self.excitations = 0  #: excitations that ran to their end

    # --- requests -------------------------------------------------------------------------
    def submit(self, req: Request) -> Verdict:
        """Validate ``req`` now; if accepted, it takes effect at the next cycle boundary.

        Called from command threads (any number); never from the loop."""
        kind = req.kind
        if kind == RequestKind.STOP:
            self.stop_latched = True  # before the flag: a request validated after this is refused
            self.stops += 1
            self._stop_flag = True  # read first at the next boundary, lock or no lock
            with self._lock:
                self._queue.clear()
            return Verdict(True)
        with self._lock:
            if self._flush:  # a fault the loop has not flushed for yet: what was queued before it
                self._queue.clear()  # goes now, so that this request (after it) is not lost
                self._flush = False
            err = self._validate(req) or self._queue_error(kind)
            if err:
                return Verdict(False, err)
            q = self._queue
            spec = spec_of(kind)  # a kind: _validate refuses any other
            cancel = spec.replaces if spec is not None else frozenset()
            if cancel:  # its family: a newer request replaces those queued
                kept = [r for r in q if r.kind not in cancel]
                if len(kept) != len(q):
                    q.clear()
                    q.extend(kept)
            if len(q) >= self.limits.request_queue:
                n = self.limits.request_queue
                return Verdict(
                    False, f"{kind}: busy: {n} requests are waiting for a cycle boundary; try again"
                )
            q.append(req)
            return Verdict(True)

    def _queue_error(self, kind: RequestKind | str) -> str:
        """Why a valid request of ``kind`` may not join the queue as it is now ("": it may).
        Called with the lock held."""
        if kind == RequestKind.EXCITE and any(r.kind == RequestKind.EXCITE for r in self._queue):
            return "excite: another excitation is queued; one at a time"
        if kind == RequestKind.FORCE_ON and any(r.kind in REFERENCES for r in self._queue):
            return "force_on: a new reference is still queued; force control starts from a settled position"
        return ""

    @property
    def queued(self) -> int:
        return len(self._queue)

    @property
    def settled(self) -> bool:
        """The arm has stayed at its reference (``settle_tolerance``) and slow
        (``settle_velocity``) for ``settle_cycles`` cycles: the gate of ``force_on`` and
        ``excite``."""
        return self._watch.settled >= self.limits.settle_cycles

    @property
    def exciting(self) -> bool:
        return self.excitation is not None

    def torque_limits_error(self) -> str:
        """Why the torque limits the gate of :meth:`end_cycle` saturates at cannot be
        trusted ("": three finite values > 0 N m)."""
        tl = tuple(self.robot.torque_limits)
        if len(tl) != 3 or not all(math.isfinite(x) and x > 0 for x in tl):
            got = ", ".join(f"{x:g}" for x in tl) or "none"
            return f"torque limits unset (robot torque_limits = [{got}]); accepted: three values > 0 N m"
        return ""

    def _validate(self, req: Request) -> str:
        """Why ``req`` may not be applied now ("": it may): its values, then the stop latch
        and a fault, then the checks of its kind."""
        v, kind, mode = req.values, req.kind, self.mode
        if any(not math.isfinite(x) for x in v):
            return f"{kind}: {_named_values(kind, v)} is not finite; accepted: finite numbers"
        if kind == RequestKind.FAULT_RESET:
            return self._fault_reset_error()
        if kind == RequestKind.RESUME:
            return self._resume_error()
        if kind in MOTION and self.stop_latched:
            return f"{kind}: stopped: send resume first"
        if mode == Mode.FAULT:
            return f"{kind}: the supervisor is in fault ({self.fault_reason}); send fault_reset first"
        if kind == RequestKind.POSITION:
            return "" if not v else "position: takes no values"
        if kind == RequestKind.JOINT:
            return self._joint_error(v)
        if kind == RequestKind.WORKSPACE:
            return self._workspace_request_error(v)
        if kind == RequestKind.EXCITE:
            return self._excite_error(v)
        if kind == RequestKind.FORCE_ON:
            return self._force_on_error(v)
        if kind == RequestKind.FORCE_OFF:
            return "" if mode == Mode.FORCE else f"force_off: mode is {mode.value}, not force"
        return f"unknown request {str(kind)!r}; accepted: {', '.join(SUPERVISOR_KINDS)}"

    def _fault_reset_error(self) -> str:
        mode = self.mode
        if mode != Mode.FAULT:
            return f"fault_reset: mode is {mode.value}, not fault"
        if self.causes and not self._recoverable():
            return f"fault_reset: the cause is still present ({'; '.join(self.causes)})"
        if self.braking:
            return "fault_reset: the quick stop is still braking the arm; wait until it is at rest"
        return ""

    def _resume_error(self) -> str:
        if not self.stop_latched:
            return "resume: no stop to resume from (resume clears a stop)"
        if self.mode == Mode.FAULT:
            return f"resume: the supervisor is in fault ({self.fault_reason}); send fault_reset first"
        if self._stop_flag:
            return "resume: a stop is being applied at this cycle boundary; try again"
        return ""

    def _joint_error(self, v: tuple[float, ...]) -> str:
        mode = self.mode
        if len(v) != 3:
            return f"joint: {len(v)} values; accepted: 3 joint angles [rad]"
        jl = self.robot.joint_limits
        for i, x in enumerate(v):
            if not jl.lower[i] <= x <= jl.upper[i]:
                return f"joint: q{i + 1} = {x:g}; accepted: [{jl.lower[i]:g}, {jl.upper[i]:g}] rad"
        outside = self._outside_limits(self.arm.fk((v[0], v[1], v[2])))
        if outside:  # the arm would fault on its own at the end of the move
            return f"joint: the tip would leave the workspace limits there ({outside})"
        return "" if mode in (Mode.POSITION, Mode.HOLD, Mode.IDLE) else f"joint: not in {mode.value} mode"

    def _workspace_request_error(self, v: tuple[float, ...]) -> str:
        mode = self.mode
        if len(v) != 3:
            return f"workspace: {len(v)} values; accepted: x, y [m], phi [rad]"
        err = self._workspace_error(v)  # type: ignore[arg-type]
        if err:
            return f"workspace: {err}"
        if mode not in (Mode.POSITION, Mode.HOLD, Mode.FORCE):
            return f"workspace: not in {mode.value} mode"
        return ""

    def _force_on_error(self, v: tuple[float, ...]) -> str:
        mode = self.mode
        if self.excitation is not None:
            return "force_on: an excitation is running; wait for it to end"
        if len(v) != 1 or not 0.0 < v[0] <= self.limits.max_force_reference:
            hi = self.limits.max_force_reference
            got = ", ".join(f"{x:g}" for x in v) or "nothing"
            return f"force_on: fx = {got}; accepted: one value in (0, {hi:g}] N"
        if mode == Mode.FORCE:
            return ""
        if mode not in (Mode.POSITION, Mode.HOLD):
            return f"force_on: mode is {mode.value}; force control starts from a settled position"
        if self._watch.settled < self.limits.settle_cycles:
            return "force_on: the position has not settled yet; wait and try again"
        return ""

    def _excite_error(self, v: tuple[float, ...]) -> str:
        """The checks of an ``excite`` request (module text), "" if it may run."""
        err = self.excite_range_error(v)
        if err:
            return err
        if self.excitation is not None:
            return f"excite: an excitation of joint {self.excitation.joint} is running; wait for it to end"
        mode, q0 = self.mode, self.q0_ref
        if mode != Mode.POSITION or tuple(self.refs.q) != tuple(q0) or self.refs.mode != RefMode.JOINT:
            held = "holding another reference" if mode == Mode.POSITION else f"mode is {mode.value}"
            return f"excite: {held}; an excitation starts from q0_ref held (send position first)"
        if not self.settled:
            return "excite: the position has not settled yet; wait and try again"
        return ""

    def excite_range_error(self, v: tuple[float, ...]) -> str:
        """The checks of an ``excite`` request that do not depend on the mode: the values in
        the safe range, the torque limits set, the swept range inside the joint limits and
        the workspace box ("": all pass). ``hpfc identify`` asks before anything moves."""
        if any(not math.isfinite(x) for x in v):
            return f"excite: {_named_values('excite', v)} is not finite; accepted: finite numbers"
        if len(v) != 5:
            return (
                f"excite: {len(v)} values; accepted: joint (1-3), amplitude [rad], f_start, f_stop [Hz], "
                "duration [s]"
            )
        joint, amp, f0, f1, duration = v
        if joint not in (1, 2, 3):
            return f"excite: joint = {joint:g}; accepted: 1, 2 or 3"
        if not 0.0 < amp <= EXCITE_MAX_AMPLITUDE:
            return f"excite: amplitude = {amp:g} rad; accepted: (0, {EXCITE_MAX_AMPLITUDE:g}] rad"
        if not 0.0 < f0 < f1 <= EXCITE_MAX_FREQUENCY:
            return (
                f"excite: band = [{f0:g}, {f1:g}] Hz; accepted: 0 < f_start < f_stop <= "
                f"{EXCITE_MAX_FREQUENCY:g} Hz"
            )
        lo, hi = EXCITE_DURATION
        if not lo <= duration <= hi:
            return f"excite: duration = {duration:g} s; accepted: [{lo:g}, {hi:g}] s"
        # the chirp's reference speed peaks near 2π A f_stop: a request it would take past
        # the speed limit is refused here, not faulted halfway through the sweep
        peak = 2.0 * math.pi * amp * f1
        if peak > EXCITE_PEAK_SHARE * EXCITE_MAX_SPEED:
            return (
                f"excite: 2π × amplitude × f_stop = {peak:.3g} rad/s; accepted: at most "
                f"{EXCITE_PEAK_SHARE * EXCITE_MAX_SPEED:g} rad/s ({EXCITE_PEAK_SHARE:g} × the "
                f"{EXCITE_MAX_SPEED:g} rad/s speed limit): a smaller amplitude or f_stop"
            )
        err = self.torque_limits_error()
        if err:
            return f"excite: {err}"
        j = int(joint) - 1
        jl = self.robot.joint_limits
        q0 = self.q0_ref
        if not (jl.lower[j] <= q0[j] - amp and q0[j] + amp <= jl.upper[j]):
            return (
                f"excite: q{j + 1} would sweep [{q0[j] - amp:g}, {q0[j] + amp:g}] rad; accepted: inside "
                f"[{jl.lower[j]:g}, {jl.upper[j]:g}] rad"
            )
        for n in range(_SWEEP_POINTS):
            q = list(q0)
            q[j] += amp * (2.0 * n / (_SWEEP_POINTS - 1) - 1.0)
            outside = self._outside_limits(self.arm.fk((q[0], q[1], q[2])))
            if outside:
                at = f"q{j + 1} = {q[j]:g} rad"
                return f"excite: the tip would leave the workspace limits at {at} ({outside})"
        return ""

    def _outside_limits(self, X: Vec3) -> str:
        """Which coordinate of X leaves the workspace box and the box's range, or ""."""
        wl = self.robot.workspace_limits
        for name, val, (lo, hi) in (("x", X[0], wl.x), ("y", X[1], wl.y), ("phi", X[2], wl.phi)):
            if not lo <= val <= hi:
                return f"{name} = {val:g}; accepted: [{lo:g}, {hi:g}]"
        return ""

    def _excess_of(self, X: Vec3) -> tuple[float, float, float]:
        """How far each coordinate of X lies outside the workspace box (0 inside)."""
        wl = self.robot.workspace_limits
        return tuple(  # type: ignore[return-value]
            max(lo - v, v - hi, 0.0) for v, (lo, hi) in zip(X, (wl.x, wl.y, wl.phi), strict=True)
        )

    def _recoverable(self) -> bool:
        """A fault whose only present cause is the tip outside the workspace box, with the arm
        at rest: a reset may start a recovery (the arm coasted out at zero torque and
        nothing else could bring it back)."""
        return self.cause_kinds == {FaultKind.WORKSPACE} and self._at_rest

    @property
    def recovering(self) -> bool:
        """Reset out of a workspace fault and not yet back inside the box. Meanwhile the
        workspace check only faults when the tip gets more than ``RECOVERY_MARGIN`` further
        out than the closest it has come back (so it can only move back in); every other
        check is as always, and only ``position``/``joint`` references, whose targets lie
        inside the box, can move it. Ends when the tip is inside the box."""
        return self._recovery is not None

    def _workspace_error(self, X: Vec3) -> str:
        err = self._outside_limits(X)
        if err:
            return err
        try:
            self.arm.ik_closed_form(X)
        except UnreachableError as e:
            return str(e)
        return ""

    def set_command_path_lost(self, reason: str) -> None:
        """The loop's side of a command path that is down (the service process could not be
        started again): while ``reason`` is not empty it is a fault cause of kind
        ``command_path``, met with the configured fault reaction like any other; ``""``
        clears the cause (an operator's ``fault_reset`` then clears the fault). Called on
        the loop thread between cycles."""
        self._command_path_lost = reason

    # --- the cycle ------------------------------------------------------------------------
    def begin_cycle(self) -> References:
        """A stop first (the queue emptied); else at most one queued request, re-validated
        against the state now. Returns this cycle's references. Never blocks."""
        self.cycle += 1
        if self._stop_flag:
            self._stop_flag = False
            self._apply(Request(RequestKind.STOP))  # the queue was emptied when the stop was accepted
        if (self._queue or self._flush) and self._lock.acquire(blocking=False):
            try:
                if self._flush:
                    self._queue.clear()
                    self._flush = False
                elif self._queue:
                    req = self._queue.popleft()
                    err = self._validate(req)
                    if err:
                        self.dropped += 1
                        log.warning("request %s dropped at cycle %d: %s", req.kind, self.cycle, err)
                    else:
                        self._apply(req)
            finally:
                self._lock.release()
        ex = self.excitation
        if ex is not None:
            k = self._excite_k
            if k >= ex.cycles:  # done: q0_ref held again, to settle anew
                self.excitation = None
                self.excitations += 1
                self.refs = References(RefMode.JOINT, q=self.q0_ref)
                self._watch.settled = 0
            else:
                q = list(self.q0_ref)
                q[ex.joint - 1] += ex.offset(k)
                self.refs = References(RefMode.JOINT, q=(q[0], q[1], q[2]))
                self._excite_k = k + 1
        return self.refs

    def _apply(self, req: Request) -> None:
        """Apply a validated request: the mode and the references it sets."""
        v, kind = req.values, req.kind
        if kind == RequestKind.EXCITE:  # validated: holding q0_ref, settled, in the safe range
            self.excitation = Excitation(
                int(v[0]), v[1], v[2], v[3], round(v[4] / self.robot.sample_time), self.robot.sample_time
            )
            self._excite_k = 0
            self._watch.settled = 0
            return
        if self.excitation is not None:  # any other request ends it at once
            ex = self.excitation
            log.info("excitation of joint %d ended at cycle %d by %s", ex.joint, self.cycle, kind)
            self.excitation = None
        if kind == RequestKind.POSITION:
            self.mode, self.refs = Mode.POSITION, References(RefMode.JOINT, q=self.q0_ref)
            self._watch.settled = 0
        elif kind == RequestKind.JOINT:
            self.mode, self.refs = Mode.POSITION, References(RefMode.JOINT, q=(v[0], v[1], v[2]))
            self._watch.settled = 0
        elif kind == RequestKind.WORKSPACE:
            X = (v[0], v[1], v[2])
            if self.mode == Mode.FORCE:
                self.refs = References(RefMode.FORCE, X=X, fx=self.refs.fx)
            else:
                self.mode, self.refs = Mode.HOLD, References(RefMode.WORKSPACE, X=X)
            self._watch.settled = 0
        elif kind == RequestKind.FORCE_ON:
            X = self.refs.X if self.refs.mode != RefMode.JOINT else self.arm.fk(self.refs.q)
            self.mode, self.refs = Mode.FORCE, References(RefMode.FORCE, X=X, fx=v[0])
        elif kind == RequestKind.FORCE_OFF:
            self.mode, self.refs = Mode.HOLD, References(RefMode.WORKSPACE, X=self.refs.X)
            self._watch.settled = 0
        elif kind == RequestKind.STOP:
            self.stop_latched = True  # again: a resume applied since it was accepted must not undo it
            if self.mode != Mode.FAULT:  # a fault stays until reset
                self.mode = Mode.STOPPED
        elif kind == RequestKind.RESUME:  # validated: latched, not in fault; nothing moves
            self.stop_latched = False
            self.mode = Mode.IDLE
        elif kind == RequestKind.FAULT_RESET:  # validated: the cause is gone, or a recoverable one
            self.mode, self.fault_reason, self.fault_kinds, self.reaction = Mode.IDLE, "", frozenset(), ""
            if self.cause_kinds == {FaultKind.WORKSPACE}:
                self._recovery = list(self._excess)

    def _fault(self, reason: str, kinds: frozenset[FaultKind]) -> None:
        self.excitation = None  # a fault ends an excitation at once
        if self.mode != Mode.FAULT:
            self.mode, self.fault_reason, self.fault_kinds = Mode.FAULT, reason, kinds
            self._flush = True  # emptied at the next boundary (the loop never waits for the lock)
            brake = self.limits.fault_reaction == "quick_stop" and not kinds & UNTRUSTED_STATE
            self.reaction = "quick stop" if brake else "zero torque"
            self._brake_cycles = round(self.limits.quick_stop_time / self.robot.sample_time) if brake else 0

    def end_cycle(self, inp: CycleInput, tau: Vec3) -> Vec3:
        """Check this cycle for faults and return the torque to send: the causes of this
        cycle (:meth:`_causes`) fault the supervisor, "settled" is tracked, and the torque
        gate (:meth:`_gate`) decides what goes to the drives."""
        causes, X = self._causes(inp, tau)
        if causes:
            reasons = [c.reason for c in causes]
            kinds = frozenset(c.kind for c in causes)
            self.causes, self.cause_kinds = reasons, kinds
            if self.mode == Mode.FAULT and kinds & UNTRUSTED_STATE:
                self._brake_cycles = 0  # a quick stop in progress ends once the state is not trusted
            self._fault("; ".join(reasons), kinds)
        else:
            self.causes, self.cause_kinds = [], frozenset()
        self._track_settled(inp, X)
        return self._gate(inp.dq, tau)

    def _causes(self, inp: CycleInput, tau: Vec3) -> tuple[list[Cause], Vec3 | None]:
        """This cycle's fault causes, in the order they are checked (the detectors of
        :mod:`hpfc_hil.loop.faults`), and the tip's pose (None: the state is not finite).
        Updates the counters the detectors read: the TPDOs missing in a row, the load
        cell's counter, the recovery's closest, the overrun watch."""
        lim, w = self.limits, self._watch
        found: list[Cause | None] = []
        for i in range(4):
            w.missing[i] = 0 if inp.fresh[i] else w.missing[i] + 1
            found.append(detect_tpdo_missing(i, w.missing[i], lim.missing_cycles))
        for i in range(3):
            found.append(detect_drive_fault(i, inp.drive_fault[i]))
        found.append(detect_force(inp.force, lim))
        if inp.fresh[3] and inp.cell_counter is not None:
            w.cell_same = w.cell_same + 1 if inp.cell_counter == w.cell_counter else 0
            w.cell_counter = inp.cell_counter
        found.append(detect_cell_stale(inp.cell_frozen, w.cell_same, lim.cell_stale_cycles))
        found.append(detect_cell_overload(inp.cell_overload))
        found.append(detect_command_path(self._command_path_lost))
        X = None  # pragma: no mutate (equivalent: read only in hold, where a finite state has set it)
        bad = detect_non_finite(inp.q, inp.dq, tau)
        if bad is not None:
            found.append(bad)
        else:
            X = self.arm.fk(inp.q)
            excess = self._excess = self._excess_of(X)
            found.append(detect_workspace(X, excess, self._recovery, RECOVERY_MARGIN))
            # inside, a recovery ends: the normal check from now on
            self._recovery = recovery_after(excess, self._recovery, RECOVERY_MARGIN)
        ex = self.excitation
        found.append(detect_speed(inp.dq, ex.joint if ex is not None else None, EXCITE_MAX_SPEED))
        w.overruns = w.overruns + 1 if inp.overrun else 0
        w.on_time = 0 if inp.overrun or inp.missed else w.on_time + 1
        w.overrun_tripped = overrun_tripped(w.overrun_tripped, w.overruns, w.on_time, inp.missed, lim)
        found.append(detect_overruns(w.overrun_tripped, inp.missed, w.overruns, w.on_time, lim))
        return [c for c in found if c is not None], X

    def _track_settled(self, inp: CycleInput, X: Vec3 | None) -> None:
        """Count the cycles the arm has stayed at its reference and slow: "settled" gates
        force_on in position and hold only, and entering either restarts it."""
        lim, w = self.limits, self._watch
        if self.excitation is not None:
            near = False  # a moving reference: settled only once it is held again
        elif self.mode == Mode.POSITION:  # position mode always follows a joint reference
            near = all(abs(inp.q[i] - self.refs.q[i]) < lim.settle_tolerance for i in range(3))
        elif self.mode == Mode.HOLD:
            ref = self.refs.X
            near = X is not None and all(abs(X[i] - ref[i]) < lim.settle_tolerance for i in range(3))
        else:
            near = False  # pragma: no mutate (equivalent: settled is not read outside position/hold)
        slow = all(abs(x) < lim.settle_velocity for x in inp.dq)
        self._at_rest = slow
        w.settled = w.settled + 1 if near and slow else 0

    def _gate(self, dq: Vec3, tau: Vec3) -> Vec3:
        """The torque gate: the quick stop while it brakes; zero in idle, fault and stopped;
        else the controller's torque inside the limits, rate-limited if asked."""
        lim = self.limits
        self.braked = self.mode == Mode.FAULT and self._brake_cycles > 0
        if self.braked:
            out = self._quick_stop(dq)
        elif self.mode in (Mode.IDLE, Mode.FAULT, Mode.STOPPED):
            out = (0.0, 0.0, 0.0)
        else:
            out, _ = saturate(tau, self.robot.torque_limits)  # type: ignore[arg-type]
            if lim.torque_rate_limit > 0:
                r = lim.torque_rate_limit
                out = tuple(  # type: ignore[assignment]
                    self._last_tau[i] + max(-r, min(r, out[i] - self._last_tau[i])) for i in range(3)
                )
        self._last_tau = out
        return out

    def _quick_stop(self, dq: Vec3) -> Vec3:
        """One cycle of the quick stop: τ = −D q̂̇ inside the limits, until at rest."""
        if all(abs(x) < self.limits.settle_velocity for x in dq):
            self._brake_cycles = 0
            self.braked = False
            return (0.0, 0.0, 0.0)
        self._brake_cycles -= 1
        d = self.limits.quick_stop_damping
        out, _ = saturate((-d[0] * dq[0], -d[1] * dq[1], -d[2] * dq[2]), self.robot.torque_limits)
        return out  # type: ignore[return-value]

    @property
    def braking(self) -> bool:
        """A quick stop is in progress: the next cycle brakes too (``braked``: this one did)."""
        return self.mode == Mode.FAULT and self._brake_cycles > 0
