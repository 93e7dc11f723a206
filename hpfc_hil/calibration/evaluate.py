"""One run of a calibration: a scenario run on a candidate plant, from rest at q0_ref with
force control on x at once, and the figures the reference compares.

Two loops (``simulation.loop``):

* ``direct``: the emulator's PyBullet plant and the controller without the bus, with
  what the bus does to the values applied: the encoder's counts, the drive's per-mille
  torque (rounded, clamped at 0x6072) latched one cycle late (at the next SYNC), and the
  load cell's counts. About twice as fast as the bus; ``tests/experiments/test_calibration.py``
  checks that it gives the bus's figures;
* ``bus``: the whole CAN stack in lockstep (:func:`hpfc_hil.loop.lockstep.run_over_bus`),
  as ``hpfc reproduce`` runs it.

The figures are :mod:`hpfc_hil.experiments.metrics`' (max low-passed force, time to first
contact, mean force error over the window, contact losses), computed by the same
function from the same trace.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from drivers.bus_config import BusConfig
from hpfc_hil.config import ControllerConfig, RobotConfig
from hpfc_hil.control import Measurement, References, RefMode, make_controller
from hpfc_hil.experiments.metrics import compute
from hpfc_hil.experiments.reproduce import configs_for
from hpfc_hil.experiments.scenario import RunCfg
from hpfc_hil.loop.lockstep import run_over_bus
from hpfc_hil.loop.trace import Phase, Trace, TraceRecorder
from hpfc_hil.paper import X0_REF, q0_reference
from sim_bus.in_process import in_process_arm
from sim_bus.plant_profiles import PlantProfile, plant_options
from sim_bus.pybullet_arm import PybulletArmPlant

log = logging.getLogger(__name__)

#: the trace columns a recording can be compared on, by the reproduction CSV's names
_COLUMN = {
    "F": lambda tr: tr.force,
    "F_filt": lambda tr: tr.force_filtered,
    "x": lambda tr: tr.X[:, 0],
    "y": lambda tr: tr.X[:, 1],
    "phi": lambda tr: tr.X[:, 2],
    "q1": lambda tr: tr.q[:, 0],
    "q2": lambda tr: tr.q[:, 1],
    "q3": lambda tr: tr.q[:, 2],
    "tau1": lambda tr: tr.tau[:, 0],
    "tau2": lambda tr: tr.tau[:, 1],
    "tau3": lambda tr: tr.tau[:, 2],
}


@dataclass(frozen=True)
class Configs:
    """The robot, controller and bus configs the runs use (picklable: a cluster's task)."""

    robot: RobotConfig
    controller: ControllerConfig
    bus: BusConfig


@dataclass(frozen=True)
class RunOutcome:
    """What one run gives the fit: its figures, and the columns a recording asked for
    (time after force on first)."""

    label: str
    metrics: Mapping[str, float]
    columns: Mapping[str, np.ndarray]
    t: np.ndarray


def simulate(
    run: RunCfg,
    profile: PlantProfile,
    cfgs: Configs,
    seconds: float,
    loop: str = "direct",
) -> Trace:
    """The trace of ``run`` on ``profile``: from rest at q0_ref, force control on x at
    F_x^ref from the first cycle, for ``seconds``."""
    robot, ctrl_cfg, bus = configs_for(run, cfgs.robot, cfgs.controller, cfgs.bus)
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    plant = PybulletArmPlant(robot, plant_options(profile, reference_pose=q0))
    ctrl = make_controller(run.controller, robot, ctrl_cfg, run.gain_set)
    refs = References(RefMode.FORCE, X=X0_REF, fx=run.fx)
    try:
        plant.reset(q0)
        if loop == "bus":
            with in_process_arm(bus, plant) as arm:
                out = run_over_bus(
                    ctrl,
                    arm.io,
                    [Phase(seconds, refs)],
                    plant.arm,
                    robot.sample_time,
                    q0,
                    pump=arm.emulator.service,
                )
            return out.trace
        return _direct(ctrl, plant, refs, bus, robot.sample_time, seconds, q0)
    finally:
        plant.close()


def _direct(
    ctrl, plant: PybulletArmPlant, refs: References, bus: BusConfig, Ts: float, seconds: float, q0
) -> Trace:
    """The loop without the bus (module docstring): what the frames carry, applied to
    the values."""
    counts = [d.counts_per_rad for d in bus.drives]
    per_pm = [d.joint_torque_per_permille for d in bus.drives]
    max_pm = [d.max_torque_permille for d in bus.drives]
    n_per_count = bus.load_cell.newton_per_count
    n = round(seconds / Ts)
    rec = TraceRecorder(n, Ts, plant.arm)
    ctrl.reset(q0)
    applied = (0.0, 0.0, 0.0)
    for _ in range(n):
        q = tuple(round(v * c) / c for v, c in zip(plant.joint_angles(), counts, strict=True))
        force = round(plant.load_cell() / n_per_count) * n_per_count
        meas = Measurement(q, force)  # type: ignore[arg-type]
        cmd = ctrl.update(meas, refs)
        plant.step(applied)  # the torque the drives latched at this SYNC: last cycle's
        applied = tuple(  # type: ignore[assignment]
            max(-m, min(m, round(t / p))) * p for t, p, m in zip(cmd.tau, per_pm, max_pm, strict=True)
        )
        rec.add(meas, cmd, refs)
    return rec.trace()


def run_task(
    run: RunCfg,
    profile: PlantProfile,
    cfgs: Configs,
    seconds: float,
    window: tuple[float, float],
    loop: str,
    columns: tuple[str, ...] = (),
) -> RunOutcome:
    """One run's figures (and ``columns`` of its trace): what a worker of the engine
    computes. ``window``: the mean force error's, in seconds after force on."""
    try:
        tr = simulate(run, profile, cfgs, seconds, loop)
    except ValueError as e:  # a candidate the plant cannot be (the links alone exceed it)
        nan = float("nan")
        log.info("%s: no plant for this candidate (%s): every figure missing", run.label, e)
        figures = {"max_force_N": nan, "contact_ms": nan, "mean_force_error_N": nan, "contact_losses": nan}
        return RunOutcome(run.label, figures, {c: np.zeros(0) for c in columns}, np.zeros(0))
    robot = configs_for(run, cfgs.robot, cfgs.controller, cfgs.bus)[0]  # the run's limits, as simulated
    m = compute(tr, robot.torque_limits, run.fx, window)
    figures = {
        "max_force_N": m.max_force_N,
        "contact_ms": m.contact_ms,
        "mean_force_error_N": m.mean_force_error_N,
        "contact_losses": float(m.contact_losses),
    }
    t = tr.t - tr.t[0]
    return RunOutcome(run.label, figures, {c: _COLUMN[c](tr).copy() for c in columns}, t)
