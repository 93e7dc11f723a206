"""Boundaries (issue 11): every limit at its value, one step inside and one step outside.

"One step" is one cycle or one count for integers, and the next representable float
(``math.nextafter``) for reals, so that ``<`` written for ``<=`` (or ``>`` for ``>=``)
and an off-by-one in a counter fail a test. Limits are stated as literals from the
configuration's documentation (config/*.yaml comments, docstrings) and the standards
they come from, not read back from the code's metadata.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import struct

import can
import pytest
from bus_helpers import bring_up, buses, emulator

from drivers.arm_io import ArmIO
from drivers.bus_config import BusConfig, load_bus
from hpfc_base.schema import parse_yaml
from hpfc_hil.config import ConfigError, ControllerConfig, RobotConfig, build, default_config_dir
from hpfc_hil.config.service import ServiceConfig
from hpfc_hil.control.pfc import design_pfc
from hpfc_hil.loop.faults import FaultKind
from hpfc_hil.loop.supervisor import CycleInput, Mode, Request, Supervisor, SupervisorLimits
from hpfc_hil.paper import q0_reference
from sim_bus.devices import EmulatedDrive
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant

OK = (True, True, True, True)
#: the paper's Section IV: τ_limit per joint [N m]
PAPER_TORQUE_LIMITS = (20.736, 20.736, 12.672)


def up(x: float) -> float:
    return math.nextafter(x, math.inf)


def down(x: float) -> float:
    return math.nextafter(x, -math.inf)


# --- supervisor -----------------------------------------------------------------------------


def make_sup(robot, ctrl_cfg, **limits) -> Supervisor:
    return Supervisor(robot, q0_reference(robot, ctrl_cfg.ik.elbow), SupervisorLimits(**limits))


def at_rest(s: Supervisor, **kw) -> CycleInput:
    return CycleInput(**{"q": s.q0_ref, "dq": (0.0, 0.0, 0.0), "force": 0.0, "fresh": OK, **kw})


def cycle(s: Supervisor, n: int = 1, tau=(0.0, 0.0, 0.0), **kw):
    out = None
    for _ in range(n):
        s.begin_cycle()
        out = s.end_cycle(at_rest(s, **kw), tau)
    return out


def in_position(s: Supervisor) -> None:
    """Position mode applied and settled for settle_cycles."""
    assert s.submit(Request("position")).ok
    cycle(s, s.limits.settle_cycles)
    assert s.mode == Mode.POSITION


def force_on_refused(s: Supervisor, fx: float = 2.0) -> bool:
    v = s.submit(Request("force_on", (fx,)))
    if v.ok:
        with s._lock:  # take it back out: the test only asks whether it was accepted
            s._queue.clear()
    return not v.ok


@pytest.mark.parametrize("n", [1, 2, 5, 200])
def test_force_on_is_refused_at_settle_cycles_minus_1_and_accepted_at_settle_cycles(robot, ctrl_cfg, n):
    """After the position request applies, each settled cycle counts one; force_on waits
    for exactly settle_cycles of them. Catches ``<=`` for ``<`` in the gate (accepted one
    cycle late) and a count that starts at 1 (accepted one cycle early)."""
    s = make_sup(robot, ctrl_cfg, settle_cycles=n)
    assert s.submit(Request("position")).ok
    s.begin_cycle()  # the position applies; nothing settled yet
    assert force_on_refused(s)
    for k in range(1, n + 1):
        s.end_cycle(at_rest(s), (0.0, 0.0, 0.0))  # settled cycle k
        assert force_on_refused(s) == (k < n), k
        s.begin_cycle()


def test_one_unsettled_cycle_restarts_the_settle_count(robot, ctrl_cfg):
    """settle_cycles − 1 settled, one off by 0.01 rad, settle_cycles − 1 settled again: still
    refused; one more: accepted. Catches a count that is not reset (a sum, not a run)."""
    n = 5
    s = make_sup(robot, ctrl_cfg, settle_cycles=n)
    assert s.submit(Request("position")).ok
    cycle(s, n - 1)
    q = s.q0_ref
    cycle(s, 1, q=(q[0] + 0.01, q[1], q[2]))  # 5 settle tolerances off, inside the workspace
    assert s.mode == Mode.POSITION
    cycle(s, n - 1)
    assert force_on_refused(s)
    cycle(s, 1)
    assert not force_on_refused(s)


TOL = 2.0**-9
REF = (0.5, -1.0, 0.75)  #: binary fractions: q − q_ref is computed exactly


@pytest.mark.parametrize(
    "joint, q, settled",
    [
        (0, REF[0] + TOL, False),  # |q − q_ref| = settle_tolerance exactly: not "<"
        (0, down(REF[0] + TOL), True),
        (2, REF[2] - TOL, False),
        (2, up(REF[2] - TOL), True),
    ],
)
def test_settled_needs_the_joint_error_strictly_below_settle_tolerance(robot, ctrl_cfg, joint, q, settled):
    """A joint reference of binary fractions (0.5, −1, 0.75) and settle_tolerance 2⁻⁹
    make |q − q_ref| exactly the tolerance; the next float toward q_ref is inside.
    Catches ``<=`` for ``<`` on the tolerance."""
    s = make_sup(robot, ctrl_cfg, settle_cycles=1, settle_tolerance=TOL)
    assert s.submit(Request("joint", REF)).ok
    qs = list(REF)
    qs[joint] = q
    if not settled:
        assert abs(q - REF[joint]) == TOL
    cycle(s, 1, q=tuple(qs))
    assert force_on_refused(s) != settled


@pytest.mark.parametrize("dq, settled", [(2.0**-6, False), (down(2.0**-6), True), (-(2.0**-6), False)])
def test_settled_needs_every_joint_slower_than_settle_velocity(robot, ctrl_cfg, dq, settled):
    """|q̇| = settle_velocity (2⁻⁶ rad/s) exactly is not slow; the next float below is.
    Catches ``<=`` for ``<`` on the velocity."""
    s = make_sup(robot, ctrl_cfg, settle_cycles=1, settle_velocity=2.0**-6)
    assert s.submit(Request("position")).ok
    cycle(s, 1, dq=(0.0, dq, 0.0))
    assert force_on_refused(s) != settled


@pytest.mark.parametrize("node", [0, 1, 2, 3])
@pytest.mark.parametrize("n", [1, 3, 7])
def test_a_tpdo_missing_missing_cycles_in_a_row_faults_and_one_cycle_fewer_does_not(robot, ctrl_cfg, node, n):
    """Node's TPDO absent for missing_cycles − 1 cycles: no fault; the missing_cycles-th:
    fault, naming the node and the count. Catches ``>`` for ``>=`` (one cycle late) and
    a counter that starts at 1 (one cycle early)."""
    s = make_sup(robot, ctrl_cfg, missing_cycles=n)
    fresh = tuple(i != node for i in range(4))
    cycle(s, n - 1, fresh=fresh)
    assert s.mode == Mode.IDLE
    cycle(s, 1, fresh=fresh)
    name = "load cell" if node == 3 else f"drive {node + 1}"
    assert s.mode == Mode.FAULT and s.fault_kinds == {FaultKind.TPDO_MISSING}
    assert name in s.fault_reason and f"{n} cycles" in s.fault_reason


def test_a_tpdo_that_arrives_restarts_the_missing_count(robot, ctrl_cfg):
    """missing_cycles − 1 missing, one fresh, missing_cycles − 1 missing: no fault.
    Catches a count of missing cycles in total instead of in a row."""
    s = make_sup(robot, ctrl_cfg, missing_cycles=3)
    gap = (True, False, True, True)
    cycle(s, 2, fresh=gap)
    cycle(s, 1)
    cycle(s, 2, fresh=gap)
    assert s.mode == Mode.IDLE


@pytest.mark.parametrize("n", [1, 2, 5])
def test_overrun_limit_overruns_in_a_row_fault_and_one_fewer_does_not(robot, ctrl_cfg, n):
    """Catches ``>`` for ``>=`` on overrun_limit, or a run that starts at 1."""
    s = make_sup(robot, ctrl_cfg, overrun_limit=n)
    cycle(s, n - 1, overrun=True)
    assert s.mode == Mode.IDLE
    cycle(s, 1, overrun=True)
    assert s.mode == Mode.FAULT and s.fault_kinds == {FaultKind.OVERRUNS}
    assert f"{n} deadline overruns" in s.fault_reason


def test_an_on_time_cycle_breaks_the_overrun_run(robot, ctrl_cfg):
    """4 overruns, 1 on time, 4 overruns with overrun_limit 5: no fault. Catches a total
    instead of a run."""
    s = make_sup(robot, ctrl_cfg, overrun_limit=5)
    cycle(s, 4, overrun=True)
    cycle(s, 1)
    cycle(s, 4, overrun=True)
    assert s.mode == Mode.IDLE


@pytest.mark.parametrize("n", [1, 5, 17])
def test_a_stall_of_missed_limit_deadlines_faults_and_one_fewer_does_not(robot, ctrl_cfg, n):
    """One stall that skipped missed_limit − 1 deadlines: no fault (and two of them: no
    fault either, the limit is per stall); missed_limit: fault. Catches ``>`` for ``>=``."""
    s = make_sup(robot, ctrl_cfg, missed_limit=n, overrun_limit=1000)
    if n > 1:
        cycle(s, 1, missed=n - 1)
        cycle(s, 1)
        cycle(s, 1, missed=n - 1)
        assert s.mode == Mode.IDLE
    cycle(s, 1, missed=n)
    assert s.mode == Mode.FAULT and s.fault_kinds == {FaultKind.OVERRUNS}
    assert f"{n} deadlines missed" in s.fault_reason


@pytest.mark.parametrize("c", [1, 10])
def test_an_overrun_fault_can_be_reset_after_exactly_overrun_clear_cycles_on_time(robot, ctrl_cfg, c):
    """After the fault, overrun_clear_cycles − 1 on-time cycles: the cause is still there
    (fault_reset refused); one more: accepted. Catches ``>`` for ``>=``."""
    s = make_sup(robot, ctrl_cfg, overrun_limit=2, overrun_clear_cycles=c)
    cycle(s, 2, overrun=True)
    assert s.mode == Mode.FAULT
    cycle(s, c - 1)
    v = s.submit(Request("fault_reset"))
    assert not v.ok and "the cause is still present" in v.error, v.error
    if c > 1:
        assert "1 more on-time cycles needed" in v.error
    cycle(s, 1)
    assert s.submit(Request("fault_reset")).ok


@pytest.mark.parametrize(
    "force, fault",
    [(30.0, False), (up(30.0), True), (-30.0, False), (down(-30.0), True), (down(30.0), False)],
)
def test_a_force_above_collision_force_faults_and_one_exactly_at_it_does_not(robot, ctrl_cfg, force, fault):
    """ "|F| above this → fault" (service.yaml): |F| = 30 N is not above. Catches ``>=``
    for ``>`` and a one-sided check (−F not tested). The tension check (−F above
    ``tension_force``) is set out of the way: it has its own boundary test."""
    s = make_sup(robot, ctrl_cfg, collision_force=30.0, tension_force=1000.0)
    cycle(s, 1, force=force)
    assert (s.mode == Mode.FAULT) == fault


@pytest.mark.parametrize(
    "fx, ok", [(20.0, True), (up(20.0), False), (0.0, False), (up(0.0), True), (-1.0, False)]
)
def test_force_on_accepts_fx_in_0_exclusive_to_max_force_reference_inclusive(robot, ctrl_cfg, fx, ok):
    """The accepted range (0, 20] N. Catches ``<`` for ``<=`` at the top and ``>=`` for
    ``>`` at 0 (a zero reference would give K_f at its floor and x̃ = 0)."""
    s = make_sup(robot, ctrl_cfg, settle_cycles=1, max_force_reference=20.0)
    in_position(s)
    assert force_on_refused(s, fx) != ok


@pytest.mark.parametrize("size, third_ok", [(3, True), (2, False)])
def test_the_request_queue_holds_exactly_request_queue_requests(robot, ctrl_cfg, size, third_ok):
    """Three requests that do not replace each other (force_on, joint, workspace): the
    third is accepted with request_queue 3 and answered busy with 2. Catches ``>`` for
    ``>=`` on the queue length."""
    s = make_sup(robot, ctrl_cfg, settle_cycles=1, request_queue=size)
    in_position(s)
    assert s.submit(Request("force_on", (2.0,))).ok
    assert s.submit(Request("joint", (0.5, -1.0, 0.75))).ok
    v = s.submit(Request("workspace", (0.4, 0.0, 0.0)))
    assert v.ok == third_ok, v.error
    assert s.queued == min(3, size)
    if not third_ok:
        assert "busy: 2 requests are waiting" in v.error


@pytest.mark.parametrize(
    "q, ok, name",
    [
        ((0.0, 2.9, -2.9), True, ""),  # on both limits of robot.yaml: [-2.9, 2.9] rad
        ((0.0, up(2.9), -2.9), False, "q2"),
        ((0.0, 2.9, down(-2.9)), False, "q3"),
    ],
)
def test_a_joint_reference_on_the_joint_limit_is_accepted_and_the_next_float_out_refused(
    robot, ctrl_cfg, q, ok, name
):
    """Catches ``<`` for ``<=`` on the joint limits."""
    s = make_sup(robot, ctrl_cfg)
    v = s.submit(Request("joint", q))
    assert v.ok == ok, v.error
    if not ok:
        assert f"joint: {name} = " in v.error


@pytest.mark.parametrize(
    "X, ok, name",
    [
        ((0.1, 0.4, 1.5708), True, ""),  # y and φ on the box's upper edges (robot.yaml)
        ((0.1, up(0.4), 1.5708), False, "y"),
        ((0.1, 0.4, up(1.5708)), False, "phi"),
        ((-0.05, 0.2, 1.5708), True, ""),  # x on the lower edge
        ((down(-0.05), 0.2, 1.5708), False, "x"),
    ],
)
def test_a_workspace_reference_on_the_box_edge_is_accepted_and_the_next_float_out_refused(
    robot, ctrl_cfg, X, ok, name
):
    """Catches ``<`` for ``<=`` on the workspace box."""
    s = make_sup(robot, ctrl_cfg, settle_cycles=1)
    in_position(s)
    v = s.submit(Request("workspace", X))
    assert v.ok == ok, v.error
    if not ok:
        assert f"workspace: {name} = " in v.error


def test_the_supervisor_passes_torques_at_tau_limit_and_clips_beyond_to_exactly_tau_limit(robot, ctrl_cfg):
    """τ_limit = 20.736, 20.736, 12.672 N m (the paper): at the limit unchanged, one float
    beyond (either sign) and far beyond: exactly ±τ_limit. Catches a clip to the wrong
    joint's limit, a one-sided clip or clipping at a scaled limit."""
    assert robot.torque_limits == PAPER_TORQUE_LIMITS
    s = make_sup(robot, ctrl_cfg, settle_cycles=1)
    in_position(s)
    L = PAPER_TORQUE_LIMITS
    assert cycle(s, 1, tau=L) == L
    assert cycle(s, 1, tau=(-L[0], -L[1], -L[2])) == (-L[0], -L[1], -L[2])
    assert cycle(s, 1, tau=(up(L[0]), down(-L[1]), 1e9)) == (L[0], -L[1], L[2])
    inside = (down(L[0]), up(-L[1]), down(L[2]))
    assert cycle(s, 1, tau=inside) == inside


# --- heartbeats and the drives' watchdogs -----------------------------------------------------

NODES = (1, 2, 3, 10)


@pytest.mark.parametrize("period_ms, misses", [(100, 3), (7, 2)])
def test_the_master_loses_a_node_one_cycle_after_heartbeat_misses_periods_not_before(period_ms, misses):
    """bus.yaml: "a node silent for this many periods is lost"; ArmIO.lost_nodes: lost when
    its heartbeat is *older than* period × misses cycles (1 ms each). Last beats at cycle 1:
    still there at cycle 1 + limit, lost at 2 + limit. Catches ``>=`` for ``>`` (lost one
    cycle early) and a limit of period × (misses − 1)."""
    cfg = dataclasses.replace(load_bus(), heartbeat_period_ms=period_ms, heartbeat_misses=misses)
    limit = period_ms * misses
    with buses(2) as (mbus, dev):
        io = ArmIO(mbus, cfg)
        assert io.lost_nodes() == NODES  # never heard from
        io.sync()
        for n in NODES:
            dev.send(can.Message(arbitration_id=0x700 + n, data=b"\x05", is_extended_id=False))
        io.read()
        assert io.lost_nodes() == ()
        for _ in range(limit):
            io.sync()
            io.read()
        assert io.cycle == 1 + limit and io.lost_nodes() == ()
        io.sync()
        io.read()
        assert io.lost_nodes() == NODES


def _enabled(robot, cfg, mbus, ebus):
    plant = RigidArmPlant(robot, PlantOptions(wall_x=None))
    emu = emulator(ebus, cfg, plant)
    bring_up(mbus, emu, cfg)
    return ArmIO(mbus, cfg), emu


def _step(io, emu, rpdo: bool = True):
    io.sync()
    emu.service()
    r = io.read()
    if rpdo:
        io.write((0.0, 0.0, 0.0))
    return r


def test_a_drive_faults_on_the_first_sync_beyond_its_heartbeat_consumer_time_not_before(robot):
    """0x1016:1 = 300 ms (3 × 100 ms). Master heartbeat before SYNC 1, then silence: at
    SYNC 300 the drives are still enabled (300 ms is within the consumer time), at SYNC
    301 they fault with EMCY 0x8130. Catches ``>=`` for ``>`` in the consumer (one cycle
    early) and a consumer time of one period."""
    cfg = load_bus()
    with buses(2) as (mbus, ebus):
        io, emu = _enabled(robot, cfg, mbus, ebus)
        io.heartbeat()
        emcy = []
        for _ in range(300):
            emcy += _step(io, emu).emcy
        assert emcy == []
        assert emu.cycle == 300 and all(d.sm.torque_enabled for d in emu.drives)
        r = _step(io, emu)  # SYNC 301
        assert not any(d.sm.torque_enabled for d in emu.drives)
        assert sorted((e.node_id, e.code) for e in r.emcy) == [(1, 0x8130), (2, 0x8130), (3, 0x8130)]


def test_a_master_heartbeat_exactly_at_the_consumer_time_keeps_the_drives_enabled(robot):
    """Heartbeats 300 cycles apart (age 300 at the SYNC before each): never a fault.
    Catches ``>=`` for ``>``."""
    cfg = load_bus()
    with buses(2) as (mbus, ebus):
        io, emu = _enabled(robot, cfg, mbus, ebus)
        io.heartbeat()
        for k in range(1, 601):
            _step(io, emu)
            if k % 300 == 0:
                io.heartbeat()
        assert all(d.sm.torque_enabled for d in emu.drives)


@pytest.mark.parametrize("timeout", [10, 1])
def test_a_drive_faults_after_rpdo_timeout_cycles_syncs_without_an_rpdo_not_before(robot, timeout):
    """bus.yaml: "a drive that gets no RPDO for this many SYNCs disables itself". The last
    RPDO is latched at SYNC 3; the SYNCs 4 … 3 + timeout bring nothing: fault at SYNC
    3 + timeout (EMCY 0x8250), enabled at SYNC 2 + timeout. With timeout 1 every cycle
    needs its RPDO. Catches ``>=`` for ``>`` (one SYNC early) and an age counted from the
    wrong SYNC."""
    cfg = dataclasses.replace(load_bus(), rpdo_timeout_cycles=timeout)
    with buses(2) as (mbus, ebus):
        io, emu = _enabled(robot, cfg, mbus, ebus)
        io.heartbeat()
        for _ in range(2):
            _step(io, emu)  # RPDOs sent after SYNC 1 and 2: latched at SYNC 2 and 3
        for _ in range(timeout):  # SYNC 3 … 2 + timeout
            _step(io, emu, rpdo=False)
        assert all(d.sm.torque_enabled for d in emu.drives), emu.cycle
        r = _step(io, emu, rpdo=False)  # SYNC 3 + timeout
        assert emu.cycle == 3 + timeout
        assert not any(d.sm.torque_enabled for d in emu.drives)
        assert sorted((e.node_id, e.code) for e in r.emcy) == [(1, 0x8250), (2, 0x8250), (3, 0x8250)]


# --- configuration bounds, loaded through the schema ------------------------------------------

_FILES = {
    RobotConfig: "robot.yaml",
    BusConfig: "bus.yaml",
    ServiceConfig: "service.yaml",
    ControllerConfig: "controller.yaml",
}
TINY = up(0.0)  #: the smallest positive float


def _set(data: dict, path: str, value) -> None:
    keys = [int(k) if k.isdigit() else k for k in path.replace("[", ".").replace("]", "").split(".")]
    node = data
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value


#: (config, {path: value}, accepted) — the bound of each field as its documentation states it
CONFIG_CASES = [
    # robot.yaml
    (RobotConfig, {"sample_time": 0.0}, False),  # T_s > 0
    (RobotConfig, {"sample_time": TINY}, True),
    (RobotConfig, {"sample_time": 1e-9}, True),
    (RobotConfig, {"sample_time": 0.1}, True),  # ≤ 0.1 s
    (RobotConfig, {"sample_time": up(0.1)}, False),
    (RobotConfig, {"torque_limits[0]": 0.0}, False),  # τ_limit > 0 (the PFC interval is never empty)
    (RobotConfig, {"torque_limits[2]": TINY}, True),
    (RobotConfig, {"torque_limits[1]": 1e4}, True),
    (RobotConfig, {"torque_limits[1]": up(1e4)}, False),
    (RobotConfig, {"links.lengths[1]": 0.0}, False),
    (RobotConfig, {"links.lengths[1]": TINY}, True),
    (RobotConfig, {"links.motor_masses[0]": 0.0}, True),  # ≥ 0: a motor may be massless
    (RobotConfig, {"links.motor_masses[0]": -TINY}, False),
    (RobotConfig, {"nominal_inertia[2]": 0.0}, False),
    (RobotConfig, {"nominal_inertia[2]": TINY}, True),
    (RobotConfig, {"joint_limits.lower[0]": -6.3}, True),
    (RobotConfig, {"joint_limits.lower[0]": down(-6.3)}, False),
    (RobotConfig, {"joint_limits.upper[1]": -2.9}, False),  # upper > lower
    (RobotConfig, {"joint_limits.upper[1]": up(-2.9)}, True),
    (RobotConfig, {"workspace_limits.y[1]": -0.4}, False),  # max > min
    (RobotConfig, {"workspace_limits.y[1]": up(-0.4)}, True),
    # bus.yaml: CiA 301 node ids 1-127, 11-bit COB-IDs, UNSIGNED16 heartbeat times
    (BusConfig, {"drives[0].node_id": 0}, False),
    (BusConfig, {"drives[0].node_id": 127, "master_node_id": 126}, True),
    (BusConfig, {"drives[0].node_id": 128, "master_node_id": 126}, False),
    (BusConfig, {"master_node_id": 127}, True),
    (BusConfig, {"master_node_id": 128}, False),
    (BusConfig, {"load_cell.node_id": 0}, False),
    (BusConfig, {"sync_cob_id": 0}, False),  # 0x000 is NMT
    (BusConfig, {"sync_cob_id": 1}, True),
    (BusConfig, {"sync_cob_id": 0x7FF}, True),
    (BusConfig, {"sync_cob_id": 0x800}, False),
    (BusConfig, {"shared_rpdo_cob_id": 0x7FF}, True),
    (BusConfig, {"shared_rpdo_cob_id": 0x800}, False),
    (BusConfig, {"heartbeat_period_ms": 0}, False),
    (BusConfig, {"heartbeat_period_ms": 1}, True),
    (BusConfig, {"heartbeat_period_ms": 65535}, True),
    (BusConfig, {"heartbeat_period_ms": 65536}, False),
    (BusConfig, {"heartbeat_misses": 0}, False),
    (BusConfig, {"heartbeat_misses": 1}, True),
    (BusConfig, {"bitrate": 9_999}, False),
    (BusConfig, {"bitrate": 10_000}, True),
    (BusConfig, {"bitrate": 1_000_000}, True),  # classical CAN: at most 1 Mbit/s
    (BusConfig, {"bitrate": 1_000_001}, False),
    (BusConfig, {"rpdo_timeout_cycles": 0}, False),
    (BusConfig, {"rpdo_timeout_cycles": 1}, True),
    (BusConfig, {"drives[1].max_torque_permille": 0}, False),
    (BusConfig, {"drives[1].max_torque_permille": 1}, True),
    (BusConfig, {"drives[1].max_torque_permille": 32767}, True),  # 0x6071 is INTEGER16
    (BusConfig, {"drives[1].max_torque_permille": 32768}, False),
    (BusConfig, {"drives[0].gear_ratio": 0.0}, False),
    (BusConfig, {"drives[0].gear_ratio": TINY}, True),
    (BusConfig, {"drives[0].motor_rated_torque_mnm": 0}, False),
    (BusConfig, {"drives[0].motor_rated_torque_mnm": 1}, True),
    (BusConfig, {"drives[0].encoder_counts_per_motor_rev": 0}, False),
    (BusConfig, {"load_cell.newton_per_count": 0.0}, False),
    (BusConfig, {"load_cell.newton_per_count": TINY}, True),
    (BusConfig, {"load_cell.newton_per_count": 1.0}, True),
    (BusConfig, {"load_cell.newton_per_count": up(1.0)}, False),
    # service.yaml
    (ServiceConfig, {"supervisor.missing_cycles": 0}, False),
    (ServiceConfig, {"supervisor.missing_cycles": 1}, True),
    (ServiceConfig, {"supervisor.missing_cycles": 1000}, True),
    (ServiceConfig, {"supervisor.missing_cycles": 1001}, False),
    (ServiceConfig, {"supervisor.settle_cycles": 0}, False),
    (ServiceConfig, {"supervisor.settle_cycles": 1}, True),
    (ServiceConfig, {"supervisor.overrun_limit": 0}, False),
    (ServiceConfig, {"supervisor.overrun_limit": 1}, True),
    (ServiceConfig, {"supervisor.missed_limit": 0}, False),
    (ServiceConfig, {"supervisor.missed_limit": 1}, True),
    (ServiceConfig, {"supervisor.overrun_clear_cycles": 0}, False),
    (ServiceConfig, {"supervisor.request_queue": 0}, False),
    (ServiceConfig, {"supervisor.request_queue": 1}, True),
    (ServiceConfig, {"supervisor.collision_force": 0.0, "supervisor.max_force_reference": TINY}, False),
    (ServiceConfig, {"supervisor.collision_force": 1e-300, "supervisor.max_force_reference": 1e-301}, True),
    (ServiceConfig, {"supervisor.max_force_reference": 30.0}, False),  # below collision_force (30)
    (ServiceConfig, {"supervisor.max_force_reference": down(30.0)}, True),
    (ServiceConfig, {"supervisor.max_force_reference": 0.0}, False),
    (ServiceConfig, {"supervisor.torque_rate_limit": 0.0}, True),  # 0: off
    (ServiceConfig, {"supervisor.torque_rate_limit": -TINY}, False),
    (ServiceConfig, {"supervisor.settle_tolerance": 0.0}, False),
    (ServiceConfig, {"supervisor.settle_tolerance": 0.5}, True),
    (ServiceConfig, {"supervisor.settle_tolerance": up(0.5)}, False),
    (ServiceConfig, {"supervisor.settle_velocity": 0.0}, False),
    (ServiceConfig, {"supervisor.quick_stop_time": 0.0}, False),
    (ServiceConfig, {"supervisor.quick_stop_time": TINY}, True),
    (ServiceConfig, {"supervisor.quick_stop_time": 10.0}, True),
    (ServiceConfig, {"supervisor.quick_stop_time": up(10.0)}, False),
    (ServiceConfig, {"supervisor.quick_stop_damping[1]": 0.0}, True),
    (ServiceConfig, {"supervisor.quick_stop_damping[1]": -TINY}, False),
    (ServiceConfig, {"realtime.read_timeout_us": 49}, False),  # "50-950" (service.yaml)
    (ServiceConfig, {"realtime.read_timeout_us": 50}, True),
    (ServiceConfig, {"realtime.read_timeout_us": 950}, True),
    (ServiceConfig, {"realtime.read_timeout_us": 951}, False),
    (ServiceConfig, {"realtime.fifo_priority": 0}, True),  # 0: leave it; SCHED_FIFO is 1-99
    (ServiceConfig, {"realtime.fifo_priority": -1}, False),
    (ServiceConfig, {"realtime.fifo_priority": 99}, True),
    (ServiceConfig, {"realtime.fifo_priority": 100}, False),
    (ServiceConfig, {"fault_dumps_keep": 0}, False),
    (ServiceConfig, {"fault_dumps_keep": 1}, True),
    # controller.yaml
    (ControllerConfig, {"force.lowpass_time_constant": 0.0}, False),
    (ControllerConfig, {"force.lowpass_time_constant": TINY}, True),
    (ControllerConfig, {"force.gain_floor": 0.0}, False),  # K_f never reaches 0
    (ControllerConfig, {"force.gain_floor": TINY}, True),
    (ControllerConfig, {"hpfc.pinv_rcond": 1.0}, False),  # < 1
    (ControllerConfig, {"hpfc.pinv_rcond": down(1.0)}, True),
    (ControllerConfig, {"hpfc.pinv_rcond": 0.0}, False),
    (ControllerConfig, {"drac.pinv_rcond": 1.0}, False),
    (ControllerConfig, {"idob.poles[0]": 0.0}, False),  # poles < 0: a pole at 0 is not stable
    (ControllerConfig, {"idob.poles[0]": -TINY}, True),
    (ControllerConfig, {"idob.poles[8]": -5000.0}, True),
    (ControllerConfig, {"idob.poles[8]": down(-5000.0)}, False),
    (ControllerConfig, {"pfc.t_ref[0]": 0.01}, True),
    (ControllerConfig, {"pfc.t_ref[0]": down(0.01)}, False),
    (ControllerConfig, {"pfc.t_ref[2]": 60.0}, True),
    (ControllerConfig, {"pfc.t_ref[2]": up(60.0)}, False),
    (ControllerConfig, {"pfc.coincidence_points": 0}, False),
    (ControllerConfig, {"pfc.coincidence_points": 1}, True),
    (ControllerConfig, {"pfc.coincidence_points": 3}, True),
    (ControllerConfig, {"pfc.coincidence_points": 4}, False),
    (ControllerConfig, {"ik.damping_bias": 0.0}, True),
    (ControllerConfig, {"ik.damping_bias": -TINY}, False),
]


def _case_id(case) -> str:
    cls, changes, ok = case
    what = ", ".join(f"{k}={v!r}" for k, v in changes.items())
    return f"{_FILES[cls].removesuffix('.yaml')}: {what} {'accepted' if ok else 'refused'}"


@pytest.fixture(scope="module")
def shipped() -> dict:
    return {cls: parse_yaml((default_config_dir() / name).read_text()) for cls, name in _FILES.items()}


@pytest.mark.parametrize("case", CONFIG_CASES, ids=[_case_id(c) for c in CONFIG_CASES])
def test_a_config_value_on_its_bound_is_accepted_or_refused_as_documented(shipped, case):
    """The shipped file with one value (or a pair that must move together) set exactly
    on, or one step past, its documented bound, loaded through ``schema.build``. Catches a
    bound declared ``ge`` where the doc says ``> 0`` (0 accepted), ``gt`` for ``≥``, a
    bound off by one, or Bounds.contains with ``<`` / ``<=`` exchanged."""
    cls, changes, ok = case
    data = copy.deepcopy(shipped[cls])
    for path, value in changes.items():
        _set(data, path, value)
    if ok:
        build(cls, data)
        return
    with pytest.raises(ConfigError) as e:
        build(cls, data)
    err = str(e.value)
    assert any(path.split(".")[-1].split("[")[0] in err for path in changes), err


def test_the_shipped_files_load_unchanged(shipped):
    """The base of the table above is valid: every refusal there is the changed value's."""
    for cls, data in shipped.items():
        build(cls, copy.deepcopy(data))


# --- torque clamps: master and drive ----------------------------------------------------------

#: one ‰ of 0x6076 at the joint: 0.144 N m × 100 / 1000 on q1, q2; 0.088 × 100 / 1000 on q3
NM_PER_PERMILLE = (0.0144, 0.0144, 0.0088)
MAX_PERMILLE = 1440  #: 0x6072 in bus.yaml: 1440 ‰ = the paper's τ_limit


@pytest.mark.parametrize(
    "permille, sent",
    [
        ((1440, -1440, 1440), (1440, -1440, 1440)),  # exactly at 0x6072
        ((1441, -1441, 1441), (1440, -1440, 1440)),  # one ‰ beyond
        ((1439, -1439, 1439), (1439, -1439, 1439)),  # one ‰ inside
        ((100000, -100000, 0), (1440, -1440, 0)),
    ],
)
def test_the_master_clamps_the_target_torque_at_0x6072_per_mille_before_sending(permille, sent):
    """Joint torques of whole ‰ (20.736 N m = 1440 ‰ on q1; 12.672 N m on q3): the RPDO
    carries exactly ±1440 beyond, the value itself up to it. Catches a master clamp at
    the wrong value or only on one side."""
    cfg = load_bus()
    tau = tuple(p * k for p, k in zip(permille, NM_PER_PERMILLE, strict=True))
    with buses(2) as (mbus, dev):
        io = ArmIO(mbus, cfg)
        assert io.write(tau) == sent
        msg = dev.recv(1.0)
    assert msg.arbitration_id == 0x200 and struct.unpack("<hhh", msg.data) == sent


@pytest.mark.parametrize(
    "target, applied",
    [
        ((1441, -1441, 1439), (1440, -1440, 1439)),
        ((1440, -1440, -1439), (1440, -1440, -1439)),
        ((32767, -32768, 0), (1440, -1440, 0)),
    ],
)
def test_the_emulated_drive_clamps_a_raw_rpdo_beyond_0x6072_to_exactly_the_max(robot, target, applied):
    """Raw shared-RPDO frames straight onto the bus (the master's own clamp bypassed):
    the drives latch at the next SYNC exactly ±0x6072 = ±1440 ‰ beyond it, the value
    itself one ‰ inside, and report it as torque actual (1440 ‰ = 20.736 N m on q1).
    Catches a device clamp at 0x6072 × 10 — invisible through the master, which clamps
    first — and a one-sided device clamp."""
    cfg = load_bus()
    with buses(3) as (mbus, ebus, raw):
        io, emu = _enabled(robot, cfg, mbus, ebus)
        io.heartbeat()
        _step(io, emu, rpdo=False)
        raw.send(can.Message(arbitration_id=0x200, data=struct.pack("<hhh", *target), is_extended_id=False))
        _step(io, emu, rpdo=False)  # latched at this SYNC
        assert tuple(d.applied_permille for d in emu.drives) == applied
        r = _step(io, emu, rpdo=False)  # torque actual sampled at the next SYNC
    want = tuple(a * k for a, k in zip(applied, NM_PER_PERMILLE, strict=True))
    assert r.torque_actual == pytest.approx(want, rel=1e-12)


def _factory_drive() -> EmulatedDrive:
    """An emulated drive with its factory RPDO1 (controlword + target torque, 4 bytes),
    CST set and 0x6072 = 1440 written as an SDO download would, then enabled by RPDO."""
    drive = EmulatedDrive(load_bus().drives[0], serial=1)
    drive.store.set_data(0x6060, 0, bytes([10]))
    drive.store.set_data(0x6072, 0, struct.pack("<H", MAX_PERMILLE))
    for cw in (0x06, 0x07, 0x0F):
        assert drive.receive_rpdo(struct.pack("<Hh", cw, 0))
    assert drive.sm.torque_enabled
    return drive


@pytest.mark.parametrize(
    "target, applied",
    [
        (1440, 1440),
        (1441, 1440),
        (1439, 1439),
        (-1440, -1440),
        (-1441, -1440),
        (-1439, -1439),
        (32767, 1440),
        (-32768, -1440),
    ],
)
def test_receive_rpdo_then_latch_clamps_at_0x6072_on_both_sides(target, applied):
    """EmulatedDrive.receive_rpdo / latch on their own: ±1440 ‰ at and beyond 0x6072,
    unchanged one ‰ inside. Catches ``min``/``max`` exchanged, a clamp at ×10, a
    one-sided clamp."""
    drive = _factory_drive()
    assert drive.receive_rpdo(struct.pack("<Hh", 0x0F, target))
    assert drive.latch() == applied
    assert drive.store[0x6077, 0] == applied


def test_a_drive_that_is_not_enabled_latches_zero_whatever_the_target():
    """ "zero unless operation is enabled": after disable operation (0x07) a 1000 ‰ target
    latches 0. Catches a latch that ignores the state."""
    drive = _factory_drive()
    assert drive.receive_rpdo(struct.pack("<Hh", 0x07, 1000))
    assert drive.latch() == 0


# --- the PFC design's lower limit of T_ref ------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 3])
def test_design_pfc_accepts_t_ref_exactly_2_n_t_s(n):
    """docs/method.md: "T_ref ≥ 2 n T_s" — the bound itself is accepted (h_1 = 2)."""
    d = design_pfc(2 * n * 1e-3, 1e-3, n)
    assert d.h[0] == 2 and len(set(d.h)) == n


@pytest.mark.parametrize("n", [1, 2, 3])
def test_design_pfc_refuses_a_t_ref_that_gives_h1_below_2(n):
    """T_ref = 1.4 n T_s: h_1 = round(1.4) = 1 — refused, naming the accepted range."""
    with pytest.raises(ValueError, match=rf"accepted: T_ref >= {2 * n * 1e-3:g} s"):
        design_pfc(1.4 * n * 1e-3, 1e-3, n)


def test_design_pfc_refuses_every_t_ref_below_the_2_n_t_s_it_states_as_the_minimum():
    """design_pfc's accepted set is the interval its message states, T_ref >= 2 n T_s: it
    used to check only the rounded h_j and accepted 0.0052 and 0.0055 s (h = (2, 3, 5),
    (2, 3, 6)) while refusing 0.005 s with "accepted: T_ref >= 0.006 s". Found by this
    test, fixed (unreachable from controller.yaml, t_ref >= 0.01, at T_s = 1 ms)."""
    with pytest.raises(ValueError):
        design_pfc(0.0055, 1e-3, 3)
