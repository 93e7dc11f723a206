"""Closed loop of a controller on the in-process nominal plant, in lockstep.

This is the first demo (``hpfc demo``) and the harness of the control-core tests: the
IV-B sequence in short — start at the singular pose X(0) = [0.6, 0, 0], joint-space move
to q0_ref (computed offline by closed-form IK), then force control F_x^ref against the
wall with y and φ held. Later the same sequence runs through the CAN stack.
"""

from __future__ import annotations

import logging

import numpy as np

from hpfc_base.kinematics import PlanarArm3, Vec3
from hpfc_hil.config import ControllerConfig, RobotConfig
from hpfc_hil.control import Controller, Measurement, References, RefMode, make_controller
from hpfc_hil.trace import Phase, Trace, TraceRecorder, cycles, references_per_cycle
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant

log = logging.getLogger(__name__)

X0_REF: Vec3 = (0.45, 0.0, 0.0)


def q0_reference(robot: RobotConfig, elbow: str, X0: Vec3 = X0_REF) -> Vec3:
    """q0_ref computed offline (Section IV-B) by closed-form planar IK."""
    return PlanarArm3.from_lengths(robot.links.lengths).ik_closed_form(X0, elbow)


def standard_phases(q0_ref: Vec3, fx_ref: float, t_position: float, t_force: float) -> list[Phase]:
    """Joint move to q0_ref, then force control on x with y = 0, φ = 0 held."""
    return [
        Phase(t_position, References(RefMode.JOINT, q=q0_ref)),
        Phase(t_force, References(RefMode.FORCE, X=(X0_REF[0], X0_REF[1], X0_REF[2]), fx=fx_ref)),
    ]


def run_closed_loop(
    controller: Controller,
    plant: RigidArmPlant,
    phases: list[Phase],
    q_start: Vec3 = (0.0, 0.0, 0.0),
    q_observer0: Vec3 | None = None,
) -> Trace:
    """Run the phases in lockstep: measure → update → plant.step, one T_s per cycle."""
    plant.reset(q_start)
    controller.reset(q_observer0 if q_observer0 is not None else q_start)
    rec = TraceRecorder(cycles(phases, plant.Ts), plant.Ts, plant.arm)
    for refs in references_per_cycle(phases, plant.Ts):
        meas = Measurement(plant.joint_angles(), plant.load_cell())
        cmd = controller.update(meas, refs)
        plant.step(cmd.tau)
        rec.add(meas, cmd, refs)
    return rec.trace()


def demo(
    robot: RobotConfig,
    cfg: ControllerConfig,
    controller_name: str = "proposed",
    fx_ref: float = 2.0,
    t_position: float = 4.0,
    t_force: float = 30.0,
) -> dict[str, float]:
    """Run the short IV-B sequence and return a few figures."""
    q0 = q0_reference(robot, cfg.ik.elbow)
    gain_set = "5N" if fx_ref >= 3.5 else "2N"
    ctrl = make_controller(controller_name, robot, cfg, gain_set)
    plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=t_position))
    trace = run_closed_loop(ctrl, plant, standard_phases(q0, fx_ref, t_position, t_force), q_observer0=q0)
    return summarize(trace, robot, fx_ref)


def summarize(trace: Trace, robot: RobotConfig, fx_ref: float) -> dict[str, float]:
    force_mode = trace.mode == int(RefMode.FORCE)
    in_force = np.flatnonzero(force_mode)
    t_force0 = trace.t[in_force[0]] if in_force.size else float("nan")
    touched = np.flatnonzero(force_mode & (trace.force > 0.0))
    last = trace.t >= trace.t[-1] - 1.0
    limits = np.asarray(robot.torque_limits)
    return {
        "x_end_of_position_phase": float(trace.X[in_force[0] - 1, 0]) if in_force.size else float("nan"),
        "time_to_contact_ms": float((trace.t[touched[0]] - t_force0) * 1e3) if touched.size else float("nan"),
        "max_force_filtered_N": float(trace.force_filtered[force_mode].max()) if in_force.size else 0.0,
        "mean_force_last_1s_N": float(trace.force_filtered[last].mean()),
        "force_error_last_1s_N": float(trace.force_filtered[last].mean() - fx_ref),
        "rms_y_last_1s_mm": float(np.sqrt(np.mean(trace.X[last, 1] ** 2)) * 1e3),
        "peak_tau_over_limit": float(np.max(np.abs(trace.tau) / limits)),
        "share_saturated": float(trace.saturated.any(axis=1).mean()),
    }


def demo_over_bus(
    robot: RobotConfig,
    cfg: ControllerConfig,
    controller_name: str = "proposed",
    fx_ref: float = 2.0,
    t_position: float = 4.0,
    t_force: float = 30.0,
    record: str | None = None,
) -> dict[str, float]:
    """The same sequence through the whole CAN stack: ArmIO ⇄ virtual bus ⇄ emulated
    CiA 402 drives and load cell ⇄ PyBullet arm and mount, in lockstep. ``record``: a
    candump log of the bus traffic."""
    from drivers.bus_config import load_bus  # noqa: PLC0415 - PyBullet loads only for --bus
    from hpfc_hil.bus_lockstep import run_over_bus  # noqa: PLC0415
    from sim_bus.in_process import in_process_arm  # noqa: PLC0415
    from sim_bus.pybullet_arm import PybulletArmPlant, PybulletOptions  # noqa: PLC0415

    q0 = q0_reference(robot, cfg.ik.elbow)
    ctrl = make_controller(controller_name, robot, cfg, "5N" if fx_ref >= 3.5 else "2N")
    bus = load_bus()
    plant = PybulletArmPlant(robot, PybulletOptions(reference_pose=q0, mount_from=t_position))
    try:
        with in_process_arm(bus, plant, record=record) as arm:
            phases = standard_phases(q0, fx_ref, t_position, t_force)
            run = run_over_bus(
                ctrl, arm.io, phases, plant.arm, robot.sample_time, q0, pump=arm.emulator.service
            )
            counters = arm.io.counters
    finally:
        plant.close()
    figures = summarize(run.trace, robot, fx_ref)
    figures.update(
        frames_received=float(counters.frames_in),
        frames_sent=float(counters.frames_out),
        cycles_with_missing_tpdo=float(run.readings_incomplete),
    )
    return figures
