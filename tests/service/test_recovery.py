"""Fault reset after a bus fault: the emulated arm goes away (nothing answers the SYNC),
the supervisor faults; bring-up fails while nothing is there; a fresh emulator comes up on
the same bus and ``fault_reset`` — through the command path and the hand-over slot, as in
the daemon — brings the bus up again, resets to idle, and position mode works again.
Lockstep: simulated time, the loop driven by the test's thread as the daemon's loop
thread would drive it."""

from __future__ import annotations

import threading

import numpy as np
from bus_helpers import bring_up, buses, emulator

from drivers.arm_io import ArmIO
from drivers.bring_up import Master
from drivers.bus_config import load_bus
from hpfc_hil.control import make_controller
from hpfc_hil.loop.control_loop import ControlLoop, LockstepClock
from hpfc_hil.loop.faults import FaultKind
from hpfc_hil.loop.supervisor import Mode, Request, Supervisor, SupervisorLimits
from hpfc_hil.paper import q0_reference
from hpfc_hil.service import commands
from hpfc_hil.service.recovery import FaultResetSlot, needs_bus_recovery, recover
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant


def test_fault_reset_brings_a_restarted_arm_up_again(robot, ctrl_cfg):
    cfg = load_bus()
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    with buses(3) as (mbus, ebus1, ebus2):
        emu1 = emulator(ebus1, cfg, RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_x=None)))
        bring_up(mbus, emu1, cfg)
        serving = {"emu": emu1}
        clock = LockstepClock(pump=lambda: serving["emu"] is not None and serving["emu"].service())
        sup = Supervisor(robot, q0, SupervisorLimits(settle_cycles=200))
        loop = ControlLoop(ArmIO(mbus, cfg), make_controller("proposed", robot, ctrl_cfg), sup, clock)
        loop.fault_reset_slot = slot = FaultResetSlot()
        master = Master(mbus, cfg)
        loop.start(q0)
        sup.submit(Request("position"))
        loop.run(300)
        assert sup.mode == Mode.POSITION

        serving["emu"] = None  # the arm is gone: no TPDO answers the SYNC
        loop.run(3)
        assert sup.mode == Mode.FAULT and FaultKind.TPDO_MISSING in sup.fault_kinds
        assert needs_bus_recovery(loop)
        r = recover(loop, master)  # nothing on the bus: bring-up fails, still in fault
        assert not r["ok"] and "the cause is still present" in r["error"]
        assert "bring-up to recover failed: node 1: object 0x1000:00: no SDO response" in r["error"]
        assert sup.mode == Mode.FAULT

        emu2 = emulator(ebus2, cfg, RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_x=None)))
        emu2.power_on()  # a restarted emulator: pre-operational, no PDO mapping

        def served_bring_up():
            th = emu2.start_thread()
            try:
                master.bring_up()
            finally:
                emu2.stop()
                th.join()

        serving["emu"] = emu2
        replies: list[dict] = []
        client = threading.Thread(target=lambda: replies.append(commands.handle(loop, "fault_reset", b"")))
        client.start()
        for _ in range(10_000):  # the loop thread: a cycle, then look at the slot
            loop.step()
            job = slot.take()
            if job is not None:
                slot.finish(job, recover(loop, master, bring_up=served_bring_up))
                break
        client.join(timeout=10)
        assert replies == [{"ok": True}] and sup.mode == Mode.IDLE
        assert emu2.stats.syncs > 0

        assert commands.handle(loop, "position", b"")["ok"] is True
        loop.run(3000)
        assert sup.mode == Mode.POSITION
        assert np.max(np.abs(loop.ring.last("q") - np.array(q0))) < 2e-3  # reached q0_ref again
        assert commands.handle(loop, "force_on", b'{"fx": 2.0}')["ok"] is True  # settled: force allowed


def test_a_fault_without_a_bus_cause_is_the_supervisors_alone(robot, ctrl_cfg):
    cfg = load_bus()
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    with buses(2) as (mbus, ebus):
        emu = emulator(ebus, cfg, RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_x=None)))
        bring_up(mbus, emu, cfg)
        sup = Supervisor(robot, q0, SupervisorLimits(collision_force=1.0, max_force_reference=0.5))
        loop = ControlLoop(
            ArmIO(mbus, cfg),
            make_controller("proposed", robot, ctrl_cfg),
            sup,
            LockstepClock(pump=emu.service),
        )
        loop.fault_reset_slot = FaultResetSlot()
        loop.start(q0)
        loop.run(5)
        sup._fault("test fault", frozenset({"collision"}))  # as a collision would
        loop.run(1)
        assert not needs_bus_recovery(loop)  # drives enabled, TPDOs fresh
        assert commands.handle(loop, "fault_reset", b"")["ok"] is True  # no slot hand-over needed
        loop.run(1)
        assert sup.mode == Mode.IDLE
