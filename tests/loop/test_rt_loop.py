"""The control loop with the supervisor, through the bus: lockstep runs (simulated time)
and a real-time smoke run (no wall-clock assertion)."""

from __future__ import annotations

import os
import re
import sys
import time

import numpy as np
import pytest
from bus_helpers import bring_up, buses, emulator, supervised_lockstep

from drivers.arm_io import ArmIO
from drivers.bus_config import load_bus
from hpfc_hil.control import make_controller
from hpfc_hil.loop import control_loop as rt_loop
from hpfc_hil.loop.control_loop import ControlLoop, RealTimeClock, RealtimeSettings, apply_realtime
from hpfc_hil.loop.faults import FaultKind
from hpfc_hil.loop.supervisor import Mode, Request, Supervisor, SupervisorLimits
from hpfc_hil.paper import q0_reference
from sim_bus.faults import DriveFault, FaultPlan
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant


def _loop(robot, ctrl_cfg, mbus, ebus, plan=None, fault_dir=None, wall_from=3.0):
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=wall_from))
    limits = SupervisorLimits(settle_cycles=200)
    return supervised_lockstep(robot, ctrl_cfg, mbus, ebus, plant, limits, plan, fault_dir)


def test_supervised_sequence_position_then_force(robot, soft_cfg):
    with buses(2) as (mbus, ebus):
        loop, sup, _ = _loop(robot, soft_cfg, mbus, ebus)
        loop.run(10)
        assert sup.mode == Mode.IDLE
        assert sup.submit(Request("position")).ok
        loop.run(3000)
        assert sup.mode == Mode.POSITION
        assert sup.submit(Request("force_on", (2.0,))).ok
        forces = []
        loop.run(  # the adaptive K_f approaches the soft wall, 3 cm away, at 10 mm/s
            8000,
            on_cycle=lambda lp: forces.append(lp.ring.last("force")),
        )
    assert sup.mode == Mode.FORCE
    assert np.mean(forces[-1000:]) == pytest.approx(2.0, abs=0.05)
    assert loop.stats.cycles == 11010 and loop.stats.incomplete_reads == 0


def test_drive_fault_cuts_torque_in_the_same_cycle_and_dumps_the_ring(robot, ctrl_cfg, tmp_path):
    plan = FaultPlan(drive_faults=(DriveFault(2, at_cycle=1500, cause_cycles=100),))
    with buses(2) as (mbus, ebus):
        loop, sup, _ = _loop(robot, ctrl_cfg, mbus, ebus, plan, fault_dir=tmp_path)
        sup.submit(Request("position"))
        sent = []
        loop.run(
            1600, on_cycle=lambda lp: sent.append(lp.ring.vec["tau"][(lp.ring.k - 1) % lp.ring.n].copy())
        )
        assert sup.mode == Mode.FAULT and FaultKind.DRIVE_FAULT in sup.fault_kinds
        assert "drive 2" in sup.fault_reason  # the drive the plan faulted
        # the SYNC of cycle 1500 brought the EMCY: that very cycle's RPDO carried zero torque
        assert (
            np.any(sent[1498] != 0.0) and np.all(sent[1499] == 0.0) and np.all(np.array(sent[1499:]) == 0.0)
        )
        assert not sup.submit(Request("fault_reset")).ok  # the cause lasts 100 cycles
        loop.close()  # the writer thread has written what the loop handed over
        assert len(loop.fault_files) == 1
        assert re.fullmatch(r"fault-\d{8}T\d{6}\.\d{6}Z-cycle1500\.npz", loop.fault_files[0].name)
        dump = np.load(loop.fault_files[0])
        assert len(dump["cycle"]) == 500 and dump["cycle"][-1] == 1500 and dump["mode"][-1] == "fault"
        assert list(dump["cycle"]) == list(range(1001, 1501))


def test_real_time_clock_runs_the_same_loop(robot, ctrl_cfg):
    """A short run on real deadlines with the emulator in a thread; only counts are
    checked (timing here is the VM's, not the code's)."""
    cfg = load_bus()
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    with buses(2) as (mbus, ebus):
        plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_x=None))
        emu = emulator(ebus, cfg, plant)
        bring_up(mbus, emu, cfg)
        th = emu.start_thread()
        try:
            sup = Supervisor(robot, q0)
            loop = ControlLoop(
                ArmIO(mbus, cfg),
                make_controller("proposed", robot, ctrl_cfg),
                sup,
                RealTimeClock(read_timeout=0.02),
            )
            loop.start(q0)
            sup.submit(Request("position"))
            stats = loop.run(300)
        finally:
            emu.stop()
            th.join()
    assert stats.cycles == 300 and 0 <= stats.last100_met <= 100
    assert stats.max_latency_s >= 0.0 and stats.max_compute_s > 0.0


def test_a_stalled_loop_skips_the_missed_deadlines_faults_and_recovers(robot, ctrl_cfg):
    """A 200 ms stall (an injected sleep inside a cycle) on real deadlines: the next wait
    skips the deadlines that passed (counted), the loop resumes on a future deadline — no
    burst: the 100 cycles after the stall take at least 99 periods — the supervisor
    faults on the missed deadlines, and fault_reset works once the loop has been on time.
    Verdicts on counts and lower bounds of time only (the machine may be loaded)."""
    cfg = load_bus()
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    # the cause must clear on a loaded machine too: one on-time cycle is enough here (the
    # clear count itself is tested in test_supervisor); overruns alone never fault
    limits = SupervisorLimits(
        overrun_limit=100_000, missed_limit=5, overrun_clear_cycles=1, missing_cycles=1000
    )
    with buses(2) as (mbus, ebus):
        plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_x=None))
        emu = emulator(ebus, cfg, plant)
        bring_up(mbus, emu, cfg)
        th = emu.start_thread()
        try:
            sup = Supervisor(robot, q0, limits)
            loop = ControlLoop(
                ArmIO(mbus, cfg), make_controller("proposed", robot, ctrl_cfg), sup, RealTimeClock(0.02)
            )
            loop.start(q0)
            loop.run(50)
            time.sleep(0.2)  # the stall: inside a cycle, from the clock's point of view
            t0 = time.monotonic()
            loop.run(100)
            after = time.monotonic() - t0
            st = loop.stats
            assert st.stalls >= 1 and st.max_missed >= 190, st
            assert after >= 99 * loop.period, after  # no backlog run back to back
            assert sup.mode == Mode.FAULT and FaultKind.OVERRUNS in sup.fault_kinds
            # bounded: until one cycle was on time again and the reset took; on a loaded
            # machine a new stall may fault the loop again right after the reset (the same
            # cause, met again): that is retried, anything else fails
            for _ in range(2000):
                if sup.submit(Request("fault_reset")).ok:
                    loop.run(1)
                    if sup.mode == Mode.IDLE:
                        break
                    assert FaultKind.OVERRUNS in sup.fault_kinds, sup.fault_reason
                else:
                    loop.run(1)
            assert sup.mode == Mode.IDLE, sup.fault_reason
            assert loop.clock._k == st.cycles + st.missed  # every deadline: a cycle or counted missed
        finally:
            emu.stop()
            th.join()


def test_realtime_requests_are_refused_cleanly(monkeypatch):
    before = sys.getswitchinterval()

    def denied(*_):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", denied)
    monkeypatch.setattr(os, "sched_setaffinity", denied)

    class NoLock:
        def mlockall(self, flags):
            return -1

    monkeypatch.setattr(rt_loop.ctypes, "CDLL", lambda *a, **k: NoLock())
    try:
        lines = apply_realtime(RealtimeSettings(fifo_priority=80, cpus=(1,), lock_memory=True))
        interval = sys.getswitchinterval()
    finally:
        sys.setswitchinterval(before)
    assert lines[0] == "SCHED_FIFO priority 80: refused (Operation not permitted)"
    assert lines[1] == "CPU affinity [1]: refused (Operation not permitted)"
    assert lines[2].startswith("mlockall: refused")
    assert lines[3] == "GIL switch interval: 100 µs" and interval == pytest.approx(
        1e-4, rel=0.02
    )  # microsecond resolution


def test_quick_stop_brakes_the_arm_on_the_bus_then_cuts_the_torque(robot, ctrl_cfg):
    """A collision (load cell above 1 N while pressing for 0.5 N) with fault_reaction
    quick_stop: from the fault cycle the RPDO carries τ = −D q̂̇ until the arm is at
    rest, then zero torque; the arm ends at rest. The constant K_f = 10 F_x^ref (its 0.2 m/s
    approach makes the collision; the adaptive law's 10 mm/s touches below 1 N)."""
    ctrl_cfg = ctrl_cfg.with_force(law="constant")
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=3.0))
    d = (25.0, 15.0, 8.0)
    limits = SupervisorLimits(
        settle_cycles=200,
        collision_force=1.0,
        max_force_reference=0.5,
        fault_reaction="quick_stop",
        quick_stop_damping=d,
        quick_stop_time=1.0,
    )
    with buses(2) as (mbus, ebus):
        loop, sup, _ = supervised_lockstep(robot, ctrl_cfg, mbus, ebus, plant, limits)
        sup.submit(Request("position"))
        loop.run(3000)
        assert sup.submit(Request("force_on", (0.5,))).ok
        rec: list = []
        loop.run(
            3000,
            on_cycle=lambda lp: rec.append(
                (
                    lp.supervisor.mode,
                    lp.supervisor.braked,
                    lp.ring.last("tau").copy(),
                    lp.ring.last("dq").copy(),
                )
            ),
        )
    assert sup.mode == Mode.FAULT and FaultKind.COLLISION in sup.fault_kinds
    assert sup.reaction == "quick stop"
    k0 = next(i for i, r in enumerate(rec) if r[0] == Mode.FAULT)
    braking = [r for r in rec[k0:] if r[1]]
    assert 5 <= len(braking) <= 1000  # at most quick_stop_time
    assert all(r[1] for r in rec[k0 : k0 + len(braking)])  # from the fault cycle on, without a break
    lim = np.array(robot.torque_limits)
    for _, _, tau, dq in braking:
        assert np.allclose(tau, np.clip(-np.array(d) * dq, -lim, lim))
    k_end = k0 + next(i for i, r in enumerate(rec[k0:]) if not r[1])
    assert all(np.all(r[2] == 0.0) for r in rec[k_end:])  # then zero torque, to the end
    assert np.max(np.abs(rec[-1][3])) < 0.05  # and the arm is at rest
