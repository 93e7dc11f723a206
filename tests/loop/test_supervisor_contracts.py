"""Contract tests of the supervisor (issue 11, docs/mutation.md): each one drives the
:class:`Supervisor` object directly, cycle by cycle, with hand-built measurements, and
asserts what the module docstring promises — the mode, the whole reference snapshot, the
torque, the settle count (through the ``force_on`` gate), the queue, and the reason texts
an operator reads (they name the request, the field and the accepted range).

Expected values are literals from the configuration (config/robot.yaml, the defaults of
``SupervisorLimits``) and hand arithmetic, not values read back from the code.
"""

from __future__ import annotations

import math
import threading

import pytest

from hpfc_hil.control import References, RefMode
from hpfc_hil.loop.faults import FaultKind
from hpfc_hil.loop.supervisor import CycleInput, Mode, Request, Supervisor, SupervisorLimits, Verdict
from hpfc_hil.paper import q0_reference

OK = (True, True, True, True)
ZERO = (0.0, 0.0, 0.0)
TAU = (1.0, -1.0, 0.5)  #: inside every torque limit (20.736, 20.736, 12.672 N m)
X2 = (0.44, 0.01, 0.0)  #: a second reachable pose inside the box, ≠ fk(q0_ref) = (0.45, 0, 0)
Q2 = (0.5, -1.0, 0.75)  #: a joint reference inside the limits, tip inside the box


def make(robot, ctrl_cfg, **limits) -> Supervisor:
    return Supervisor(robot, q0_reference(robot, ctrl_cfg.ik.elbow), SupervisorLimits(**limits))


def meas(s: Supervisor, q=None, dq=ZERO, force=0.0, fresh=OK, **kw) -> CycleInput:
    return CycleInput(q=s.q0_ref if q is None else q, dq=dq, force=force, fresh=fresh, **kw)


def cycle(s: Supervisor, n: int = 1, tau=TAU, **kw):
    out = None
    for _ in range(n):
        s.begin_cycle()
        out = s.end_cycle(meas(s, **kw), tau)
    return out


def force_on_accepted(s: Supervisor, fx: float = 2.0) -> bool:
    """Ask the force_on gate without leaving the request queued."""
    v = s.submit(Request("force_on", (fx,)))
    if v.ok:
        with s._lock:
            s._queue.clear()
    return v.ok


def apply(s: Supervisor, req: Request) -> References:
    """Submit ``req`` (it must be accepted) and run the boundary that applies it."""
    v = s.submit(req)
    assert v.ok, v.error
    return s.begin_cycle()


def in_position(s: Supervisor) -> None:
    apply(s, Request("position"))
    s.end_cycle(meas(s), TAU)
    cycle(s, s.limits.settle_cycles)
    assert s.mode == Mode.POSITION and force_on_accepted(s)


def in_force(s: Supervisor, fx: float = 2.0) -> None:
    in_position(s)
    apply(s, Request("force_on", (fx,)))
    s.end_cycle(meas(s), TAU)
    assert s.mode == Mode.FORCE


def in_hold(s: Supervisor) -> tuple[float, float, float]:
    """HOLD on X = fk(q0_ref), settled (the measured q is q0_ref, so fk(q) == X exactly)."""
    in_position(s)
    X = s.arm.fk(s.q0_ref)
    apply(s, Request("workspace", X))
    s.end_cycle(meas(s), TAU)
    cycle(s, s.limits.settle_cycles)
    assert s.mode == Mode.HOLD and force_on_accepted(s)
    return X


# --- the references each request sets ---------------------------------------------------------


def test_position_and_joint_set_a_joint_reference_in_position_mode(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    refs = apply(s, Request("position"))
    assert s.mode == Mode.POSITION
    assert refs == References(RefMode.JOINT, q=s.q0_ref) and refs.mode is RefMode.JOINT
    refs = apply(s, Request("joint", Q2))
    assert s.mode == Mode.POSITION
    assert refs == References(RefMode.JOINT, q=Q2) and refs.mode is RefMode.JOINT


def test_workspace_from_position_holds_the_new_pose_in_workspace_mode(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    apply(s, Request("position"))
    refs = apply(s, Request("workspace", X2))
    assert s.mode == Mode.HOLD
    assert refs == References(RefMode.WORKSPACE, X=X2) and refs.mode is RefMode.WORKSPACE


def test_workspace_in_force_mode_keeps_force_mode_and_fx_and_takes_the_new_pose(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, settle_cycles=2)
    in_force(s, 3.5)
    refs = apply(s, Request("workspace", X2))
    assert s.mode == Mode.FORCE
    assert refs == References(RefMode.FORCE, X=X2, fx=3.5)


def test_force_on_from_position_holds_the_tip_at_fk_of_the_joint_reference(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, settle_cycles=2)
    apply(s, Request("joint", Q2))
    cycle(s, 2, q=Q2)
    refs = apply(s, Request("force_on", (2.0,)))
    # fk(0.5, -1.0, 0.75) by hand: angles 0.5, -0.5, 0.25 of the three 0.2 m links
    x = 0.2 * (math.cos(0.5) + math.cos(-0.5) + math.cos(0.25))
    y = 0.2 * (math.sin(0.5) + math.sin(-0.5) + math.sin(0.25))
    assert s.mode == Mode.FORCE and refs.mode is RefMode.FORCE and refs.fx == 2.0
    assert pytest.approx((x, y, 0.25), abs=1e-12) == refs.X


def test_force_on_from_hold_keeps_the_workspace_reference(robot, ctrl_cfg):
    """In HOLD, refs.q is the default (0, 0, 0): fk of it is the stretched arm
    (0.6, 0, 0), not the pose that is held."""
    s = make(robot, ctrl_cfg, settle_cycles=2)
    X = in_hold(s)
    refs = apply(s, Request("force_on", (2.0,)))
    assert s.mode == Mode.FORCE and refs == References(RefMode.FORCE, X=X, fx=2.0)


def test_force_on_in_force_mode_changes_fx_and_keeps_the_pose(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, settle_cycles=2)
    in_force(s, 2.0)
    apply(s, Request("workspace", X2))
    refs = apply(s, Request("force_on", (5.0,)))
    assert s.mode == Mode.FORCE and refs == References(RefMode.FORCE, X=X2, fx=5.0)


def test_force_off_holds_the_last_pose_with_fx_zero(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, settle_cycles=2)
    in_force(s, 2.0)
    apply(s, Request("workspace", X2))
    refs = apply(s, Request("force_off"))
    assert s.mode == Mode.HOLD and refs == References(RefMode.WORKSPACE, X=X2)


# --- settled restarts from zero on every new reference ------------------------------------------


def _cycles_until_force_on(s: Supervisor, limit: int = 20) -> int:
    """End cycles (the applying boundary's included) at rest until force_on is accepted."""
    for k in range(1, limit + 1):
        s.end_cycle(meas(s), TAU)
        if force_on_accepted(s):
            return k
        s.begin_cycle()
    return -1


@pytest.mark.parametrize("kind", ["position", "joint", "workspace"])
def test_a_new_reference_after_a_settled_position_restarts_the_settle_count(robot, ctrl_cfg, kind):
    """Settled for 3 × settle_cycles, then a new reference that is met at once: force_on
    waits exactly settle_cycles cycles again, not one fewer."""
    n = 3
    s = make(robot, ctrl_cfg, settle_cycles=n)
    in_position(s)
    cycle(s, 2 * n)
    values = {"position": (), "joint": s.q0_ref, "workspace": s.arm.fk(s.q0_ref)}[kind]
    apply(s, Request(kind, values))
    assert _cycles_until_force_on(s) == n


def test_a_new_workspace_reference_in_hold_restarts_the_settle_count(robot, ctrl_cfg):
    n = 3
    s = make(robot, ctrl_cfg, settle_cycles=n)
    X = in_hold(s)
    cycle(s, 2 * n)
    apply(s, Request("workspace", X))
    assert _cycles_until_force_on(s) == n


def test_force_off_restarts_the_settle_count(robot, ctrl_cfg):
    n = 3
    s = make(robot, ctrl_cfg, settle_cycles=n)
    in_force(s)
    cycle(s, 2 * n)
    apply(s, Request("force_off"))
    assert s.mode == Mode.HOLD
    assert _cycles_until_force_on(s) == n


# --- what each mode accepts ---------------------------------------------------------------------


def test_position_takes_no_values(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    v = s.submit(Request("position", (1.0,)))
    assert v == Verdict(False, "position: takes no values") and v.ok is False
    assert s.queued == 0


def test_joint_is_refused_in_force_and_stopped_mode(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, settle_cycles=2)
    in_force(s)
    v = s.submit(Request("joint", Q2))
    assert v == Verdict(False, "joint: not in force mode") and v.ok is False
    assert s.submit(Request("stop")) == Verdict(True, "")
    cycle(s)
    assert s.mode == Mode.STOPPED
    assert s.submit(Request("joint", Q2)) == Verdict(False, "joint: stopped: send resume first")
    assert s.queued == 0


def test_joint_is_accepted_in_idle_position_and_hold(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, settle_cycles=2)
    assert s.submit(Request("joint", Q2)) == Verdict(True, "")
    cycle(s)
    assert s.mode == Mode.POSITION and s.refs.q == Q2
    apply(s, Request("workspace", X2))
    assert s.mode == Mode.HOLD
    assert s.submit(Request("joint", Q2)).ok


def test_workspace_is_refused_in_idle_and_stopped_mode(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    assert s.submit(Request("workspace", X2)) == Verdict(False, "workspace: not in idle mode")
    apply(s, Request("position"))
    apply(s, Request("stop"))
    assert s.mode == Mode.STOPPED
    assert s.submit(Request("workspace", X2)) == Verdict(False, "workspace: stopped: send resume first")
    apply(s, Request("resume"))
    assert s.mode == Mode.IDLE
    assert s.submit(Request("workspace", X2)) == Verdict(False, "workspace: not in idle mode")


def test_workspace_with_a_wrong_count_names_the_accepted_values(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    apply(s, Request("position"))
    v = s.submit(Request("workspace", (0.4, 0.0)))
    assert v == Verdict(False, "workspace: 2 values; accepted: x, y [m], phi [rad]")


def test_an_unreachable_workspace_pose_inside_the_box_is_refused_with_the_wrist_distance(robot, ctrl_cfg):
    """(0.61, 0, 0) is inside the box (x ≤ 0.61) but its wrist is 0.61 − 0.2 = 0.41 m from
    the base, beyond l1 + l2 = 0.4 m."""
    s = make(robot, ctrl_cfg)
    apply(s, Request("position"))
    v = s.submit(Request("workspace", (0.61, 0.0, 0.0)))
    assert v.ok is False
    assert v.error.startswith("workspace: X = (0.61, 0.0, 0.0): wrist at 0.4100 m from the base")
    assert "accepted: a wrist distance in [0.0000, 0.4000] m" in v.error


def test_force_on_is_refused_outside_position_and_hold(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, settle_cycles=1)
    msg = "force_on: mode is {}; force control starts from a settled position"
    assert s.submit(Request("force_on", (2.0,))) == Verdict(False, msg.format("idle"))
    in_position(s)
    apply(s, Request("stop"))
    cycle(s, 3)
    assert s.submit(Request("force_on", (2.0,))) == Verdict(False, "force_on: stopped: send resume first")
    apply(s, Request("resume"))
    assert s.submit(Request("force_on", (2.0,))) == Verdict(False, msg.format("idle"))


def test_force_on_with_a_bad_value_names_what_it_got_and_the_range(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, settle_cycles=1, max_force_reference=20.0)
    in_position(s)
    for values, got in [((), "nothing"), ((1.0, 2.0), "1, 2"), ((0.0,), "0"), ((25.0,), "25")]:
        v = s.submit(Request("force_on", values))
        assert v == Verdict(False, f"force_on: fx = {got}; accepted: one value in (0, 20] N"), values
    assert s.queued == 0


def test_force_on_while_a_reference_is_queued_is_refused(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, settle_cycles=1)
    in_position(s)
    for ref in (Request("joint", Q2), Request("workspace", X2), Request("position")):
        assert s.submit(ref).ok
        v = s.submit(Request("force_on", (2.0,)))
        assert v == Verdict(
            False, "force_on: a new reference is still queued; force control starts from a settled position"
        )
        with s._lock:
            s._queue.clear()


def test_force_off_is_refused_outside_force_mode(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, settle_cycles=1)
    assert s.submit(Request("force_off")) == Verdict(False, "force_off: mode is idle, not force")
    in_hold(s)
    assert s.submit(Request("force_off")) == Verdict(False, "force_off: mode is hold, not force")


def test_a_non_finite_value_is_refused_with_the_values(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    v = s.submit(Request("joint", (0.0, math.inf, 0.0)))
    assert v == Verdict(False, "joint: q2 = inf is not finite; accepted: finite numbers")


def test_requests_in_fault_name_the_fault_and_the_way_out(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    apply(s, Request("position"))
    s.end_cycle(meas(s, force=45.0), TAU)
    assert s.mode == Mode.FAULT and s.fault_kinds == {FaultKind.COLLISION}
    reason = s.fault_reason
    for kind, values in [("position", ()), ("joint", Q2), ("workspace", X2), ("force_off", ())]:
        v = s.submit(Request(kind, values))
        assert v == Verdict(False, f"{kind}: the supervisor is in fault ({reason}); send fault_reset first")


# --- the queue ------------------------------------------------------------------------------------


def test_stop_is_accepted_and_applied_when_the_queue_is_full(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, request_queue=1)
    apply(s, Request("position"))
    assert s.submit(Request("joint", Q2)).ok
    assert s.submit(Request("workspace", X2)).ok is False  # full
    assert s.submit(Request("stop")) == Verdict(True, "")
    assert s.queued == 0
    refs = s.begin_cycle()
    assert s.mode == Mode.STOPPED and refs == References(RefMode.JOINT, q=s.q0_ref)
    assert s.end_cycle(meas(s), TAU) == ZERO


def test_stop_empties_the_queue_so_nothing_queued_before_it_is_applied(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    apply(s, Request("position"))
    assert s.submit(Request("joint", Q2)).ok
    assert s.submit(Request("stop")).ok
    assert s.queued == 0
    cycle(s)
    assert s.mode == Mode.STOPPED and s.refs.q == s.q0_ref
    cycle(s, 5)
    assert s.mode == Mode.STOPPED and s.dropped == 0


class _LockHolder:
    """Another thread holds the queue's lock until released (at most 2 s)."""

    def __init__(self, s: Supervisor):
        self._held, self._release = threading.Event(), threading.Event()
        self._t = threading.Thread(target=self._run, args=(s,), daemon=True)

    def _run(self, s: Supervisor) -> None:
        with s._lock:
            self._held.set()
            self._release.wait(2.0)

    def __enter__(self):
        self._t.start()
        assert self._held.wait(2.0)
        return self

    def __exit__(self, *exc):
        self._release.set()
        self._t.join(2.0)
        assert not self._t.is_alive()


def test_the_boundary_never_waits_for_the_lock_a_queued_request_waits_a_cycle(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    apply(s, Request("position"))
    assert s.submit(Request("joint", Q2)).ok
    with _LockHolder(s):
        refs = s.begin_cycle()
        assert refs == References(RefMode.JOINT, q=s.q0_ref) and s.queued == 1
    assert s.begin_cycle() == References(RefMode.JOINT, q=Q2) and s.queued == 0


def test_requests_queued_before_a_fault_are_discarded_at_the_next_boundary(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    apply(s, Request("position"))
    s.end_cycle(meas(s), TAU)
    before = s.refs
    assert s.submit(Request("joint", Q2)).ok and s.submit(Request("workspace", X2)).ok
    assert s.queued == 2
    s.end_cycle(meas(s, force=45.0), TAU)  # same cycle: a collision
    assert s.mode == Mode.FAULT
    s.begin_cycle()
    assert s.queued == 0 and s.dropped == 0  # discarded, not re-validated one by one
    s.end_cycle(meas(s), TAU)
    apply(s, Request("fault_reset"))
    assert s.mode == Mode.IDLE
    cycle(s, 5)
    assert s.mode == Mode.IDLE and s.refs == before and s.dropped == 0


def test_the_flush_waits_for_the_lock_and_only_empties_the_queue_once(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    apply(s, Request("position"))
    assert s.submit(Request("joint", Q2)).ok and s.submit(Request("workspace", X2)).ok
    s.end_cycle(meas(s, force=45.0), TAU)
    with _LockHolder(s):
        s.begin_cycle()
        assert s.queued == 2  # the loop did not get the lock: the flush waits
    s.end_cycle(meas(s), TAU)
    s.begin_cycle()
    assert s.queued == 0 and s.dropped == 0
    s.end_cycle(meas(s), TAU)
    # after the flush, a new request is applied again (the flush is not left on)
    apply(s, Request("fault_reset"))
    assert s.mode == Mode.IDLE
    apply(s, Request("position"))
    assert s.mode == Mode.POSITION


# --- faults, reaction, reset ----------------------------------------------------------------------


def test_fault_reset_clears_reason_kinds_and_reaction(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    apply(s, Request("position"))
    s.end_cycle(meas(s, force=-45.0), TAU)  # |F| counts: a pull faults as well
    assert s.mode == Mode.FAULT and s.reaction == "zero torque"
    assert s.fault_kinds == frozenset({"collision"}) and s.cause_kinds == frozenset({"collision"})
    assert len(s.causes) == 1 and "-45.0 N" in s.causes[0]  # the force as it was, pulling
    cycle(s)
    assert s.causes == [] and s.cause_kinds == frozenset()
    assert s.mode == Mode.FAULT and s.fault_kinds == frozenset({"collision"})  # stays until reset
    apply(s, Request("fault_reset"))
    assert (s.mode, s.fault_reason, s.fault_kinds, s.reaction) == (Mode.IDLE, "", frozenset(), "")


def test_a_second_fault_keeps_the_first_reason(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    apply(s, Request("position"))
    s.end_cycle(meas(s, force=45.0), TAU)
    first = s.fault_reason
    cycle(s, 1, drive_fault=(False, True, False))
    assert s.fault_reason == first and "45.0 N" in first
    assert s.fault_kinds == frozenset({"collision"})
    assert len(s.causes) == 1 and "drive 2" in s.causes[0] and s.cause_kinds == frozenset({"drive_fault"})


def test_fault_reset_while_the_cause_is_present_names_it(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    apply(s, Request("position"))
    s.end_cycle(meas(s, force=45.0, drive_fault=(True, False, False)), TAU)
    v = s.submit(Request("fault_reset"))
    assert v == Verdict(False, f"fault_reset: the cause is still present ({s.causes[0]}; {s.causes[1]})")
    assert "drive 1" in s.causes[0] and "45.0 N" in s.causes[1]  # in the order they are checked
    assert s.fault_kinds == frozenset({"drive_fault", "collision"}) and s.reaction == "zero torque"


def test_fault_reset_outside_fault_names_the_mode(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    apply(s, Request("position"))
    assert s.submit(Request("fault_reset")) == Verdict(False, "fault_reset: mode is position, not fault")


def _quick_stop(robot, ctrl_cfg) -> Supervisor:
    s = make(
        robot,
        ctrl_cfg,
        fault_reaction="quick_stop",
        quick_stop_damping=(25.0, 15.0, 8.0),
        quick_stop_time=0.5,
    )
    apply(s, Request("position"))
    s.end_cycle(meas(s), TAU)
    return s


def test_the_quick_stop_at_rest_reports_not_braked_and_zero_torque(robot, ctrl_cfg):
    s = _quick_stop(robot, ctrl_cfg)
    s.begin_cycle()
    out = s.end_cycle(meas(s, force=45.0, dq=(0.0, 0.4, 0.0)), TAU)
    assert out == (0.0, -6.0, 0.0) and s.braked is True and s.braking is True
    s.begin_cycle()
    out = s.end_cycle(meas(s), TAU)  # at rest: the quick stop ends in this cycle
    assert out == ZERO and s.braked is False and s.braking is False
    assert s.submit(Request("fault_reset")) == Verdict(True, "")
    s.begin_cycle()
    assert s.mode == Mode.IDLE and s.reaction == ""


def test_a_quick_stop_that_is_braking_refuses_fault_reset(robot, ctrl_cfg):
    s = _quick_stop(robot, ctrl_cfg)
    cycle(s, 1, force=45.0, dq=(0.0, 0.0, 1.0))
    cycle(s, 1, dq=(0.0, 0.0, 1.0))  # the cause is gone, the arm still moves
    assert s.braked is True and s.reaction == "quick stop"
    v = s.submit(Request("fault_reset"))
    assert v == Verdict(
        False, "fault_reset: the quick stop is still braking the arm; wait until it is at rest"
    )


def test_the_zero_torque_reaction_never_brakes(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, quick_stop_damping=(25.0, 15.0, 8.0))
    apply(s, Request("position"))
    out = s.end_cycle(meas(s, force=45.0, dq=(0.0, 0.0, 1.0)), TAU)
    assert out == ZERO and s.braked is False and s.reaction == "zero torque"


# --- a fresh supervisor, the cycle counter, the stop flag ------------------------------------------


def test_a_fresh_supervisor_is_idle_with_nothing_to_report(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    assert s.mode == Mode.IDLE and s.refs == References(RefMode.JOINT, q=s.q0_ref)
    assert s.refs.mode is RefMode.JOINT
    assert (s.fault_reason, s.reaction, s.causes) == ("", "", [])
    assert s.cause_kinds == frozenset() and s.fault_kinds == frozenset()
    assert s.braked is False and s.braking is False
    assert (s.queued, s.dropped, s.cycle) == (0, 0, 0)


def test_cycle_counts_the_boundaries(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    for k in range(1, 4):
        s.begin_cycle()
        assert s.cycle == k
        s.end_cycle(meas(s), TAU)
    assert s.cycle == 3


def test_a_stop_is_left_by_resume_then_a_new_position(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    apply(s, Request("position"))
    apply(s, Request("stop"))
    assert s.mode == Mode.STOPPED
    assert s.submit(Request("position")) == Verdict(False, "position: stopped: send resume first")
    apply(s, Request("resume"))
    assert s.mode == Mode.IDLE and cycle(s, 3) == (0.0, 0.0, 0.0)
    apply(s, Request("position"))
    assert s.mode == Mode.POSITION
    assert cycle(s, 3) == TAU and s.mode == Mode.POSITION


def test_each_dropped_request_is_counted_and_logged_with_its_reason(robot, ctrl_cfg, caplog):
    s = make(robot, ctrl_cfg, settle_cycles=1)
    in_position(s)
    assert s.submit(Request("force_on", (2.0,))).ok
    assert s.submit(Request("joint", Q2)).ok  # valid now (position), not once in force mode
    start = s.cycle
    with caplog.at_level("WARNING", logger="hpfc_hil.loop.supervisor"):
        s.begin_cycle()
        assert s.mode == Mode.FORCE
        s.begin_cycle()
        assert s.dropped == 1 and s.refs.mode is RefMode.FORCE
        assert s.submit(Request("force_off")).ok
        assert s.submit(Request("force_on", (2.0,))).ok  # valid now (force), not in the new hold
        s.begin_cycle()
        assert s.mode == Mode.HOLD
        s.begin_cycle()
        assert s.dropped == 2 and s.mode == Mode.HOLD
    assert [r.getMessage() for r in caplog.records] == [
        f"request joint dropped at cycle {start + 2}: joint: not in force mode",
        f"request force_on dropped at cycle {start + 4}: "
        "force_on: the position has not settled yet; wait and try again",
    ]


def test_an_unknown_request_lists_the_accepted_ones(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg)
    assert s.submit(Request("dance", (1.0,))) == Verdict(
        False,
        "unknown request 'dance'; accepted: position, joint, workspace, force_on, force_off, "
        "stop, resume, fault_reset, excite",
    )


def test_force_on_before_the_position_settled_says_so(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, settle_cycles=2)
    apply(s, Request("position"))
    v = s.submit(Request("force_on", (2.0,)))
    assert v == Verdict(False, "force_on: the position has not settled yet; wait and try again")


# --- the causes: text and kind ----------------------------------------------------------------------


def _fault_once(robot, ctrl_cfg, tau=TAU, limits=None, **kw) -> Supervisor:
    s = make(robot, ctrl_cfg, **(limits or {}))
    apply(s, Request("position"))
    s.end_cycle(meas(s, **kw), tau)
    assert s.mode == Mode.FAULT
    return s


def test_a_non_finite_force_is_its_own_kind_and_the_quick_stop_may_brake(robot, ctrl_cfg):
    """A NaN load cell says nothing about q and q̇: the quick stop still brakes."""
    s = _fault_once(
        robot, ctrl_cfg, limits={"fault_reaction": "quick_stop"}, force=math.nan, dq=(0.0, 0.0, 1.0)
    )
    assert len(s.causes) == 1 and s.fault_reason == s.causes[0]
    assert s.cause_kinds == frozenset({FaultKind.FORCE_NON_FINITE}) == s.fault_kinds
    assert s.reaction == "quick stop" and s.braked is True


def test_a_collision_is_kind_collision(robot, ctrl_cfg):
    s = _fault_once(robot, ctrl_cfg, force=30.5)
    assert s.cause_kinds == frozenset({FaultKind.COLLISION})
    assert "30.5 N" in s.fault_reason  # the force, to 0.1 N


def test_a_non_finite_torque_is_kind_non_finite_and_no_workspace_check_runs(robot, ctrl_cfg):
    s = _fault_once(robot, ctrl_cfg, tau=(0.0, math.inf, 0.0), q=(0.0, 0.0, 2.0))  # φ = 2 is outside too
    assert len(s.causes) == 1  # one cause: not the workspace's too
    assert s.cause_kinds == frozenset({FaultKind.NON_FINITE})


def test_a_tip_outside_the_box_names_where_it_is(robot, ctrl_cfg):
    """q = (0, 0, 2): x = 0.2 + 0.2 + 0.2 cos 2, y = 0.2 sin 2, φ = 2 > 1.5708."""
    s = _fault_once(robot, ctrl_cfg, q=(0.0, 0.0, 2.0))
    x, y = 0.4 + 0.2 * math.cos(2.0), 0.2 * math.sin(2.0)
    assert (round(x, 3), round(y, 3)) == (0.317, 0.182)
    assert len(s.causes) == 1 and "(0.317, 0.182, 2.000)" in s.causes[0]
    assert s.cause_kinds == frozenset({FaultKind.WORKSPACE})


def test_two_causes_in_one_cycle_are_joined_in_the_fault_reason(robot, ctrl_cfg):
    s = _fault_once(robot, ctrl_cfg, force=45.0, drive_fault=(False, False, True))
    assert len(s.causes) == 2 and s.fault_reason == "; ".join(s.causes)
    assert "drive 3" in s.causes[0] and "45.0 N" in s.causes[1]
    assert s.fault_kinds == frozenset({FaultKind.DRIVE_FAULT, FaultKind.COLLISION})


def test_every_overrun_cause_is_kind_overruns(robot, ctrl_cfg):
    s = make(robot, ctrl_cfg, overrun_limit=2, missed_limit=3, overrun_clear_cycles=4)
    cycle(s, 1, missed=3)
    assert len(s.causes) == 1 and "3 deadlines" in s.causes[0]  # a stall, named by its length
    assert s.cause_kinds == frozenset({FaultKind.OVERRUNS})
    cycle(s, 1)
    assert len(s.causes) == 1 and "3 more on-time cycles" in s.causes[0]  # what it waits for
    assert s.cause_kinds == frozenset({FaultKind.OVERRUNS})
    cycle(s, 3)
    assert s.causes == [] and s.cause_kinds == frozenset()
    cycle(s, 2, overrun=True)
    assert len(s.causes) == 1 and "2 deadline overruns" in s.causes[0]
    assert s.cause_kinds == frozenset({FaultKind.OVERRUNS})


# --- settling in a hold ---------------------------------------------------------------------------


def _hold_on(s: Supervisor, X) -> None:
    in_position(s)
    apply(s, Request("workspace", X))
    assert s.mode == Mode.HOLD


def test_a_hold_settles_with_the_tip_error_strictly_below_settle_tolerance(robot, ctrl_cfg):
    """x_ref = fk(q0_ref)[0] + 2⁻⁹: both are in [0.25, 0.5), where 2⁻⁹ is a multiple of the
    float spacing, so x − x_ref = −2⁻⁹ exactly — not below a tolerance of 2⁻⁹; x_ref one
    float closer is."""
    t = 2.0**-9
    for closer, settled in [(False, False), (True, True)]:
        s = make(robot, ctrl_cfg, settle_cycles=1, settle_tolerance=t)
        a, b, c = s.arm.fk(s.q0_ref)
        x_ref = math.nextafter(a + t, 0.0) if closer else a + t
        _hold_on(s, (x_ref, b, c))
        s.end_cycle(meas(s), TAU)
        assert force_on_accepted(s) == settled, closer


def test_a_hold_settles_only_with_every_joint_slower_than_settle_velocity(robot, ctrl_cfg):
    v = 2.0**-6
    for dq, settled in [(v, False), (math.nextafter(v, 0.0), True)]:
        s = make(robot, ctrl_cfg, settle_cycles=1, settle_velocity=v)
        _hold_on(s, s.arm.fk(s.q0_ref))
        s.end_cycle(meas(s, dq=(0.0, 0.0, dq)), TAU)
        assert force_on_accepted(s) == settled, dq


def test_one_cycle_off_the_pose_restarts_the_hold_settle_count(robot, ctrl_cfg):
    n = 3
    s = make(robot, ctrl_cfg, settle_cycles=n)
    X = s.arm.fk(s.q0_ref)
    _hold_on(s, X)
    s.end_cycle(meas(s), TAU)
    cycle(s, n - 2)  # n − 1 settled
    q = s.q0_ref
    cycle(s, 1, q=(q[0] + 0.01, q[1], q[2]))  # the tip 4.5 mm off
    assert s.mode == Mode.HOLD
    cycle(s, n - 1)
    assert not force_on_accepted(s)
    cycle(s, 1)
    assert force_on_accepted(s)


def test_the_quick_stop_brakes_a_joint_exactly_at_settle_velocity(robot, ctrl_cfg):
    """At rest means every joint strictly slower than settle_velocity (2⁻⁶ rad/s here)."""
    v = 2.0**-6
    s = make(
        robot, ctrl_cfg, fault_reaction="quick_stop", settle_velocity=v, quick_stop_damping=(25.0, 15.0, 8.0)
    )
    apply(s, Request("position"))
    s.end_cycle(meas(s, force=45.0, dq=(v, 0.0, 0.0)), TAU)
    assert s.braked is True
    assert cycle(s, 1, dq=(v, 0.0, 0.0)) == (-25.0 * v, 0.0, 0.0) and s.braked is True
    assert cycle(s, 1, dq=(math.nextafter(v, 0.0), 0.0, 0.0)) == ZERO and s.braked is False


# --- recovery from a workspace fault ---------------------------------------------------------


def _recovery_setup(robot):
    """A supervisor in POSITION; ``at(y)`` is one cycle with the tip at (0.1, y, 1.2), so it
    leaves the box along +y (y limit 0.40 m from robot.yaml; x = 0.61 is beyond the reach)."""
    from hpfc_base.kinematics import PlanarArm3  # noqa: PLC0415
    from hpfc_hil.loop.supervisor import CycleInput, Request, Supervisor  # noqa: PLC0415

    arm = PlanarArm3.from_lengths(robot.links.lengths)
    x_hi = robot.workspace_limits.y[1]
    assert x_hi == 0.40
    sup = Supervisor(robot, arm.ik_closed_form((0.45, 0.0, 0.0), "up"))
    assert sup.submit(Request("position")).ok
    sup.begin_cycle()

    def at(x: float, dq=(0.0, 0.0, 0.0)):
        q = arm.ik_closed_form((0.1, x, 1.2), "up")
        sup.begin_cycle()
        return sup.end_cycle(CycleInput(q, dq, 0.0, (True,) * 4), (1.0, 1.0, 1.0))

    return sup, at, x_hi, Request


def test_a_workspace_fault_at_rest_resets_into_a_recovery_that_only_lets_the_tip_come_back(robot):
    sup, at, x_hi, Request = _recovery_setup(robot)
    at(x_hi + 0.010, dq=(0.5, 0.0, 0.0))  # coasting out: fault
    assert sup.mode.value == "fault" and sup.cause_kinds == {"workspace"}
    # still moving: no reset yet, the cause is named
    v = sup.submit(Request("fault_reset"))
    assert not v.ok and v.error.startswith("fault_reset: the cause is still present (tip at (0.100, 0.410")
    at(x_hi + 0.010)  # at rest now, still outside
    assert sup.submit(Request("fault_reset")).ok
    at(x_hi + 0.010)
    assert sup.mode.value == "idle" and sup.recovering and sup.causes == []
    # a reference whose target is outside is refused as always; position is accepted
    assert not sup.submit(Request("joint", (1.5707, 0.0, 0.0))).ok  # tip at y = 0.6
    assert sup.submit(Request("position")).ok
    at(x_hi + 0.008)
    assert sup.mode.value == "position" and sup.recovering
    # up to the margin (5 mm) further out than the closest (8 mm): no fault
    assert at(x_hi + 0.0129) == (1.0, 1.0, 1.0) and sup.mode.value == "position"
    # beyond it: a fault again
    at(x_hi + 0.0131)
    assert sup.mode.value == "fault" and sup.cause_kinds == {FaultKind.WORKSPACE}
    assert "while recovering" in sup.fault_reason  # the recovery's bound, not the box


def test_the_recovery_ends_inside_the_box_and_the_normal_check_is_back(robot):
    sup, at, x_hi, Request = _recovery_setup(robot)
    at(x_hi + 0.002)
    assert sup.submit(Request("fault_reset")).ok
    at(x_hi + 0.002)
    assert sup.recovering
    at(x_hi - 0.001)  # inside
    assert not sup.recovering and sup.mode.value == "idle"
    at(x_hi + 0.0005)  # out again by less than the margin: the normal check faults
    assert sup.mode.value == "fault" and sup.fault_kinds == {FaultKind.WORKSPACE}
    assert "while recovering" not in sup.fault_reason  # the box's own check


def test_no_recovery_when_another_cause_is_present_too(robot):
    from hpfc_hil.loop.supervisor import CycleInput  # noqa: PLC0415

    sup, at, x_hi, Request = _recovery_setup(robot)
    at(x_hi + 0.002)
    q = sup.arm.ik_closed_form((0.1, x_hi + 0.002, 1.2), "up")
    sup.begin_cycle()
    sup.end_cycle(CycleInput(q, (0.0,) * 3, 0.0, (True,) * 4, drive_fault=(False, True, False)), (0.0,) * 3)
    assert sup.cause_kinds == {"workspace", "drive_fault"}
    assert not sup.submit(Request("fault_reset")).ok
    assert not sup.recovering


def test_a_request_accepted_after_a_fault_is_not_flushed_with_those_queued_before_it(robot):
    """The fault flushes the queue at the next boundary; a fault_reset accepted between the
    fault and that boundary was once flushed with them (accepted, then lost)."""
    from hpfc_hil.loop.supervisor import CycleInput  # noqa: PLC0415

    sup, at, x_hi, Request = _recovery_setup(robot)
    at(x_hi - 0.1)  # inside the box, position mode
    assert sup.mode.value == "position"
    q_out = sup.arm.ik_closed_form((0.1, x_hi + 0.002, 1.2), "up")
    sup.begin_cycle()
    assert sup.submit(Request("joint", (0.1, 0.2, 0.3))).ok  # queued before the fault
    sup.end_cycle(CycleInput(q_out, (0.0,) * 3, 0.0, (True,) * 4), (0.0,) * 3)  # the fault
    assert sup.mode.value == "fault" and sup.queued == 1
    assert sup.submit(Request("fault_reset")).ok  # after the fault: the joint request goes
    assert sup.queued == 1
    at(x_hi + 0.002)
    assert sup.mode.value == "idle" and sup.recovering and sup.dropped == 0
    assert sup.refs.q != (0.1, 0.2, 0.3)


# --- the load cell's health ------------------------------------------------------------------


def _cell_sup(robot, **limits):
    from hpfc_base.kinematics import PlanarArm3  # noqa: PLC0415
    from hpfc_hil.config.service import SupervisorLimits  # noqa: PLC0415
    from hpfc_hil.loop.supervisor import CycleInput, Supervisor  # noqa: PLC0415

    arm = PlanarArm3.from_lengths(robot.links.lengths)
    q = arm.ik_closed_form((0.45, 0.0, 0.0), "up")
    sup = Supervisor(robot, q, SupervisorLimits(**limits))

    def cycle(counter=None, force=0.0, fresh=True, **flags):
        sup.begin_cycle()
        sup.end_cycle(
            CycleInput(q, (0.0,) * 3, force, (True, True, True, fresh), cell_counter=counter, **flags),
            (0.0,) * 3,
        )
        return sup.cause_kinds

    return sup, cycle


def test_the_cell_counter_unchanged_in_cell_stale_cycles_fresh_tpdos_is_a_frozen_cell(robot):
    from hpfc_hil.config.service import SupervisorLimits  # noqa: PLC0415

    assert SupervisorLimits().cell_stale_cycles == 3  # the documented default
    sup, cycle = _cell_sup(robot)
    assert cycle(7) == frozenset()
    assert cycle(7) == frozenset() and cycle(7) == frozenset()  # unchanged twice: inside
    assert cycle(7) == {"cell_stale"}  # the third time: the limit
    assert sup.mode.value == "fault" and len(sup.causes) == 1 and "unchanged 3 times" in sup.causes[0]
    assert cycle(8) == frozenset()  # counting again: the cause is gone


def test_a_cell_tpdo_that_did_not_arrive_does_not_count_as_unchanged(robot):
    _sup, cycle = _cell_sup(robot, cell_stale_cycles=2, missing_cycles=10)
    cycle(200)
    for _ in range(5):
        assert cycle(200, fresh=False) == frozenset()  # the missing count's business
    assert cycle(200) == frozenset()  # one repeat of the fresh ones
    assert cycle(200) == {"cell_stale"}


def test_a_cell_that_wraps_its_counter_is_not_frozen(robot):
    _sup, cycle = _cell_sup(robot, cell_stale_cycles=1)
    for c in (254, 255, 0, 1):
        assert cycle(c) == frozenset()


def test_without_a_counter_only_the_status_says_frozen(robot):
    sup, cycle = _cell_sup(robot, cell_stale_cycles=1)
    for _ in range(5):
        assert cycle(None) == frozenset()
    assert cycle(None, cell_frozen=True) == {FaultKind.CELL_STALE}
    assert len(sup.causes) == 1 and "its status" in sup.causes[0]  # the status, not the counter


def test_the_cell_status_bits_fault_in_the_same_cycle(robot):
    sup, cycle = _cell_sup(robot)
    assert cycle(1, cell_overload=True) == {FaultKind.CELL_OVERLOAD}
    assert len(sup.causes) == 1
    assert cycle(2) == frozenset()
    assert cycle(3, cell_frozen=True) == {"cell_stale"}


@pytest.mark.parametrize(
    ("force", "fault"), [(-1.0, False), (-1.0 - 1e-9, True), (-0.999, False), (0.0, False)]
)
def test_a_pulled_cell_below_minus_tension_force_is_a_fault(robot, force, fault):
    from hpfc_hil.config.service import SupervisorLimits  # noqa: PLC0415

    assert SupervisorLimits().tension_force == 1.0
    sup, cycle = _cell_sup(robot)
    assert cycle(1, force=force) == ({"cell_tension"} if fault else frozenset())
    if fault:
        assert len(sup.causes) == 1 and f"{force:.2f} N" in sup.causes[0]


def test_tension_beyond_the_collision_force_is_a_collision(robot):
    _sup, cycle = _cell_sup(robot)
    assert cycle(1, force=-30.5) == {"collision"}


def test_the_recovery_bound_holds_on_the_lower_side_of_the_box_too(robot):
    """The tip below y = -0.40 m (mirror of the +y case): the excess is lo - y there."""
    from hpfc_base.kinematics import PlanarArm3  # noqa: PLC0415
    from hpfc_hil.loop.supervisor import CycleInput, Request, Supervisor  # noqa: PLC0415

    arm = PlanarArm3.from_lengths(robot.links.lengths)
    sup = Supervisor(robot, arm.ik_closed_form((0.45, 0.0, 0.0), "up"))

    def at(y: float) -> None:
        sup.begin_cycle()
        q = arm.ik_closed_form((0.1, y, -1.2), "down")
        sup.end_cycle(CycleInput(q, (0.0,) * 3, 0.0, (True,) * 4), (0.0,) * 3)

    at(-0.41)
    assert sup.mode.value == "fault"
    assert sup.submit(Request("fault_reset")).ok
    at(-0.41)
    assert sup.recovering and sup.mode.value == "idle"
    at(-0.414)  # 4 mm further out than the 10 mm it was at: inside the margin
    assert sup.mode.value == "idle"
    at(-0.416)  # 6 mm further: a fault
    assert sup.mode.value == "fault" and sup.fault_kinds == {FaultKind.WORKSPACE}
    assert "while recovering" in sup.fault_reason
