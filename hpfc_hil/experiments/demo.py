"""Closed loop of a controller on the in-process nominal plant, in lockstep.

This is the first demo (``hpfc demo``) and the harness of the control-core tests: the
IV-B sequence in short — start at the singular pose X(0) = [0.6, 0, 0], joint-space move
to q0_ref (computed offline by closed-form IK), then force control F_x^ref against the
wall with y and φ held. Later the same sequence runs through the CAN stack.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hpfc_base.kinematics import Vec3
from hpfc_hil.config import ControllerConfig, RobotConfig
from hpfc_hil.control import Controller, Measurement, RefMode, make_controller
from hpfc_hil.experiments.metrics import CONTACT_THRESHOLD_N, contact_index
from hpfc_hil.experiments.progress import Progress
from hpfc_hil.loop.trace import Phase, Trace, TraceRecorder, cycles, references_per_cycle
from hpfc_hil.paper import q0_reference, standard_phases
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant

if TYPE_CHECKING:
    from hpfc_hil.loop.lockstep import BusRun

log = logging.getLogger(__name__)


#: cycles between two progress updates (0.1 s simulated at 1 kHz)
PROGRESS_EVERY = 100


def run_closed_loop(
    controller: Controller,
    plant: RigidArmPlant,
    phases: list[Phase],
    q_start: Vec3 = (0.0, 0.0, 0.0),
    q_observer0: Vec3 | None = None,
    progress: Progress | None = None,
) -> Trace:
    """Run the phases in lockstep: measure → update → plant.step, one T_s per cycle.
    ``progress``, if given, is moved on in simulated seconds."""
    plant.reset(q_start)
    controller.reset(q_observer0 if q_observer0 is not None else q_start)
    rec = TraceRecorder(cycles(phases, plant.Ts), plant.Ts, plant.arm)
    for k, refs in enumerate(references_per_cycle(phases, plant.Ts), 1):
        meas = Measurement(plant.joint_angles(), plant.load_cell())
        cmd = controller.update(meas, refs)
        plant.step(cmd.tau)
        rec.add(meas, cmd, refs)
        if progress is not None and k % PROGRESS_EVERY == 0:
            progress.to(k * plant.Ts)
    return rec.trace()


def _demo_progress(t_position: float, t_force: float, mode: str | None) -> Progress:
    """The demo's progress on stderr, in simulated seconds."""
    return Progress(t_position + t_force, "hpfc demo", "s simulated", decimals=1, mode=mode)


def demo(
    robot: RobotConfig,
    cfg: ControllerConfig,
    controller_name: str = "proposed",
    fx_ref: float = 2.0,
    t_position: float = 4.0,
    t_force: float = 30.0,
    progress_mode: str | None = None,
) -> dict[str, float]:
    """Run the short IV-B sequence and return a few figures. ``progress_mode``: see
    :func:`hpfc_hil.experiments.progress.resolve_mode` (``"off"``: none)."""
    q0 = q0_reference(robot, cfg.ik.elbow)
    gain_set = "5N" if fx_ref >= 3.5 else "2N"
    ctrl = make_controller(controller_name, robot, cfg, gain_set)
    plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=t_position))
    phases = standard_phases(q0, fx_ref, t_position, t_force)
    with _demo_progress(t_position, t_force, progress_mode) as progress:
        trace = run_closed_loop(ctrl, plant, phases, q_observer0=q0, progress=progress)
    return summarize(trace, robot, fx_ref)


def summarize(
    trace: Trace, robot: RobotConfig, fx_ref: float, contact_threshold: float = CONTACT_THRESHOLD_N
) -> dict[str, float]:
    """The demo's figures from its trace; ``time_to_contact_ms`` from the first force-mode
    cycle to :func:`contact_index` (NaN: no contact)."""
    force_mode = trace.mode == int(RefMode.FORCE)
    in_force = np.flatnonzero(force_mode)
    t_force0 = trace.t[in_force[0]] if in_force.size else float("nan")
    touch = contact_index(trace, contact_threshold)
    last = trace.t >= trace.t[-1] - 1.0
    limits = np.asarray(robot.torque_limits)
    return {
        "x_end_of_position_phase": float(trace.X[in_force[0] - 1, 0]) if in_force.size else float("nan"),
        # to the µs: t is k·T_s, and the difference of two such floats is not a whole ms
        "time_to_contact_ms": round(float(trace.t[touch] - t_force0) * 1e3, 6)
        if touch is not None
        else float("nan"),
        "max_force_filtered_N": float(trace.force_filtered[force_mode].max()) if in_force.size else 0.0,
        "mean_force_last_1s_N": float(trace.force_filtered[last].mean()),
        "force_error_last_1s_N": float(trace.force_filtered[last].mean() - fx_ref),
        "rms_y_last_1s_mm": float(np.sqrt(np.mean(trace.X[last, 1] ** 2)) * 1e3),
        "peak_tau_over_limit": float(np.max(np.abs(trace.tau) / limits)),
        "share_saturated": float(trace.saturated.any(axis=1).mean()),
    }


@dataclass(frozen=True)
class BusDemoRun:
    """What :func:`run_demo_over_bus` ran: the loop's record and the master's frame counts."""

    run: BusRun
    frames_in: int
    frames_out: int


def run_demo_over_bus(
    robot: RobotConfig,
    cfg: ControllerConfig,
    controller_name: str = "proposed",
    fx_ref: float = 2.0,
    t_position: float = 4.0,
    t_force: float = 30.0,
    record: str | None = None,
    progress_mode: str | None = None,
    bus_yaml: Path | None = None,
) -> BusDemoRun:
    """The demo's sequence through the whole CAN stack: ArmIO ⇄ in-process bus ⇄ emulated
    CiA 402 drives and load cell ⇄ PyBullet arm, in lockstep; the mount is put in place
    when force control starts. ``record``: a candump log of the bus traffic;
    ``progress_mode``: as for :func:`demo`; ``bus_yaml``: the bus config (default: the
    config dir's)."""
    from drivers.bus_config import load_bus  # noqa: PLC0415 - PyBullet loads only for --bus
    from hpfc_hil.loop.lockstep import run_over_bus  # noqa: PLC0415
    from sim_bus.in_process import in_process_arm  # noqa: PLC0415
    from sim_bus.pybullet_arm import PybulletArmPlant, PybulletOptions  # noqa: PLC0415

    q0 = q0_reference(robot, cfg.ik.elbow)
    ctrl = make_controller(controller_name, robot, cfg, "5N" if fx_ref >= 3.5 else "2N")
    bus = load_bus(bus_yaml)
    plant = PybulletArmPlant(robot, PybulletOptions(reference_pose=q0, mount_from=t_position))
    Ts = robot.sample_time
    try:
        with (
            _demo_progress(t_position, t_force, progress_mode) as progress,
            in_process_arm(bus, plant, record=record) as arm,
        ):
            phases = standard_phases(q0, fx_ref, t_position, t_force)
            done = [0]

            def on_reading(_reading: object) -> None:  # one a cycle
                done[0] += 1
                if done[0] % PROGRESS_EVERY == 0:
                    progress.to(done[0] * Ts)

            run = run_over_bus(
                ctrl, arm.io, phases, plant.arm, Ts, q0, pump=arm.emulator.service, on_reading=on_reading
            )
            counters = arm.io.counters
    finally:
        plant.close()
    return BusDemoRun(run, counters.frames_in, counters.frames_out)


def demo_over_bus(
    robot: RobotConfig,
    cfg: ControllerConfig,
    controller_name: str = "proposed",
    fx_ref: float = 2.0,
    t_position: float = 4.0,
    t_force: float = 30.0,
    record: str | None = None,
    progress_mode: str | None = None,
    bus_yaml: Path | None = None,
) -> dict[str, float | int]:
    """:func:`run_demo_over_bus` and its figures (those of :func:`summarize`, and the frame
    counts and the cycles with a TPDO missing)."""
    out = run_demo_over_bus(
        robot,
        cfg,
        controller_name,
        fx_ref,
        t_position,
        t_force,
        record=record,
        progress_mode=progress_mode,
        bus_yaml=bus_yaml,
    )
    figures = summarize(out.run.trace, robot, fx_ref)
    figures.update(  # counts (the CLI prints them without decimals)
        frames_received=out.frames_in,
        frames_sent=out.frames_out,
        cycles_with_missing_tpdo=out.run.readings_incomplete,
    )
    return figures
