"""The supervisor's faults: their kinds (:class:`FaultKind`), what each means
(:data:`FAULTS`), and the detectors :meth:`hpfc_hil.loop.supervisor.Supervisor.end_cycle`
runs every cycle.

A fault cause (:class:`Cause`) has a kind, which code decides on (the recovery, the fault reaction, the
fault campaign, the status's ``fault_kinds``), and a reason, the English sentence shown
to people (the status's ``fault`` and ``causes``, the log, the fault dump). Nothing
parses the sentences: they may be reworded freely.

Each ``detect_*`` function is pure: it looks at this cycle's measurement (and, where a
cause needs a history, at counters the supervisor keeps and updates before the call, with
the pure steps :func:`recovery_after` and :func:`overrun_tripped`) and returns a cause or
None.

:class:`FaultKind` is a :class:`~enum.StrEnum`, so a kind is equal to its value, the
string the supervisor has always used for it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

from hpfc_base.kinematics import Vec3
from hpfc_hil.config.service import SupervisorLimits


class FaultKind(StrEnum):
    """Every kind of fault cause the supervisor raises; the value is what the status's
    ``fault_kinds`` says."""

    TPDO_MISSING = "tpdo_missing"
    DRIVE_FAULT = "drive_fault"
    FORCE_NON_FINITE = "force_non_finite"
    COLLISION = "collision"
    CELL_TENSION = "cell_tension"
    CELL_STALE = "cell_stale"
    CELL_OVERLOAD = "cell_overload"
    COMMAND_PATH = "command_path"
    NON_FINITE = "non_finite"
    WORKSPACE = "workspace"
    SPEED = "speed"
    OVERRUNS = "overruns"


@dataclass(frozen=True)
class FaultSpec:
    """What a kind of fault means and how it is met."""

    kind: FaultKind
    meaning: str
    #: a bus cause: the bus must be brought up again before a fault reset
    #: (:mod:`hpfc_hil.service.recovery`)
    bus: bool = False
    #: after it the state cannot be trusted for braking: met with zero torque, whatever
    #: the configured fault reaction
    untrusted_state: bool = False


_F = FaultKind

#: every fault kind, in the order the supervisor checks for them
FAULTS: dict[FaultKind, FaultSpec] = {
    s.kind: s
    for s in (
        FaultSpec(
            _F.TPDO_MISSING, "a node's TPDO missing missing_cycles cycles", bus=True, untrusted_state=True
        ),
        FaultSpec(_F.DRIVE_FAULT, "a drive in fault (statusword or EMCY)", bus=True, untrusted_state=True),
        FaultSpec(_F.FORCE_NON_FINITE, "the load-cell force is not finite"),
        FaultSpec(_F.COLLISION, "|F| above collision_force"),
        FaultSpec(_F.CELL_TENSION, "F below -tension_force: the cell pulled, not pressed"),
        FaultSpec(_F.CELL_STALE, "the load cell frozen: its status, or its counter unchanged"),
        FaultSpec(_F.CELL_OVERLOAD, "the load cell's status: the force beyond its range"),
        FaultSpec(_F.COMMAND_PATH, "the command path to the operators lost"),
        FaultSpec(_F.NON_FINITE, "a non-finite value in the state or the torque", untrusted_state=True),
        FaultSpec(_F.WORKSPACE, "the tip outside the workspace box (or further out while recovering)"),
        FaultSpec(_F.SPEED, "a joint faster than the excitation's speed limit while exciting"),
        FaultSpec(_F.OVERRUNS, "a stall, deadline overruns in a row, or the loop not yet on time again"),
    )
}
#: fault kinds after which the bus must be brought up again before a fault reset
BUS_FAULTS: frozenset[FaultKind] = frozenset(k for k, s in FAULTS.items() if s.bus)
#: fault kinds after which the state cannot be trusted for braking
UNTRUSTED_STATE: frozenset[FaultKind] = frozenset(k for k, s in FAULTS.items() if s.untrusted_state)

_BY_VALUE: dict[str, FaultKind] = {k.value: k for k in FaultKind}


def fault_kinds_of(names: Iterable[str]) -> frozenset[FaultKind]:
    """The kinds named in a status's ``fault_kinds`` (strings once it went through JSON);
    ValueError for a name that is no kind (a status of another version)."""
    out = set()
    for n in names:
        kind = _BY_VALUE.get(n)
        if kind is None:
            raise ValueError(f"fault kind {n!r}; accepted: {', '.join(_BY_VALUE)}")
        out.add(kind)
    return frozenset(out)


class Cause(NamedTuple):
    """One fault cause seen this cycle: its kind, and the sentence shown to people."""

    kind: FaultKind
    reason: str


def _where(X: Vec3) -> str:
    return f"({X[0]:.3f}, {X[1]:.3f}, {X[2]:.3f})"


# --- the detectors, in the order end_cycle runs them ----------------------------------------
def detect_tpdo_missing(node: int, missing: int, limit: int) -> Cause | None:
    """Node ``node`` (0-2: the drives, 3: the load cell) has had no TPDO for ``missing``
    cycles in a row; a fault from ``limit`` on."""
    if missing < limit:
        return None
    name = "load cell" if node == 3 else f"drive {node + 1}"
    return Cause(_F.TPDO_MISSING, f"{name} TPDO missing {missing} cycles")


def detect_drive_fault(drive: int, faulted: bool) -> Cause | None:
    """Drive ``drive`` (0-2) says it is in fault (statusword or EMCY)."""
    return Cause(_F.DRIVE_FAULT, f"drive {drive + 1} in fault") if faulted else None


def detect_force(force: float, lim: SupervisorLimits) -> Cause | None:
    """The load-cell force: not finite, above the collision threshold, or pulling (in that
    order: one cause at most)."""
    if not math.isfinite(force):
        return Cause(_F.FORCE_NON_FINITE, "load-cell force is not finite")
    if abs(force) > lim.collision_force:
        return Cause(
            _F.COLLISION,
            f"load-cell force {force:.1f} N above the collision threshold {lim.collision_force:g} N",
        )
    if force < -lim.tension_force:
        return Cause(
            _F.CELL_TENSION,
            f"load-cell force {force:.2f} N: pulled, not pressed (limit -{lim.tension_force:g} N)",
        )
    return None


def detect_cell_stale(frozen: bool, same: int, limit: int) -> Cause | None:
    """The load cell's status says its value is not updated, or its sample counter has come
    unchanged in ``same`` fresh TPDOs in a row (a fault from ``limit`` on)."""
    if not (frozen or same >= limit):
        return None
    why = "its status: not updated" if frozen else f"counter unchanged {same} times"
    return Cause(_F.CELL_STALE, f"load cell frozen ({why})")


def detect_cell_overload(overload: bool) -> Cause | None:
    """The load cell's status says the force is beyond its range."""
    if not overload:
        return None
    return Cause(_F.CELL_OVERLOAD, "load cell overloaded (its status: beyond its range)")


def detect_command_path(lost: str) -> Cause | None:
    """The command path to the operators is down, for ``lost`` ("": it is up)."""
    return Cause(_F.COMMAND_PATH, f"command path lost: {lost}") if lost else None


def detect_non_finite(q: Vec3, dq: Vec3, tau: Vec3) -> Cause | None:
    """A value of the state or of the controller's torque that is not finite."""
    if all(math.isfinite(x) for x in (*q, *dq, *tau)):
        return None
    return Cause(_F.NON_FINITE, "a non-finite value in the state or the torque")


def _further_out(excess: Vec3, recovery: Sequence[float], margin: Vec3) -> int | None:
    """The first coordinate more than ``margin`` further out than the closest it has come
    back while recovering, or None."""
    for i, e in enumerate(excess):
        if e > recovery[i] + margin[i]:
            return i
    return None


def detect_workspace(X: Vec3, excess: Vec3, recovery: Sequence[float] | None, margin: Vec3) -> Cause | None:
    """The tip at ``X`` is ``excess`` outside the workspace box per coordinate (0 inside).
    Outside is a fault; while recovering (``recovery``: the closest per coordinate it has
    come back so far; None: not recovering) only getting more than ``margin`` further out."""
    if not any(excess):
        return None
    if recovery is None:
        return Cause(_F.WORKSPACE, f"tip at {_where(X)} outside the workspace limits")
    if _further_out(excess, recovery, margin) is None:
        return None
    return Cause(_F.WORKSPACE, f"tip at {_where(X)} moved further out of the workspace while recovering")


def recovery_after(excess: Vec3, recovery: Sequence[float] | None, margin: Vec3) -> list[float] | None:
    """The recovery's closest-so-far after this cycle: None once the tip is inside (the
    recovery ends) or when not recovering; else each coordinate brought down to this
    cycle's excess, up to the first one that got too far out (:func:`detect_workspace`)."""
    if recovery is None or not any(excess):
        return None
    stop = _further_out(excess, recovery, margin)
    upto = len(excess) if stop is None else stop
    return [min(r, e) if i < upto else r for i, (r, e) in enumerate(zip(recovery, excess, strict=True))]


def detect_speed(dq: Vec3, excited: int | None, limit: float) -> Cause | None:
    """While joint ``excited`` (1-3; None: no excitation) is excited, the first joint whose
    rate is above ``limit`` [rad/s]."""
    if excited is None:
        return None
    for i, rate in enumerate(dq):
        if abs(rate) > limit:
            return Cause(
                _F.SPEED,
                f"joint {i + 1} at {rate:.2f} rad/s while exciting joint {excited} (limit {limit:g} rad/s)",
            )
    return None


def overrun_tripped(tripped: bool, overruns: int, on_time: int, missed: int, lim: SupervisorLimits) -> bool:
    """Whether the overrun cause is present after this cycle: set by ``overrun_limit``
    overruns in a row or a stall of ``missed_limit`` deadlines, cleared only by
    ``overrun_clear_cycles`` on-time cycles in a row."""
    if overruns >= lim.overrun_limit or missed >= lim.missed_limit:
        return True
    if on_time >= lim.overrun_clear_cycles:
        return False
    return tripped


def detect_overruns(
    tripped: bool, missed: int, overruns: int, on_time: int, lim: SupervisorLimits
) -> Cause | None:
    """The overrun cause (:func:`overrun_tripped`), saying what tripped it or how many
    on-time cycles it still waits for."""
    if not tripped:
        return None
    if missed >= lim.missed_limit:
        return Cause(_F.OVERRUNS, f"{missed} deadlines missed in one stall")
    if overruns >= lim.overrun_limit:
        return Cause(_F.OVERRUNS, f"{overruns} deadline overruns in a row")
    left = lim.overrun_clear_cycles - on_time
    return Cause(_F.OVERRUNS, f"loop not yet on time again ({left} more on-time cycles needed)")
