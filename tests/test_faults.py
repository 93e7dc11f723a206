"""Fault injection as the master sees it, and scenario files that configure it."""

from __future__ import annotations

from contextlib import contextmanager

import pytest
from bus_helpers import bring_up, buses, emulator

from drivers import cia402 as ds
from drivers.arm_io import ArmIO
from drivers.bring_up import Master, enable_drive, fault_reset
from drivers.bus_config import load_bus
from drivers.pdo import CELL_FROZEN
from hpfc_hil.config import ConfigError, default_config_dir
from sim_bus.faults import DriveFault, FaultInjector, FaultPlan, NodeWindow, Window
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant
from sim_bus.scenario import load_emulator_scenario


def _readings(robot, plan, cycles=60):
    cfg = load_bus()
    with buses(2) as (mbus, ebus):
        plant = RigidArmPlant(robot, PlantOptions(wall_x=0.5))  # stretched arm: the cell reads force
        emu = emulator(ebus, cfg, plant, plan)
        bring_up(mbus, emu, cfg)
        io = ArmIO(mbus, cfg)
        out = {}
        for _ in range(cycles):
            io.sync()
            emu.service()
            r = io.read()
            out[r.cycle] = r
            io.write((0.0, 0.0, 0.0))
    return out


def test_delayed_tpdo_arrives_one_cycle_late(robot):
    r = _readings(robot, FaultPlan(delay=((3, 1),)))
    assert r[1].fresh == (True, True, False, True)  # nothing from drive 3 yet
    assert all(r[k].fresh[2] for k in range(2, 60))


def test_silenced_node_goes_stale_and_its_heartbeat_stops(robot):
    r = _readings(robot, FaultPlan(silence=(NodeWindow(10, Window(30)),)), cycles=250)
    assert r[29].fresh[3] and not r[30].fresh[3]
    assert r[249].age[3] == 220


def test_frozen_load_cell_reports_it_and_stops_counting(robot):
    r = _readings(robot, FaultPlan(freeze_load_cell=(Window(20, 30),)))
    assert r[19].cell_status == 0 and r[20].cell_status & CELL_FROZEN
    assert r[25].cell_counter == r[20].cell_counter == r[19].cell_counter
    assert r[25].force == r[19].force
    assert r[30].cell_status == 0 and r[30].cell_counter == (r[19].cell_counter + 1) & 0xFF


def test_corruption_and_random_drops_are_seeded():
    a, b = (
        FaultInjector(FaultPlan(seed=3, corrupt_rate=0.5, drop_rate=0.2)),
        FaultInjector(FaultPlan(seed=3, corrupt_rate=0.5, drop_rate=0.2)),
    )
    frames = [a.tpdo(1, k, 0x181, bytes(8)) for k in range(200)]
    assert frames == [b.tpdo(1, k, 0x181, bytes(8)) for k in range(200)]
    assert 20 < a.dropped < 60 and 50 < a.corrupted < 110
    assert any(f and f[0][1] != bytes(8) for f in frames)


def test_example_scenario_loads():
    s = load_emulator_scenario(default_config_dir() / "scenarios" / "faults_example.yaml")
    plan = s.fault_plan()
    assert plan.drop[0].node_id == 2 and 1004 in plan.drop[0].window and 1005 not in plan.drop[0].window
    assert plan.drive_faults[0].cause_cycles == 500
    assert s.plant_pushes()[0].force == (0.0, 20.0)


def test_bad_scenario_names_the_key(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("faults:\n  drop: [{node: 2, start: 10, stopp: 20}]\n")
    with pytest.raises(ConfigError, match=r"s.yaml: faults.drop\[0\].stopp = 20 is an unknown key"):
        load_emulator_scenario(p)
    p.write_text("pushes: [{link: 4, start: 0, stop: 1, force: [0, 1]}]\n")
    with pytest.raises(
        ConfigError, match=r"pushes\[0\].link = 4 is out of range; accepted: an integer >= 1 and <= 3"
    ):
        load_emulator_scenario(p)


@contextmanager
def enabled_io(robot, plan=None):
    cfg = load_bus()
    with buses(2) as (mbus, ebus):
        emu = emulator(ebus, cfg, RigidArmPlant(robot, PlantOptions(wall_x=None)), plan)
        bring_up(mbus, emu, cfg)
        yield ArmIO(mbus, cfg), emu


def test_drive_faults_on_rpdo_timeout(robot):
    with enabled_io(robot) as (io, emu):
        emcys = []
        for k in range(1, 31):
            io.sync()
            emu.service()
            emcys += io.read().emcy
            if k <= 5:
                io.write((0.0, 0.0, 0.0))  # then the master goes quiet
            if k % 5 == 0:
                io.heartbeat()
        # the last RPDO came before SYNC 6; 10 SYNCs later (SYNC 16) every drive faults
        assert sorted((e.node_id, e.code, e.cycle) for e in emcys) == [(n, 0x8250, 16) for n in (1, 2, 3)]


def test_drive_faults_when_the_master_heartbeat_stops(robot):
    with enabled_io(robot) as (io, emu):
        io.heartbeat()
        emcys = []
        for _ in range(400):
            io.sync()
            emu.service()
            emcys += io.read().emcy
            io.write((0.0, 0.0, 0.0))
        # consumer time 300 ms: heartbeat at cycle 0, fault at the first SYNC beyond 300 cycles
        assert sorted((e.node_id, e.code, e.cycle) for e in emcys) == [(n, 0x8130, 301) for n in (1, 2, 3)]


def test_master_sees_a_node_whose_heartbeat_stopped(robot):
    with enabled_io(robot, FaultPlan(silence=(NodeWindow(10, Window(150)),))) as (io, emu):
        for k in range(1, 501):
            io.sync()
            emu.service()
            io.read()
            io.write((0.0, 0.0, 0.0))
            if k % 100 == 50:
                io.heartbeat()
            if k == 140:
                assert io.lost_nodes() == ()  # every node has beaten within 300 cycles
        assert io.lost_nodes() == (10,)  # last beat of node 10 at cycle 110


def test_fault_reset_over_the_bus_only_once_the_cause_is_gone(robot):
    """Drive 1 faults at SYNC 5 with a cause lasting 20 cycles. A reset (0 then 0x80 on
    0x6040) while the cause is there leaves it in fault; after it, the drive goes to
    switch on disabled and can be enabled again — always by an explicit request."""
    plan = FaultPlan(drive_faults=(DriveFault(1, at_cycle=5, cause_cycles=20),))
    with enabled_io(robot, plan) as (io, emu):
        for _ in range(10):
            io.sync()
            emu.service()
            io.read()
            io.write((0.0, 0.0, 0.0))
        master = Master(io.bus, io.cfg)
        port = master.ports[1]

        def sdo(fn):
            th = emu.start_thread()
            try:
                with master:
                    return fn()
            finally:
                emu.stop()
                th.join()

        assert emu.drives[0].sm.state == ds.State.FAULT
        assert sdo(lambda: fault_reset(port)) == ds.State.FAULT  # cause still present
        for _ in range(20):  # cycles pass: the cause ends at SYNC 25
            io.sync()
            emu.service()
            io.read()
            io.write((0.0, 0.0, 0.0))
        assert sdo(lambda: fault_reset(port)) == ds.State.SWITCH_ON_DISABLED
        assert sdo(lambda: enable_drive(port)) == ds.State.OPERATION_ENABLED
