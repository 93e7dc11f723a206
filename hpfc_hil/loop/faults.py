"""The supervisor's faults: their kinds (:class:`FaultKind`) and what each means
(:data:`FAULTS`).

A fault cause has a kind, which code decides on (the recovery, the fault reaction, the
fault campaign, the status's ``fault_kinds``), and a reason, the English sentence shown
to people (the status's ``fault`` and ``causes``, the log, the fault dump). Nothing
parses the sentences: they may be reworded freely.

:class:`FaultKind` is a :class:`~enum.StrEnum`, so a kind is equal to its value, the
string the supervisor has always used for it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from enum import StrEnum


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
