"""Fault injection as the master sees it, and scenario files that configure it."""

from __future__ import annotations

import dataclasses
from contextlib import contextmanager

import pytest
from bus_helpers import bring_up, buses, emulator

from drivers import cia402 as ds
from drivers.arm_io import ArmIO
from drivers.bring_up import Master, enable_drive, fault_reset
from drivers.bus_config import load_bus
from drivers.pdo import CELL_FROZEN, CELL_OVERLOAD
from hpfc_hil.config import ConfigError, default_config_dir
from hpfc_hil.experiments.scenario import load_experiment
from sim_bus.faults import DriveFault, FaultInjector, FaultPlan, NodeWindow, Window
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant
from sim_bus.scenario import load_emulator_scenario


def _readings(robot, plan, cycles=60, wall_x=0.59):
    cfg = load_bus()
    with buses(2) as (mbus, ebus):
        # the stretched arm (x = 0.6) 1 cm into a 1 kN/m wall: the cell reads 10 N
        plant = RigidArmPlant(robot, PlantOptions(wall_x=wall_x))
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
    assert (r[19].cell_frozen, r[20].cell_frozen, r[20].cell_overload) == (False, True, False)
    assert r[25].cell_counter == r[20].cell_counter == r[19].cell_counter
    assert r[25].force == r[19].force
    assert r[30].cell_status == 0 and r[30].cell_counter == (r[19].cell_counter + 1) & 0xFF


def test_a_force_beyond_the_cells_rated_force_is_reported_as_overload(robot):
    """10 cm into the 1 kN/m wall: 100 N, beyond bus.yaml's rated_force of 50 N."""
    assert load_bus().load_cell.rated_force == 50.0
    r = _readings(robot, FaultPlan(), cycles=5, wall_x=0.5)
    assert r[4].force == pytest.approx(100.0, rel=1e-3) and r[4].cell_status == CELL_OVERLOAD
    assert r[4].cell_overload and not r[4].cell_frozen
    r = _readings(robot, FaultPlan(), cycles=5)
    assert r[4].force == pytest.approx(10.0, rel=1e-3) and r[4].cell_status == 0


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


def _scenario(tmp_path, text: str, bus=None):
    p = tmp_path / "s.yaml"
    p.write_text(text)
    return load_emulator_scenario(p, bus)


def _refused(tmp_path, text: str, bus=None) -> str:
    with pytest.raises(ConfigError) as ei:
        _scenario(tmp_path, text, bus)
    return str(ei.value)


@pytest.mark.parametrize("key", ["drop", "silence"])
def test_a_node_window_must_end_after_it_starts(tmp_path, key):
    msg = _refused(tmp_path, f"faults: {{{key}: [{{node: 2, start: 1000, stop: 999}}]}}")
    assert msg == (
        f"s.yaml: faults.{key}[0].stop = 999 is before start; "
        "accepted: -1 (to the end) or a cycle > start = 1000 (the window is [start, stop))"
    )
    msg = _refused(tmp_path, f"faults: {{{key}: [{{node: 2, start: 1000, stop: 1000}}]}}")
    assert f"faults.{key}[0].stop = 1000 is not after start; accepted: -1 (to the end)" in msg
    assert msg.startswith("s.yaml: ")
    # on the bounds: one cycle long, and to the end
    plan = _scenario(tmp_path, f"faults: {{{key}: [{{node: 2, start: 1000, stop: 1001}}]}}").fault_plan()
    w = getattr(plan, key)[0].window
    assert 1000 in w and 1001 not in w
    plan = _scenario(tmp_path, f"faults: {{{key}: [{{node: 2, start: 1000, stop: -1}}]}}").fault_plan()
    assert getattr(plan, key)[0].window.stop is None


def test_a_load_cell_freeze_must_end_after_it_starts(tmp_path):
    msg = _refused(tmp_path, "faults: {freeze_load_cell: [{start: 50, stop: 10}]}")
    assert (
        "faults.freeze_load_cell[0].stop = 10 is before start; accepted: -1 (to the end) or a cycle > start"
        in msg
    )
    msg = _refused(tmp_path, "faults: {freeze_load_cell: [{start: 0, stop: 0}]}")
    assert "freeze_load_cell[0].stop = 0 is not after start" in msg
    assert (
        _scenario(tmp_path, "faults: {freeze_load_cell: [{start: 0, stop: 1}]}").fault_plan().freeze_load_cell
    )


@pytest.mark.parametrize(
    "text, needle",
    [
        (
            "faults: {drop: [{node: 2, start: -5, stop: 10}]}",
            "faults.drop[0].start = -5 is out of range; accepted: an integer >= 0",
        ),
        (
            "faults: {silence: [{node: 10, start: 5, stop: -2}]}",
            "faults.silence[0].stop = -2 is out of range; accepted: an integer >= -1",
        ),
        ("faults: {delay: [{node: 3, cycles: -1}]}", "faults.delay[0].cycles = -1 is out of range"),
        (
            "faults: {drive_faults: [{node: 1, at: 10, cause_cycles: -3}]}",
            "faults.drive_faults[0].cause_cycles = -3 is out of range; accepted: an integer >= 0",
        ),
    ],
)
def test_negative_cycles_are_refused(tmp_path, text, needle):
    assert needle in _refused(tmp_path, text)


@pytest.mark.parametrize(
    "text, needle",
    [
        (
            "pushes: [{link: 2, start: 4.0, stop: 3.5, force: [0, 1]}]",
            "s.yaml: pushes[0].stop = 3.5 is before start; accepted: a time > start = 4 s",
        ),
        (
            "pushes: [{link: 2, start: 4.0, stop: 4.0, force: [0, 1]}]",
            "s.yaml: pushes[0].stop = 4.0 is not after start; accepted: a time > start = 4 s",
        ),
    ],
)
def test_a_push_must_stop_after_it_starts(tmp_path, text, needle):
    assert needle in _refused(tmp_path, text)
    ok = _scenario(tmp_path, "pushes: [{link: 2, start: 4.0, stop: 4.001, force: [0, 1]}]")
    assert ok.plant_pushes()[0].stop == 4.001


def test_an_experiment_push_must_stop_after_it_starts(tmp_path):
    p = tmp_path / "exp.yaml"
    base = (default_config_dir() / "scenarios" / "iv_b.yaml").read_text()
    p.write_text(base + "pushes: [{link: 1, start: 2.0, stop: 1.0, force: [0, 10]}]\n")
    with pytest.raises(
        ConfigError, match=r"exp.yaml: pushes\[0\].stop = 1.0 is before start; accepted: a time"
    ):
        load_experiment(p)
    p.write_text(
        base.replace("paper: IV-B 2N proposed}", "pushes: [{link: 1, start: 2, stop: 2, force: [0, 1]}]}")
    )
    with pytest.raises(ConfigError, match=r"exp.yaml: runs\[0\].pushes\[0\].stop = 2.0 is not after start"):
        load_experiment(p)


def test_a_run_t_ref_has_the_controller_configs_range(tmp_path):
    p = tmp_path / "exp.yaml"
    base = (default_config_dir() / "scenarios" / "iv_d.yaml").read_text()
    p.write_text(base.replace("t_ref: [1.0, 1.0, 0.7]", "t_ref: [1.0, 1.0, 0.001]"))
    with pytest.raises(
        ConfigError, match=r"runs\[0\].t_ref\[2\] = 0.001 is out of range; accepted: .*>= 0.01 and <= 60"
    ):
        load_experiment(p)


@pytest.mark.parametrize("key", ["drop", "silence"])
def test_a_fault_on_a_node_the_bus_does_not_have_is_refused(tmp_path, key):
    msg = _refused(tmp_path, f"faults: {{{key}: [{{node: 2, start: 0}}, {{node: 4, start: 0}}]}}")
    assert msg == (
        f"s.yaml: faults.{key}[1].node = 4 is not a drive or the load cell of the bus; "
        "accepted: the node id of a drive or the load cell in bus.yaml: one of 1, 2, 3, 10"
    )
    assert getattr(_scenario(tmp_path, f"faults: {{{key}: [{{node: 10, start: 0}}]}}").fault_plan(), key)


def test_delays_and_drive_faults_need_a_node_of_the_bus(tmp_path):
    msg = _refused(tmp_path, "faults: {delay: [{node: 127, cycles: 1}]}")  # the master: sends no TPDO
    assert "faults.delay[0].node = 127 is not a drive or the load cell of the bus" in msg
    msg = _refused(tmp_path, "faults: {drive_faults: [{node: 10, at: 5}]}")  # the load cell is no drive
    assert msg == (
        "s.yaml: faults.drive_faults[0].node = 10 is not a drive of the bus; "
        "accepted: the node id of a drive in bus.yaml: one of 1, 2, 3"
    )


def test_node_ids_are_checked_against_the_bus_given(tmp_path):
    bus = load_bus()
    other = dataclasses.replace(bus, load_cell=dataclasses.replace(bus.load_cell, node_id=20))
    text = "faults: {silence: [{node: 20, start: 0}]}"
    assert "one of 1, 2, 3, 10" in _refused(tmp_path, text)  # default: bus.yaml
    assert _scenario(tmp_path, text, other).fault_plan().silence[0].node_id == 20
    assert "one of 1, 2, 3, 20" in _refused(tmp_path, "faults: {silence: [{node: 10, start: 0}]}", other)


@pytest.mark.parametrize("name", ["iv_b", "iv_c", "iv_d"])
def test_shipped_experiments_pass_the_checks(name):
    assert load_experiment(name).runs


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


def test_a_negative_load_cell_reading_faults_the_supervisor_and_disables_the_drives(robot, ctrl_cfg):
    """The cell's reading pulled to -3 N from cycle 400 (an amplifier's zero drift, or a
    cell in tension: no contact can pull on it): through frames, the supervisor faults on
    it within the cycle it is read (cause ``cell_tension``, naming the force and the
    threshold), and the torques sent and applied are zero from the next cycle on."""
    import numpy as np  # noqa: PLC0415
    from bus_helpers import supervised_lockstep  # noqa: PLC0415

    from hpfc_hil.loop.faults import FaultKind  # noqa: PLC0415
    from hpfc_hil.loop.supervisor import Mode, Request  # noqa: PLC0415
    from sim_bus.faults import CellOffset  # noqa: PLC0415

    plan = FaultPlan(offset_load_cell=(CellOffset(Window(400, None), -3.0),))
    assert (
        FaultInjector(plan).load_cell_offset(399) == 0.0 and FaultInjector(plan).load_cell_offset(400) == -3.0
    )
    with buses(2) as (mbus, ebus):
        lp, sup, emu = supervised_lockstep(robot, ctrl_cfg, mbus, ebus, plan=plan)
        sup.submit(Request("position"))
        modes, taus, forces = [], [], []

        def seen(x):
            modes.append(sup.mode)
            taus.append(x.ring.last("tau").copy())
            forces.append(float(x.ring.last("force")))

        lp.run(600, on_cycle=seen)
        lp.close()
        applied = [d.applied_permille for d in emu.drives]
    first_negative = next(i for i, f in enumerate(forces) if f < -1.0)
    first_fault = modes.index(Mode.FAULT)
    assert first_fault <= first_negative + 1
    assert sup.fault_kinds == frozenset({FaultKind.CELL_TENSION})
    assert "-3.00 N" in sup.fault_reason  # the force it was pulled with
    assert all(not np.any(t) for t in taus[first_fault + 1 :])
    assert applied == [0, 0, 0]  # what the drives apply, not only what was sent
