"""The fault kinds (hpfc_hil/loop/faults.py): every kind the supervisor raises is in the
table and every kind in the table is raised by some cycle, the values are the strings the
status has always carried, and what decides on a fault (the reaction, the recovery, the
status) reads the kinds, whatever the sentence says."""

from __future__ import annotations

import json
import math

import pytest

from hpfc_hil.loop.faults import BUS_FAULTS, FAULTS, UNTRUSTED_STATE, FaultKind, fault_kinds_of
from hpfc_hil.loop.supervisor import CycleInput, Excitation, Mode, Supervisor, SupervisorLimits
from hpfc_hil.paper import q0_reference

OK = (True, True, True, True)
F = FaultKind


def _sup(robot, ctrl_cfg, **limits) -> Supervisor:
    return Supervisor(robot, q0_reference(robot, ctrl_cfg.ik.elbow), SupervisorLimits(**limits))


def _cycles(s: Supervisor, n: int = 1, tau=(0.0, 0.0, 0.0), **kw) -> None:
    for _ in range(n):
        s.begin_cycle()
        s.end_cycle(CycleInput(**{"q": s.q0_ref, "dq": (0.0,) * 3, "force": 0.0, "fresh": OK, **kw}), tau)


def _excite(s: Supervisor) -> None:
    s.excitation = Excitation(2, 0.1, 0.1, 1.0, 5000, s.robot.sample_time)  # as if one were running


#: one way to raise each kind: (limits, what the cycles see, how many cycles, set up first)
SCENARIOS = {
    F.TPDO_MISSING: ({}, {"fresh": (True, False, True, True)}, 3, None),
    F.DRIVE_FAULT: ({}, {"drive_fault": (False, True, False)}, 1, None),
    F.FORCE_NON_FINITE: ({}, {"force": math.nan}, 1, None),
    F.COLLISION: ({}, {"force": 45.0}, 1, None),
    F.CELL_TENSION: ({}, {"force": -3.0}, 1, None),
    F.CELL_STALE: ({}, {"cell_frozen": True}, 1, None),
    F.CELL_OVERLOAD: ({}, {"cell_overload": True}, 1, None),
    F.COMMAND_PATH: ({}, {}, 1, lambda s: s.set_command_path_lost("the service process is gone")),
    F.NON_FINITE: ({}, {"tau": (0.0, math.nan, 0.0)}, 1, None),
    F.WORKSPACE: ({}, {"q": (0.0, 0.0, 2.0)}, 1, None),
    F.SPEED: ({}, {"dq": (0.0, 3.5, 0.0)}, 1, _excite),
    F.OVERRUNS: ({"missed_limit": 5}, {"missed": 5}, 1, None),
}


def test_the_values_are_the_strings_the_status_always_carried():
    assert [k.value for k in FaultKind] == [
        "tpdo_missing",
        "drive_fault",
        "force_non_finite",
        "collision",
        "cell_tension",
        "cell_stale",
        "cell_overload",
        "command_path",
        "non_finite",
        "workspace",
        "speed",
        "overruns",
    ]
    assert json.dumps(sorted({F.COLLISION, F.DRIVE_FAULT})) == '["collision", "drive_fault"]'


def test_the_table_has_every_kind_once_and_its_reactions():
    assert list(FAULTS) == list(FaultKind) and all(FAULTS[k].kind is k and FAULTS[k].meaning for k in FAULTS)
    assert frozenset({"tpdo_missing", "drive_fault"}) == BUS_FAULTS
    assert BUS_FAULTS | {"non_finite"} == UNTRUSTED_STATE  # a bus cause: the state is not trusted either


def test_every_kind_has_a_way_to_raise_it_here():
    assert set(SCENARIOS) == set(FaultKind)


@pytest.mark.parametrize("kind", list(FaultKind), ids=str)
def test_every_kind_the_supervisor_raises_is_in_the_table(robot, ctrl_cfg, kind):
    limits, kw, n, setup = SCENARIOS[kind]
    s = _sup(robot, ctrl_cfg, **limits)
    if setup is not None:
        setup(s)
    _cycles(s, n, **kw)
    assert s.mode == Mode.FAULT
    assert s.fault_kinds == {kind} == s.cause_kinds
    assert all(type(k) is FaultKind and k in FAULTS for k in s.fault_kinds)
    assert len(s.causes) == 1 and s.fault_reason == s.causes[0] != ""  # one sentence for people


def test_the_reaction_is_decided_by_the_kinds(robot, ctrl_cfg):
    """quick_stop configured: braked unless a kind says the state cannot be trusted."""
    for kind in FaultKind:
        limits, kw, n, setup = SCENARIOS[kind]
        s = _sup(robot, ctrl_cfg, fault_reaction="quick_stop", **limits)
        if setup is not None:
            setup(s)
        _cycles(s, n, **kw)
        assert s.reaction == ("zero torque" if kind in UNTRUSTED_STATE else "quick stop"), kind


def test_a_status_names_its_kinds_as_strings_and_they_read_back_as_kinds():
    assert fault_kinds_of(["collision", "tpdo_missing"]) == {F.COLLISION, F.TPDO_MISSING}
    assert all(type(k) is FaultKind for k in fault_kinds_of(["speed"]))
    assert fault_kinds_of([]) == frozenset()
    with pytest.raises(ValueError, match=r"^fault kind 'stall'; accepted: tpdo_missing, drive_fault, "):
        fault_kinds_of(["stall"])
