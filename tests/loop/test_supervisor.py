"""The supervisor's modes, validation and faults (pure logic, no loop)."""

from __future__ import annotations

import math
import threading

import pytest

from hpfc_hil.control import RefMode
from hpfc_hil.loop.faults import FaultKind
from hpfc_hil.loop.supervisor import CycleInput, Mode, Request, Supervisor, SupervisorLimits
from hpfc_hil.paper import q0_reference

OK = (True, True, True, True)


@pytest.fixture
def sup(robot, ctrl_cfg):
    return Supervisor(robot, q0_reference(robot, ctrl_cfg.ik.elbow), SupervisorLimits(settle_cycles=5))


def at_rest(s: Supervisor, **kw) -> CycleInput:
    return CycleInput(**{"q": s.q0_ref, "dq": (0.0, 0.0, 0.0), "force": 0.0, "fresh": OK, **kw})


def run(s: Supervisor, n: int, tau=(1.0, -1.0, 0.5), **kw):
    out = None
    for _ in range(n):
        s.begin_cycle()
        out = s.end_cycle(at_rest(s, **kw), tau)
    return out


def test_starts_idle_with_torque_off(sup):
    assert sup.mode == Mode.IDLE
    assert run(sup, 1) == (0.0, 0.0, 0.0)


def test_a_refused_request_changes_nothing_and_says_why(sup):
    before = (sup.mode, sup.refs)
    v = sup.submit(Request("force_on", (2.0,)))
    assert not v.ok and "mode is idle; force control starts from a settled position" in v.error
    for req, msg in [
        (Request("joint", (0.0, 0.0)), "joint: 2 values; accepted: 3 joint angles [rad]"),
        (Request("joint", (0.0, 3.5, 0.0)), "joint: q2 = 3.5; accepted: [-2.9, 2.9] rad"),
        (Request("joint", (0.0, math.nan, 0.0)), "q2 = nan is not finite"),
        (Request("workspace", (0.7, 0.0, 0.0)), "workspace: x = 0.7; accepted: [-0.05, 0.61]"),
        (Request("force_on", (80.0,)), "accepted: one value in (0, 20] N"),
        (Request("dance"), "unknown request 'dance'"),
        (Request("fault_reset"), "fault_reset: mode is idle, not fault"),
    ]:
        v = sup.submit(req)
        assert not v.ok and msg in v.error, v.error
    run(sup, 3)
    assert (sup.mode, sup.refs) == before


def test_position_then_force_only_once_settled(sup):
    assert sup.submit(Request("position")).ok
    assert sup.mode == Mode.IDLE  # not before the cycle boundary
    sup.begin_cycle()
    assert sup.mode == Mode.POSITION and sup.refs.mode == RefMode.JOINT and sup.refs.q == sup.q0_ref
    sup.end_cycle(at_rest(sup), (0.0, 0.0, 0.0))
    assert "not settled" in sup.submit(Request("force_on", (2.0,))).error
    run(sup, 5)
    assert sup.submit(Request("force_on", (2.0,))).ok
    refs = sup.begin_cycle()
    assert sup.mode == Mode.FORCE and refs.mode == RefMode.FORCE and refs.fx == 2.0
    assert pytest.approx((0.45, 0.0, 0.0), abs=1e-12) == refs.X
    assert sup.submit(Request("force_off")).ok
    sup.begin_cycle()
    assert sup.mode == Mode.HOLD and sup.refs.mode == RefMode.WORKSPACE


def test_requests_apply_one_per_cycle_in_order(sup):
    assert sup.submit(Request("position")).ok
    run(sup, 1)
    assert sup.submit(Request("joint", (0.5, -1.5, 1.0))).ok
    assert sup.submit(Request("workspace", (0.4, 0.05, 0.0))).ok
    sup.begin_cycle()
    assert sup.mode == Mode.POSITION and sup.refs.q == (0.5, -1.5, 1.0)
    sup.begin_cycle()
    assert sup.mode == Mode.HOLD and sup.refs.X == (0.4, 0.05, 0.0)


def _settle_in_position(s: Supervisor) -> None:
    assert s.submit(Request("position")).ok
    run(s, s.limits.settle_cycles + 1)
    assert s.mode == Mode.POSITION


def test_stop_wins_over_10000_queued_requests_at_the_next_boundary(sup):
    """10 000 accepted requests (joint and workspace references in turn), then stop:
    STOPPED at the next boundary, the queue empty, nothing stale applied after it. Each
    newer reference replaced the queued one of its kind, so at most two ever waited."""
    _settle_in_position(sup)
    verdicts = [
        sup.submit(Request("joint", (0.5, -1.5, 1.0)) if k % 2 else Request("workspace", (0.4, 0.0, 0.0)))
        for k in range(10_000)
    ]
    assert all(v.ok for v in verdicts) and sup.queued == 2
    assert sup.submit(Request("stop")).ok
    assert sup.queued == 0
    out = run(sup, 1)
    assert sup.mode == Mode.STOPPED and out == (0.0, 0.0, 0.0)
    run(sup, 50)
    assert sup.mode == Mode.STOPPED


def test_a_full_queue_answers_busy_and_changes_nothing(robot, ctrl_cfg):
    s = Supervisor(robot, q0_reference(robot, ctrl_cfg.ik.elbow), SupervisorLimits(request_queue=1))
    assert s.submit(Request("position")).ok
    run(s, 1)
    assert s.submit(Request("joint", (0.5, -1.5, 1.0))).ok
    v = s.submit(Request("workspace", (0.4, 0.0, 0.0)))
    assert not v.ok and v.error == ("workspace: busy: 1 requests are waiting for a cycle boundary; try again")
    run(s, 3)
    assert s.mode == Mode.POSITION and s.refs.q == (0.5, -1.5, 1.0)


def test_stop_does_not_wait_for_the_queue_lock(sup):
    """A command thread holds the queue's lock: the loop's boundary still applies the stop
    (the loop only tries the lock), and the command thread finishes once it is free."""
    _settle_in_position(sup)
    with sup._lock:
        t = threading.Thread(target=sup.submit, args=(Request("stop"),))
        t.start()
        for _ in range(1000):  # the flag is set before the submitting thread waits for the lock
            if sup._stop_flag:
                break
            t.join(0.001)
        sup.begin_cycle()
        assert sup.mode == Mode.STOPPED
    t.join(5)
    assert not t.is_alive()


def test_a_newer_reference_replaces_the_queued_one(sup):
    assert sup.submit(Request("position")).ok
    for q2 in (-1.0, -1.2, -1.4):
        assert sup.submit(Request("joint", (0.5, q2, 1.0))).ok
    assert sup.queued == 1
    run(sup, 3)
    assert sup.mode == Mode.POSITION and sup.refs.q == (0.5, -1.4, 1.0)


def test_force_off_cancels_a_queued_force_on(sup):
    """In force mode: force_on (accepted: already in force), then force_off — the stale
    force_on must not put the arm back into force mode."""
    _settle_in_position(sup)
    assert sup.submit(Request("force_on", (2.0,))).ok
    run(sup, 1)
    assert sup.mode == Mode.FORCE
    assert sup.submit(Request("force_on", (3.0,))).ok
    assert sup.submit(Request("force_off")).ok
    assert sup.queued == 1
    run(sup, 20)
    assert sup.mode == Mode.HOLD and sup.refs.fx == 0.0


def test_force_on_behind_force_off_is_dropped_once_the_hold_has_not_settled(sup):
    _settle_in_position(sup)
    assert sup.submit(Request("force_on", (2.0,))).ok
    run(sup, 1)
    assert sup.submit(Request("force_off")).ok
    assert sup.submit(Request("force_on", (2.0,))).ok  # still in force mode when it is checked
    run(sup, 5)
    assert sup.mode == Mode.HOLD and sup.dropped == 1


def test_settling_restarts_on_every_new_reference(sup):
    """Settled at q0_ref, a workspace reference, then force_on at once: refused until the
    hold has settled on the new reference for settle_cycles."""
    _settle_in_position(sup)
    X = sup.arm.fk(sup.q0_ref)
    assert sup.submit(Request("workspace", X)).ok
    assert "a new reference is still queued" in sup.submit(Request("force_on", (2.0,))).error
    run(sup, 1)
    assert sup.mode == Mode.HOLD
    n = sup.limits.settle_cycles
    for k in range(n - 1):  # the boundary cycle that applied the reference counts as one
        assert "not settled" in sup.submit(Request("force_on", (2.0,))).error, k
        run(sup, 1)
    assert sup.submit(Request("force_on", (2.0,))).ok
    run(sup, 1)
    assert sup.mode == Mode.FORCE
    # a hold that does not meet its reference never settles
    assert sup.submit(Request("force_off")).ok
    run(sup, 1)
    assert sup.submit(Request("workspace", (X[0] - 0.01, X[1], X[2]))).ok
    run(sup, n + 5)
    assert "not settled" in sup.submit(Request("force_on", (2.0,))).error


def test_settle_count_exact_boundary(sup):
    """force_on is refused with settle_cycles - 1 settled cycles and accepted at settle_cycles."""
    assert sup.submit(Request("position")).ok
    sup.begin_cycle()  # the position request applies here; this cycle's end is the first settled one
    sup.end_cycle(at_rest(sup), (0.0, 0.0, 0.0))
    for _ in range(sup.limits.settle_cycles - 2):
        run(sup, 1)
    assert "not settled" in sup.submit(Request("force_on", (2.0,))).error
    run(sup, 1)
    assert sup.submit(Request("force_on", (2.0,))).ok


def test_a_stall_faults_and_the_cause_clears_after_the_on_time_run(robot, ctrl_cfg):
    lim = SupervisorLimits(settle_cycles=5, missed_limit=5, overrun_clear_cycles=30)
    s = Supervisor(robot, q0_reference(robot, ctrl_cfg.ik.elbow), lim)
    run(s, 1, missed=4)  # below the limit: no fault
    assert s.mode == Mode.IDLE
    run(s, 1, missed=5, overrun=True)
    assert s.mode == Mode.FAULT and s.fault_kinds == {FaultKind.OVERRUNS}
    run(s, 29)
    v = s.submit(Request("fault_reset"))
    assert not v.ok and "1 more on-time cycles needed" in v.error, v.error
    run(s, 1)
    assert s.submit(Request("fault_reset")).ok
    run(s, 1)
    assert s.mode == Mode.IDLE


@pytest.mark.parametrize(
    "kw, tau, kind",
    [
        ({"fresh": (True, False, True, True)}, (1.0, -1.0, 0.5), FaultKind.TPDO_MISSING),
        ({"drive_fault": (False, False, True)}, (1.0, -1.0, 0.5), FaultKind.DRIVE_FAULT),
        ({"force": 45.0}, (1.0, -1.0, 0.5), FaultKind.COLLISION),
        ({"force": math.inf}, (1.0, -1.0, 0.5), FaultKind.FORCE_NON_FINITE),
        ({}, (math.nan, 0.0, 0.0), FaultKind.NON_FINITE),
        ({"overrun": True}, (1.0, -1.0, 0.5), FaultKind.OVERRUNS),
    ],
)
def test_faults_cut_the_torque_in_the_same_cycle(sup, kw, tau, kind):
    sup.submit(Request("position"))
    run(sup, 1)
    n = 5 if "overrun" in kw else 3 if "fresh" in kw else 1
    outs = [run(sup, 1, tau=tau, **kw) for _ in range(n)]
    assert sup.mode == Mode.FAULT and sup.fault_kinds == {kind}
    assert outs[-1] == (0.0, 0.0, 0.0)
    assert all(o == tau for o in outs[:-1])  # the cycles before the k-th still pass the torque


def test_workspace_limit_fault(sup, robot):
    sup.submit(Request("position"))
    sup.begin_cycle()
    out = sup.end_cycle(
        CycleInput(q=(0.0, 0.0, 0.0), dq=(0.0, 0.0, 0.0), force=0.0, fresh=OK), (1.0, 1.0, 1.0)
    )
    assert sup.mode == Mode.POSITION and out == (1.0, 1.0, 1.0)  # X = (0.6, 0, 0) is inside
    sup.begin_cycle()
    out = sup.end_cycle(
        CycleInput(q=(0.0, 0.0, 2.0), dq=(0.0, 0.0, 0.0), force=0.0, fresh=OK), (1.0, 1.0, 1.0)
    )
    assert sup.mode == Mode.FAULT and sup.fault_kinds == {FaultKind.WORKSPACE} and out == (0.0, 0.0, 0.0)


def test_fault_reset_only_once_the_cause_is_gone_and_back_to_idle(sup):
    sup.submit(Request("position"))
    run(sup, 1)
    run(sup, 1, force=45.0)
    assert sup.mode == Mode.FAULT
    assert "force_on" in sup.submit(Request("force_on", (2.0,))).error
    v = sup.submit(Request("fault_reset"))
    assert not v.ok and "the cause is still present (load-cell force 45.0 N" in v.error
    run(sup, 1)  # the force is gone
    assert sup.submit(Request("fault_reset")).ok
    sup.begin_cycle()
    assert sup.mode == Mode.IDLE and sup.fault_reason == ""


def test_stop_turns_the_torque_off_but_never_clears_a_fault(sup):
    sup.submit(Request("position"))
    run(sup, 1)
    sup.submit(Request("stop"))
    assert run(sup, 1) == (0.0, 0.0, 0.0) and sup.mode == Mode.STOPPED
    sup.submit(Request("position"))
    run(sup, 1)
    run(sup, 1, force=45.0)
    sup.submit(Request("stop"))
    run(sup, 1)
    assert sup.mode == Mode.FAULT


def test_torque_is_saturated_and_rate_limited(robot, ctrl_cfg):
    s = Supervisor(robot, q0_reference(robot, ctrl_cfg.ik.elbow), SupervisorLimits(torque_rate_limit=0.5))
    s.submit(Request("position"))
    outs = [run(s, 1, tau=(100.0, -100.0, 0.2)) for _ in range(3)]
    assert outs == [(0.5, -0.5, 0.2), (1.0, -1.0, 0.2), (1.5, -1.5, 0.2)]
    s2 = Supervisor(robot, q0_reference(robot, ctrl_cfg.ik.elbow))
    s2.submit(Request("position"))
    assert run(s2, 1, tau=(100.0, -100.0, 0.2)) == (20.736, -20.736, 0.2)


def _quick_stop_supervisor(robot, ctrl_cfg) -> Supervisor:
    lim = SupervisorLimits(
        fault_reaction="quick_stop", quick_stop_damping=(25.0, 15.0, 8.0), quick_stop_time=0.5
    )
    s = Supervisor(robot, q0_reference(robot, ctrl_cfg.ik.elbow), lim)
    s.submit(Request("position"))
    run(s, 1)
    return s


def test_quick_stop_brakes_with_damping_inside_the_limits_then_zero_torque(robot, ctrl_cfg):
    s = _quick_stop_supervisor(robot, ctrl_cfg)
    s.begin_cycle()
    out = s.end_cycle(at_rest(s, force=45.0, dq=(0.2, -2.0, 0.5)), (1.0, -1.0, 0.5))
    assert s.mode == Mode.FAULT and s.reaction == "quick stop" and s.braking
    # tau = -D dq, joint 2 saturated at its 20.736 N m limit
    assert out == pytest.approx((-5.0, 20.736, -4.0))
    v = s.submit(Request("fault_reset"))
    assert not v.ok  # the collision force is still there
    s.begin_cycle()
    out = s.end_cycle(at_rest(s, dq=(0.1, 0.0, 0.0)), (1.0, -1.0, 0.5))  # the force is gone
    assert out == pytest.approx((-2.5, 0.0, 0.0))
    v = s.submit(Request("fault_reset"))
    assert not v.ok and "still braking" in v.error
    s.begin_cycle()
    assert s.end_cycle(at_rest(s), (1.0, -1.0, 0.5)) == (0.0, 0.0, 0.0)  # at rest: torque off
    assert not s.braking and s.submit(Request("fault_reset")).ok


def test_quick_stop_ends_after_quick_stop_time_even_if_still_moving(robot, ctrl_cfg):
    s = _quick_stop_supervisor(robot, ctrl_cfg)
    outs = [run(s, 1, force=45.0, dq=(0.0, 0.0, 1.0))[2] for _ in range(502)]
    assert outs[0] == -8.0 and outs[499] == -8.0  # 0.5 s of 1 ms cycles braking
    assert outs[500:] == [0.0, 0.0]


@pytest.mark.parametrize(
    "kw",
    [{"fresh": (False, True, True, True)}, {"drive_fault": (True, False, False)}, {"dq": (math.nan, 0, 0)}],
)
def test_quick_stop_is_not_trusted_to_a_lost_bus_or_a_bad_state(robot, ctrl_cfg, kw):
    s = _quick_stop_supervisor(robot, ctrl_cfg)
    kw = {"dq": (0.0, 0.0, 1.0), **kw}
    outs = [run(s, 1, **kw) for _ in range(3)]
    assert s.mode == Mode.FAULT and s.reaction == "zero torque"
    assert outs[-1] == (0.0, 0.0, 0.0)


def test_a_bus_cause_during_a_quick_stop_ends_the_braking(robot, ctrl_cfg):
    s = _quick_stop_supervisor(robot, ctrl_cfg)
    assert run(s, 1, force=45.0, dq=(0.0, 0.0, 1.0)) == (0.0, 0.0, -8.0)
    for _ in range(3):  # drive 1's TPDOs stop coming: the velocity cannot be trusted
        out = run(s, 1, force=45.0, dq=(0.0, 0.0, 1.0), fresh=(False, True, True, True))
    assert out == (0.0, 0.0, 0.0) and not s.braking


def test_a_joint_reference_whose_tip_leaves_the_workspace_is_refused(sup):
    v = sup.submit(Request("joint", (0.0, 0.0, 2.0)))  # joint limits fine, φ = 2 rad is not
    assert not v.ok and "the tip would leave the workspace limits there (phi = 2; accepted:" in v.error
    assert sup.submit(Request("joint", (0.5, -1.5, 1.0))).ok
