"""Shared set-up for tests on an in-process python-can ``virtual`` bus."""

from __future__ import annotations

import itertools
from contextlib import contextmanager

import can
import numpy as np

from drivers.arm_io import ArmIO
from drivers.bus_config import load_bus
from hpfc_hil.control import RefMode, make_controller
from hpfc_hil.loop.control_loop import ControlLoop, LockstepClock
from hpfc_hil.loop.supervisor import Request, Supervisor, SupervisorLimits
from hpfc_hil.paper import X0_REF, q0_reference
from hpfc_hil.service.telemetry import TelemetryQueue
from sim_bus.emulator import ArmEmulator
from sim_bus.in_process import bring_up_in_process
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant

_ids = itertools.count()


def channel() -> str:
    """A channel name no other test uses (virtual buses with one name share frames)."""
    return f"hpfc-test-{next(_ids)}"


@contextmanager
def buses(n: int):
    ch = channel()
    bs = [can.Bus(interface="virtual", channel=ch, receive_own_messages=False) for _ in range(n)]
    try:
        yield bs
    finally:
        for b in bs:
            b.shutdown()


#: the library's own helpers under the short names the tests use
bring_up = bring_up_in_process
emulator = ArmEmulator


def assert_reached_x0_then_held(trace, fx: float, force_tol: float, x0_tol: float = 1e-3) -> None:
    """The IV-B sequence did what it should: X0_ref reached at the end of the joint move,
    F_x^ref held over the last second with y held."""

    i_end = int(np.flatnonzero(trace.mode == int(RefMode.FORCE))[0]) - 1
    assert np.max(np.abs(trace.X[i_end] - np.array(X0_REF))) < x0_tol
    last = slice(len(trace.t) - 1000, None)
    assert abs(float(trace.force_filtered[last].mean()) - fx) < force_tol
    assert np.max(np.abs(trace.X[last, 1])) < 1e-3


def supervised_lockstep(
    robot, ctrl_cfg, mbus, ebus, plant=None, limits=None, plan=None, fault_dir=None, telemetry=None
) -> tuple[ControlLoop, Supervisor, ArmEmulator]:
    """The daemon's loop in lockstep against the emulated arm on an in-process bus,
    brought up and started: the proposed controller, a supervisor with ``limits``, the
    emulator pumped after each SYNC. ``plant`` defaults to the nominal plant at q0_ref
    without a wall; ``plan`` is the emulator's fault plan; ``telemetry`` the loop's sink."""
    cfg = load_bus()
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    plant = plant or RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_x=None))
    emu = emulator(ebus, cfg, plant, plan)
    bring_up(mbus, emu, cfg)
    sup = Supervisor(robot, q0, limits or SupervisorLimits(settle_cycles=100))
    ctrl = make_controller("proposed", robot, ctrl_cfg)
    loop = ControlLoop(
        ArmIO(mbus, cfg), ctrl, sup, LockstepClock(pump=emu.service), fault_dir=fault_dir, telemetry=telemetry
    )
    loop.start(q0)
    return loop, sup, emu


def lockstep_telemetry(robot, ctrl_cfg, cycles: int, force_at: int | None = None) -> bytes:
    """A supervised lockstep run through the CAN stack — idle for 200 cycles, then
    position, and from cycle ``force_at`` force control on 2 N against the nominal plant's
    wall — and its telemetry, one sample per cycle."""
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    plant = (
        RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=force_at * 1e-3)) if force_at else None
    )
    with buses(2) as (mbus, ebus):
        loop, sup, _ = supervised_lockstep(
            robot, ctrl_cfg, mbus, ebus, plant, telemetry=TelemetryQueue(capacity=cycles + 1)
        )
        loop.run(200)
        sup.submit(Request("position"))
        if force_at:
            loop.run(force_at - 200)
            assert sup.submit(Request("force_on", (2.0,))).ok
            loop.run(cycles - force_at)
        else:
            loop.run(cycles - 200)
    chunks: list[bytes] = []
    loop.telemetry.drain(chunks.append, limit=10**9)
    return b"".join(chunks)


@contextmanager
def brought_up(robot, cfg, plan=None, sdo_timeout: float = 0.1):
    """(master, emulator, sniffer): brought up on a virtual bus, then one cycle of the loop
    (the emulator at SYNC 1), the master's notifier stopped as the daemon leaves it while
    the loop runs, the sniffer drained. ``plan``: a :class:`sim_bus.faults.FaultPlan`."""
    from drivers.bring_up import Master  # noqa: PLC0415 - bus_helpers is imported widely

    with buses(3) as (mbus, ebus, sniff):
        emu = emulator(ebus, cfg, RigidArmPlant(robot, PlantOptions(wall_x=None)), plan)
        emu.power_on()
        master = Master(mbus, cfg, sdo_timeout=sdo_timeout)
        with emu.serving(), master:
            master.bring_up()
        io = ArmIO(mbus, cfg)
        io.sync()
        emu.service()
        io.write((0.0, 0.0, 0.0))
        emu.service()
        while sniff.recv(0) is not None:
            pass
        yield master, emu, sniff


def short_run_csv(robot, ctrl_cfg, csv_path):
    """A 1 s closed loop on the nominal plant (0.5 s holding q0_ref, then force control on
    2 N against the wall put in place at 0.5 s) written as a reproduction CSV; its trace."""
    from hpfc_hil.control import References  # noqa: PLC0415
    from hpfc_hil.experiments.demo import run_closed_loop  # noqa: PLC0415
    from hpfc_hil.experiments.reproduce import write_csv  # noqa: PLC0415
    from hpfc_hil.loop.trace import Phase  # noqa: PLC0415

    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=0.5))
    phases = [
        Phase(0.5, References(RefMode.JOINT, q=q0)),
        Phase(0.5, References(RefMode.FORCE, X=(0.45, 0.0, 0.0), fx=2.0)),
    ]
    tr = run_closed_loop(make_controller("proposed", robot, ctrl_cfg), plant, phases, q0, q0)
    write_csv(csv_path, tr)
    return tr
