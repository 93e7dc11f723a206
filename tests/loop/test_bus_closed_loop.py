"""The controller closed through the CAN stack (ArmIO ⇄ virtual bus ⇄ emulated drives)
in lockstep, on the nominal plant; fault cases seen by the master."""

from __future__ import annotations

import can
import numpy as np
import pytest
from bus_helpers import assert_reached_x0_then_held, bring_up, buses, emulator

from drivers import cia402 as ds
from drivers.arm_io import ArmIO
from drivers.bus_config import load_bus
from hpfc_hil.control import Measurement, References, RefMode, make_controller
from hpfc_hil.loop.lockstep import run_over_bus
from hpfc_hil.loop.trace import Phase
from hpfc_hil.paper import q0_reference, standard_phases
from sim_bus.devices import EMCY_INJECTED
from sim_bus.faults import DriveFault, FaultPlan, NodeWindow, Window
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant

T_POS, T_FORCE = 3.0, 10.0  # the adaptive K_f approaches the wall 3 cm away at its derived ~10 mm/s


@pytest.fixture(scope="module")
def cfg():
    return load_bus()


def _run(robot, ctrl_cfg, cfg, phases, plan=None, wall_from=T_POS, readings=None):
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    with buses(2) as (mbus, ebus):
        plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=wall_from))
        emu = emulator(ebus, cfg, plant, plan)
        bring_up(mbus, emu, cfg)
        io = ArmIO(mbus, cfg)
        ctrl = make_controller("proposed", robot, ctrl_cfg)
        run = run_over_bus(
            ctrl,
            io,
            phases,
            plant.arm,
            robot.sample_time,
            q0,
            pump=emu.service,
            on_reading=readings.append if readings is not None else None,
        )
    return run, io, emu


@pytest.fixture(scope="module")
def force_run(robot, soft_cfg, cfg):
    q0 = q0_reference(robot, soft_cfg.ik.elbow)
    return _run(robot, soft_cfg, cfg, standard_phases(q0, 2.0, T_POS, T_FORCE))


def test_moves_from_the_singular_pose_and_holds_2n_over_the_bus(force_run):
    run, io, emu = force_run
    tr = run.trace
    assert np.allclose(tr.X[0], (0.6, 0.0, 0.0), atol=1e-5)
    # measured: mean force error 8e-5 N, y 0.04 mm rms
    assert_reached_x0_then_held(tr, 2.0, force_tol=0.005)
    assert run.readings_incomplete == 0
    assert io.counters.unknown == 0 and io.counters.malformed == 0
    assert emu.stats.syncs == len(tr.t) and emu.stats.unknown == 0


def test_no_rpdo_ever_carries_more_than_max_torque(force_run, cfg):
    run, _, _ = force_run
    lim = np.array([d.max_torque_permille for d in cfg.drives])
    assert np.all(np.abs(run.permille) <= lim)
    assert np.any(np.abs(run.permille) == lim)  # the move saturates: the clamp was exercised


def test_write_clamps_and_zeroes_non_finite(cfg):
    with buses(2) as (mbus, sniff):
        io = ArmIO(mbus, cfg)
        assert io.write((1e6, -1e6, float("nan"))) == (1440, -1440, 0)
        assert io.write((float("inf"), 0.0144 * 10, -0.0088 * 3)) == (0, 10, -3)
        frames = [sniff.recv(0) for _ in range(2)]
    assert [f.arbitration_id for f in frames] == [0x200, 0x200]
    assert (
        bytes(frames[0].data)
        == (1440).to_bytes(2, "little", signed=True)
        + (-1440).to_bytes(2, "little", signed=True)
        + b"\x00\x00"
    )


def test_lockstep_runs_are_bit_for_bit_identical(robot, ctrl_cfg, cfg):
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    phases = standard_phases(q0, 2.0, 0.6, 0.4)
    a = _run(robot, ctrl_cfg, cfg, phases, wall_from=0.6)[0]
    b = _run(robot, ctrl_cfg, cfg, phases, wall_from=0.6)[0]
    assert np.array_equal(a.trace.tau, b.trace.tau) and np.array_equal(a.trace.q, b.trace.q)
    assert np.array_equal(a.permille, b.permille)


def test_missing_tpdo_is_flagged_in_the_same_cycle(robot, ctrl_cfg, cfg):
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    plan = FaultPlan(drop=(NodeWindow(2, Window(100, 103)),))
    readings = []
    _run(robot, ctrl_cfg, cfg, [Phase(0.2, References(RefMode.JOINT, q=q0))], plan, readings=readings)
    by_cycle = {r.cycle: r for r in readings}
    for c in (100, 101, 102):
        assert by_cycle[c].fresh == (True, False, True, True)
        assert by_cycle[c].age[1] == c - 99
    assert by_cycle[103].fresh == (True, True, True, True) and by_cycle[103].age[1] == 0
    assert by_cycle[99].complete


def test_drive_fault_reaches_the_master_within_one_cycle(robot, ctrl_cfg, cfg):
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    plan = FaultPlan(drive_faults=(DriveFault(1, at_cycle=150),))
    readings = []
    _, _, emu = _run(
        robot, ctrl_cfg, cfg, [Phase(0.2, References(RefMode.JOINT, q=q0))], plan, readings=readings
    )
    r = {x.cycle: x for x in readings}
    assert r[149].emcy == () and ds.decode_statusword(r[149].statusword[0]) == ds.State.OPERATION_ENABLED
    assert [(e.node_id, e.code) for e in r[150].emcy] == [(1, EMCY_INJECTED)]
    assert ds.decode_statusword(r[150].statusword[0]) == ds.State.FAULT_REACTION_ACTIVE
    assert ds.decode_statusword(r[151].statusword[0]) == ds.State.FAULT
    # the drive applies no torque from then on, whatever the master sends
    assert all(x.torque_actual[0] == 0.0 for x in readings if x.cycle > 151)
    assert emu.drives[1].sm.state == ds.State.OPERATION_ENABLED


def test_garbage_and_unknown_frames_are_ignored_and_counted(robot, ctrl_cfg, cfg):
    with buses(3) as (mbus, ebus, junk):
        q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
        plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_x=None))
        plant.reset(q0)
        emu = emulator(ebus, cfg, plant)
        bring_up(mbus, emu, cfg)
        io = ArmIO(mbus, cfg)
        io.sync()
        emu.service()
        good = io.read()
        for m in (
            can.Message(arbitration_id=0x181, data=b"\x01\x02\x03", is_extended_id=False),  # short TPDO
            can.Message(arbitration_id=0x18A, data=bytes(8), is_extended_id=False),  # long cell TPDO
            can.Message(arbitration_id=0x555, data=b"\xde\xad", is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True),
            can.Message(arbitration_id=0x081, data=b"\x00", is_extended_id=False),  # short EMCY
        ):
            junk.send(m)
        after = io.read()
        assert io.counters.unknown == 2 and io.counters.malformed == 3
        assert after.q == good.q and after.force == good.force and after.fresh == (False,) * 4
        # the emulator also ignores what is not for it, and counts it
        junk.send(can.Message(arbitration_id=0x201, data=b"\x00", is_extended_id=False))
        junk.send(can.Message(arbitration_id=0x200, data=b"\x00", is_extended_id=False))  # short RPDO
        emu.service()
        assert emu.stats.unknown >= 1 and emu.stats.malformed == 3
        m = Measurement(after.q, after.force)
        assert all(np.isfinite(m.q))
