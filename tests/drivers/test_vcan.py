"""The same closed loop on SocketCAN ``vcan0`` where the kernel has it (set up with
``tools/setup_vcan.sh``); skipped, with the reason, where it does not."""

from __future__ import annotations

import socket

import pytest
from bus_helpers import assert_reached_x0_then_held

from drivers.arm_io import ArmIO
from drivers.bus_config import load_bus
from drivers.bus_open import open_bus
from hpfc_hil.control import make_controller
from hpfc_hil.loop.lockstep import run_over_bus
from hpfc_hil.paper import q0_reference, standard_phases
from sim_bus.emulator import ArmEmulator
from sim_bus.in_process import bring_up_in_process
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant


def _has_vcan0() -> bool:
    try:
        return any(name == "vcan0" for _, name in socket.if_nameindex())
    except OSError:
        return False


@pytest.mark.skipif(
    not _has_vcan0(), reason="no vcan0 interface here (tools/setup_vcan.sh makes one on Linux)"
)
def test_closed_loop_on_vcan0(robot, ctrl_cfg):
    cfg = load_bus()
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    mbus = open_bus(cfg, "master", interface="socketcan", channel="vcan0")
    ebus = open_bus(cfg, "devices", interface="socketcan", channel="vcan0")
    try:
        plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=3.0))
        emu = ArmEmulator(ebus, cfg, plant)
        bring_up_in_process(mbus, emu, cfg)
        run = run_over_bus(
            make_controller("proposed", robot, ctrl_cfg),
            ArmIO(mbus, cfg),
            standard_phases(q0, 2.0, 3.0, 3.0),
            plant.arm,
            robot.sample_time,
            q0,
            pump=emu.service_until_sync,
            read_timeout=0.5,
        )
    finally:
        mbus.shutdown()
        ebus.shutdown()
    assert_reached_x0_then_held(run.trace, 2.0, force_tol=0.01)
