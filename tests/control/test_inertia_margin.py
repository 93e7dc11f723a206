"""The linearised joint loop's inertia margin (hpfc_hil/control/inertia_margin.py) against
its analytic property (the separation principle at J = J_n) and against the emulator: the
frictionless PyBullet arm, through the same controller code, diverges to the torque
limits below the margin and holds above it."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from drivers.bus_config import load_bus
from hpfc_hil.control import Measurement, References, RefMode, make_controller
from hpfc_hil.control.inertia_margin import joint_loop_matrix, smallest_inertia_ratio, spectral_radius
from hpfc_hil.control.pfc import design_pfc
from hpfc_hil.paper import q0_reference
from sim_bus.plant_profiles import plant_options
from sim_bus.pybullet_arm import PybulletArmPlant


def _joint(robot, ctrl_cfg, i):
    d = design_pfc(ctrl_cfg.pfc.t_ref[i], robot.sample_time, ctrl_cfg.pfc.coincidence_points)
    poles = tuple(ctrl_cfg.idob.poles[3 * i : 3 * i + 3])
    return robot.nominal_inertia[i], robot.sample_time, poles, d.kp, d.kd


@pytest.mark.parametrize("i", [0, 1, 2])
def test_at_the_nominal_inertia_the_observer_error_separates(robot, ctrl_cfg, i):
    """J = J_n, no delay: the estimation error obeys its own dynamics, so exp(p T_s) for
    each designed pole is an eigenvalue of the whole loop (eq. 10's design)."""
    j_n, Ts, poles, kp, kd = _joint(robot, ctrl_cfg, i)
    eig = np.linalg.eigvals(joint_loop_matrix(j_n, j_n, Ts, poles, kp, kd, torque_delay=False))
    for p in poles:
        assert np.min(np.abs(eig - math.exp(p * Ts))) < 1e-6
    assert spectral_radius(joint_loop_matrix(j_n, j_n, Ts, poles, kp, kd)) < 1.0


@pytest.mark.parametrize("i", [0, 1, 2])
def test_the_shipped_loop_tolerates_an_arm_down_to_about_a_fifth_of_j_n(robot, ctrl_cfg, i):
    """Measured: 0.199 / 0.197 / 0.195 with the one-cycle torque delay, 0.177 / 0.174 /
    0.171 without; the delay costs margin."""
    j_n, Ts, poles, kp, kd = _joint(robot, ctrl_cfg, i)
    with_delay = smallest_inertia_ratio(j_n, Ts, poles, kp, kd)
    without = smallest_inertia_ratio(j_n, Ts, poles, kp, kd, torque_delay=False)
    assert 0.15 < without < with_delay < 0.25
    m = joint_loop_matrix
    assert spectral_radius(m(j_n, 0.9 * with_delay * j_n, Ts, poles, kp, kd)) > 1.0
    assert spectral_radius(m(j_n, 1.1 * with_delay * j_n, Ts, poles, kp, kd)) < 1.0
    # heavier is tolerated much further (the model turns weakly unstable near 10 × J_n:
    # spectral radius 1.00003 there for joint 3)
    assert spectral_radius(m(j_n, 5.0 * j_n, Ts, poles, kp, kd)) < 1.0


def test_bad_inertias_are_refused():
    with pytest.raises(ValueError, match=re.escape("j_n = 0.0, j_true = 1.0; accepted: both > 0")):
        joint_loop_matrix(0.0, 1.0, 1e-3, (-40.0, -41.0, -42.0), 27.0, 12.0)


def _hold(robot, ctrl_cfg, inertia: float, friction: bool) -> tuple[float, float]:
    """Hold q0_ref from 0.01 rad off on the rigid-joint PyBullet arm, the torque one cycle
    late and the angles quantised as on the bus; the last second's largest error [rad]
    and torque / limit."""
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    extra = {} if friction else {"coulomb": (0.0, 0.0, 0.0), "viscous": (0.0, 0.0, 0.0)}
    opts = plant_options(
        "steel-mount", reference_pose=q0, mount_x=None, inertia_scale=inertia, joints="rigid", **extra
    )
    counts = [d.counts_per_rad for d in load_bus().drives]
    plant = PybulletArmPlant(robot, opts)
    try:
        start = tuple(v + 0.01 for v in q0)
        plant.reset(start)
        ctrl = make_controller("proposed", robot, ctrl_cfg)
        ctrl.reset(start)
        refs = References(RefMode.JOINT, q=q0)
        tau, err, load = (0.0, 0.0, 0.0), [], []
        for _ in range(3000):
            q = tuple(round(v * c) / c for v, c in zip(plant.joint_angles(), counts, strict=True))
            cmd = ctrl.update(Measurement(q, 0.0), refs)  # type: ignore[arg-type]
            plant.step(tau)
            tau = cmd.tau
            err.append(float(np.max(np.abs(np.array(plant.joint_angles()) - q0))))
            load.append(float(np.max(np.abs(cmd.tau) / np.array(robot.torque_limits))))
    finally:
        plant.close()
    return max(err[-1000:]), max(load[-1000:])


def test_the_emulated_arm_below_the_margin_diverges_and_above_it_holds(robot, ctrl_cfg):
    """Frictionless, as the model: at 0.1 × J_n (half the margin) the hold runs to the
    torque limits (measured 0.043 rad), at 0.3 × it holds (measured 1.5e-4 rad at 1.3 %
    of the limits). With the harmonic drives' friction the small hold at 0.1 × is damped
    (measured 1e-4 rad), as the module text says."""
    err, load = _hold(robot, ctrl_cfg, 0.1, friction=False)
    assert load == pytest.approx(1.0) and err > 0.01
    err, load = _hold(robot, ctrl_cfg, 0.3, friction=False)
    assert err < 1e-3 and load < 0.05
    err, load = _hold(robot, ctrl_cfg, 0.1, friction=True)
    assert err < 1e-3 and load < 0.05
