"""The fault kinds (hpfc_hil/loop/faults.py): every kind the supervisor raises is in the
table and every kind in the table is raised by some cycle, the values are the strings the
status has always carried, and what decides on a fault (the reaction, the recovery, the
status) reads the kinds, whatever the sentence says."""

from __future__ import annotations

import json
import math

import pytest

from hpfc_hil.loop.faults import (
    BUS_FAULTS,
    FAULTS,
    UNTRUSTED_STATE,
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
    fault_kinds_of,
    overrun_tripped,
    recovery_after,
)
from hpfc_hil.loop.supervisor import (
    RECOVERY_MARGIN,
    CycleInput,
    Excitation,
    Mode,
    Supervisor,
    SupervisorLimits,
)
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


# --- the detectors, one by one ----------------------------------------------------------------
LIM = SupervisorLimits()  # missing 3, collision 30 N, tension 1 N, cell stale 3, missed 5, ...
MARGIN = RECOVERY_MARGIN  # 5 mm, 5 mm, 0.05 rad


def test_each_detector_says_nothing_on_a_good_cycle():
    zero = (0.0, 0.0, 0.0)
    assert detect_tpdo_missing(0, LIM.missing_cycles - 1, LIM.missing_cycles) is None
    assert detect_drive_fault(1, False) is None
    assert detect_force(LIM.collision_force, LIM) is None and detect_force(-LIM.tension_force, LIM) is None
    assert detect_cell_stale(False, LIM.cell_stale_cycles - 1, LIM.cell_stale_cycles) is None
    assert detect_cell_overload(False) is None
    assert detect_command_path("") is None
    assert detect_non_finite(zero, zero, zero) is None
    assert detect_workspace((0.45, 0.0, 0.0), zero, None, MARGIN) is None
    assert detect_speed((9.0, 9.0, 9.0), None, 3.0) is None  # no excitation: no speed limit
    assert detect_speed((3.0, -3.0, 0.0), 2, 3.0) is None  # at the limit
    assert detect_overruns(False, 100, 100, 0, LIM) is None  # not tripped: nothing


@pytest.mark.parametrize(
    ("cause", "kind", "fragment"),
    [
        (detect_tpdo_missing(3, 3, 3), F.TPDO_MISSING, "load cell"),
        (detect_tpdo_missing(1, 4, 3), F.TPDO_MISSING, "drive 2"),
        (detect_drive_fault(2, True), F.DRIVE_FAULT, "drive 3"),
        (detect_force(math.inf, LIM), F.FORCE_NON_FINITE, "not finite"),
        (detect_force(-45.0, LIM), F.COLLISION, "-45.0 N"),  # |F|: beyond the collision force first
        (detect_force(-1.5, LIM), F.CELL_TENSION, "-1.50 N"),
        (detect_cell_stale(True, 0, 3), F.CELL_STALE, "its status"),
        (detect_cell_stale(False, 3, 3), F.CELL_STALE, "3 times"),
        (detect_cell_overload(True), F.CELL_OVERLOAD, "overloaded"),
        (detect_command_path("gone"), F.COMMAND_PATH, "gone"),
        (detect_non_finite((0.0,) * 3, (0.0, math.nan, 0.0), (0.0,) * 3), F.NON_FINITE, "non-finite"),
        (detect_speed((0.0, -3.5, 4.0), 1, 3.0), F.SPEED, "joint 2 at -3.50 rad/s"),  # the first one
        (detect_overruns(True, 5, 0, 0, LIM), F.OVERRUNS, "5 deadlines missed"),
        (detect_overruns(True, 0, LIM.overrun_limit, 0, LIM), F.OVERRUNS, "overruns in a row"),
        (detect_overruns(True, 0, 0, 10, LIM), F.OVERRUNS, "more on-time cycles"),
    ],
)
def test_each_detector_names_its_kind(cause, kind, fragment):
    assert cause is not None and cause.kind is kind and fragment in cause.reason


def test_the_workspace_detector_and_the_recovery_bound():
    X, out = (0.1, 0.41, 1.2), (0.0, 0.01, 0.0)
    first = detect_workspace(X, out, None, MARGIN)
    assert first is not None and first.kind is F.WORKSPACE and "outside" in first.reason
    assert recovery_after(out, None, MARGIN) is None  # not recovering: stays so
    # recovering from 10 mm out: up to the margin further is no fault, beyond it is
    assert detect_workspace(X, (0.0, 0.0149, 0.0), [0.0, 0.01, 0.0], MARGIN) is None
    c = detect_workspace(X, (0.0, 0.0151, 0.0), [0.0, 0.01, 0.0], MARGIN)
    assert c is not None and c.kind is F.WORKSPACE and "while recovering" in c.reason
    # the closest so far comes down coordinate by coordinate, up to one that got too far out
    assert recovery_after((0.0, 0.008, 0.0), [0.0, 0.01, 0.0], MARGIN) == [0.0, 0.008, 0.0]
    assert recovery_after((0.001, 0.02, 0.0), [0.002, 0.01, 0.3], MARGIN) == [0.001, 0.01, 0.3]
    assert recovery_after((0.0, 0.0, 0.0), [0.0, 0.01, 0.0], MARGIN) is None  # inside: it ends


def test_the_overrun_cause_trips_and_clears_as_configured():
    lim = SupervisorLimits(overrun_limit=2, missed_limit=3, overrun_clear_cycles=4)
    assert overrun_tripped(False, 2, 0, 0, lim) and overrun_tripped(False, 0, 0, 3, lim)
    assert not overrun_tripped(False, 1, 0, 2, lim)
    assert overrun_tripped(True, 0, 3, 0, lim)  # not yet on time long enough
    assert not overrun_tripped(True, 0, 4, 0, lim)
