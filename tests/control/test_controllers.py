"""The three controllers closed around the in-process nominal plant (numpy rigid body
arm with a spring wall; no bus yet): the IV-B sequence in short.

Margins are stated against what was measured (tests/control/test_controllers.py, this run):
X error after the 3 s joint move 0.19-0.42 mm; mean force error over the last second of
10 s of force control at round-off for the baselines and 0.0033 / 0.0094 N (2 N / 5 N)
for the proposed method with the adaptive K_f, its standard deviation <= 0.001 N; y
within 0.04 mm, φ within 0.12 mrad.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hpfc_hil.control import Measurement, ProposedController, References, RefMode, make_controller
from hpfc_hil.control.pfc import design_pfc
from hpfc_hil.experiments.demo import Phase, run_closed_loop
from hpfc_hil.paper import X0_REF, q0_reference, standard_phases
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant

T_POS, T_FORCE = 3.0, 10.0  # the adaptive K_f approaches the soft wall 3 cm away at 10 mm/s


@pytest.fixture(scope="module")
def runs(robot, soft_cfg):
    q0 = q0_reference(robot, soft_cfg.ik.elbow)
    out = {}
    for name in ("proposed", "hpfc", "drac"):
        for fx in (2.0, 5.0):
            ctrl = make_controller(name, robot, soft_cfg, "5N" if fx > 3 else "2N")
            plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=T_POS))
            out[name, fx] = run_closed_loop(
                ctrl, plant, standard_phases(q0, fx, T_POS, T_FORCE), q_observer0=q0
            )
    return out


CASES = [(n, f) for n in ("proposed", "hpfc", "drac") for f in (2.0, 5.0)]


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]:g}N")
def test_joint_move_from_the_singular_pose_reaches_x0_ref(runs, case):
    tr = runs[case]
    assert np.allclose(tr.X[0], (0.6, 0.0, 0.0))  # started at the stretched singular pose
    i_end = np.flatnonzero(tr.mode == int(RefMode.FORCE))[0] - 1
    assert np.max(np.abs(tr.X[i_end] - np.array(X0_REF))) < 1e-3
    assert np.all(tr.force[: i_end + 1] == 0.0)


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]:g}N")
def test_force_mode_settles_at_the_reference_with_y_and_phi_held(runs, case):
    tr = runs[case]
    fx = case[1]
    last = slice(len(tr.t) - 1000, None)
    # the proposed method's adaptive K_f settles from above, slower (measured -0.0033 and
    # -0.0094 N over the last second); the baselines' errors are at round-off
    tol = 0.02 if case[0] == "proposed" else 0.005
    assert tr.force_filtered[last].mean() == pytest.approx(fx, abs=tol)
    assert tr.force_filtered[last].std() < 0.005
    assert np.max(np.abs(tr.X[last, 1])) < 1e-3
    assert np.max(np.abs(tr.X[last, 2])) < 3e-3


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]:g}N")
def test_commanded_torque_never_exceeds_the_limits(runs, robot, case):
    tau = runs[case].tau
    assert np.all(np.isfinite(tau))
    assert np.all(np.abs(tau) <= np.array(robot.torque_limits))
    # and the limits were reached: the joint move saturates
    assert np.any(np.abs(tau) == np.array(robot.torque_limits))


@pytest.mark.parametrize("name", ["proposed", "hpfc", "drac"])
def test_limits_hold_even_when_the_force_loop_goes_unstable(robot, ctrl_cfg, name):
    """A wall 10x stiffer than the nominal one makes every force loop with the paper's
    constant gains bounce (the proposed method's K_f = 10 F_x^ref here); the torque still
    never leaves ±τ_limit and nothing becomes non-finite."""
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    cfg = ctrl_cfg.with_force(law="constant")
    ctrl = make_controller(name, robot, cfg, "2N")
    plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=1.5, wall_stiffness=1e4))
    tr = run_closed_loop(ctrl, plant, standard_phases(q0, 2.0, 1.5, 2.0), q_observer0=q0)
    assert np.all(np.isfinite(tr.tau)) and np.all(np.abs(tr.tau) <= np.array(robot.torque_limits))
    assert tr.force.max() > 10.0  # it did hit hard


class DoubleIntegrators:
    """Exactly the observer's nominal model: j_n q̈ = τ, no disturbance at all."""

    def __init__(self, jn, Ts):
        self.jn, self.Ts = np.array(jn), Ts
        self.q, self.dq = np.zeros(3), np.zeros(3)

    def step(self, tau):
        a = np.asarray(tau) / self.jn
        self.q, self.dq = self.q + self.dq * self.Ts + 0.5 * a * self.Ts**2, self.dq + a * self.Ts


@pytest.mark.parametrize("name", ["proposed", "hpfc", "drac"])
def test_observer_is_fed_the_saturated_torque(robot, ctrl_cfg, name):
    """A 1.5 rad step saturates every joint for a while. The plant has no disturbance, so
    if the IDOB gets the torque the plant got, τ̂_d stays at round-off; fed the
    unsaturated torque it would read the difference (hundreds of N m) as a disturbance."""
    ctrl = make_controller(name, robot, ctrl_cfg, "5N")
    plant = DoubleIntegrators(robot.nominal_inertia, robot.sample_time)
    q0 = (0.5, -1.5, 1.0)
    plant.q = np.array(q0)
    ctrl.reset(q0)
    refs = References(RefMode.JOINT, q=(2.0, 0.0, -0.5))
    n_sat, worst = 0, 0.0
    for _ in range(1500):
        cmd = ctrl.update(Measurement(tuple(plant.q), 0.0), refs)
        plant.step(cmd.tau)
        n_sat += any(cmd.internals.saturated)
        worst = max(worst, float(np.max(np.abs(cmd.internals.tau_d_hat))))
    assert n_sat > 100
    assert worst < 1e-6


@pytest.mark.parametrize("name", ["hpfc", "drac"])
def test_baselines_workspace_move_from_the_singular_pose_needs_the_observer_start(robot, ctrl_cfg, name):
    """Section IV-A: with the IDOB started at q0_ref the baselines' workspace move from the
    stretched pose reaches X0_ref; started at 0 they "run out of control by singular
    point" — here: J⁺ has no x row at q = 0, so they never leave it."""
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    ends = {}
    for label, obs0 in (("q0_ref", q0), ("zero", (0.0, 0.0, 0.0))):
        ctrl = make_controller(name, robot, ctrl_cfg, "2N")
        plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_x=None))
        phases = [Phase(5.0, References(RefMode.WORKSPACE, X=X0_REF))]
        ends[label] = run_closed_loop(ctrl, plant, phases, q_observer0=obs0).X[-1]
    assert ends["q0_ref"] == pytest.approx(X0_REF, abs=1e-3)
    assert ends["zero"] == pytest.approx((0.6, 0.0, 0.0), abs=1e-6)


def test_proposed_workspace_mode_reaches_a_new_pose(robot, ctrl_cfg):
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    ctrl = ProposedController(robot, ctrl_cfg)
    plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_x=None))
    target = (0.40, 0.05, 0.1)
    tr = run_closed_loop(
        ctrl, plant, [Phase(3.0, References(RefMode.WORKSPACE, X=target))], q_start=q0, q_observer0=q0
    )
    assert tr.X[-1] == pytest.approx(target, abs=5e-4)


def test_t_ref_change_is_all_or_nothing(robot, ctrl_cfg):
    ctrl = ProposedController(robot, ctrl_cfg)
    before = [(p.kp, p.kd) for p in ctrl.pfc]
    with pytest.raises(ValueError, match="T_ref"):
        ctrl.set_t_ref((1.2, 0.5, 0.001))
    assert [(p.kp, p.kd) for p in ctrl.pfc] == before
    ctrl.set_t_ref((1.2, 0.5, 0.7))
    assert ctrl.t_ref == (1.2, 0.5, 0.7)
    assert ctrl.pfc[1].kp == design_pfc(0.5, robot.sample_time, 3).kp
    assert ctrl.pfc[1].kp == pytest.approx(27.297 / 0.25, rel=5e-3)  # k_p ≈ 27.3 / T_ref²


def test_runs_are_deterministic(robot, ctrl_cfg):
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    traces = []
    for _ in range(2):
        ctrl = make_controller("proposed", robot, ctrl_cfg)
        plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=0.5, force_noise=0.05))
        traces.append(run_closed_loop(ctrl, plant, standard_phases(q0, 2.0, 0.5, 0.5), q_observer0=q0))
    assert np.array_equal(traces[0].tau, traces[1].tau)


def test_unknown_controller_or_gain_set_is_refused(robot, ctrl_cfg):
    with pytest.raises(ValueError, match="accepted: proposed, hpfc, drac"):
        make_controller("pid", robot, ctrl_cfg)
    with pytest.raises(ValueError, match="accepted for hpfc: 2N, 5N"):
        make_controller("hpfc", robot, ctrl_cfg, "9N")


def test_force_gain_rule(robot, ctrl_cfg):
    ctrl = ProposedController(robot, ctrl_cfg)
    assert ctrl.force_gain(2.0) == 20.0 and ctrl.force_gain(5.0) == 50.0
    assert ctrl.force_gain(0.0) == ctrl_cfg.force.gain_floor
    assert math.isclose(2.0 / ctrl.force_gain(2.0), 5.0 / ctrl.force_gain(5.0))  # x̃ = 0.1 m free


def test_observer_follows_the_torque_actually_applied(robot, ctrl_cfg):
    """When the supervisor gates the torque to zero, the IDOB must be told: on a
    disturbance-free nominal plant τ̂_d then stays at round-off; without the correction it
    would read the controller's unsent torque as a disturbance."""
    for tell in (True, False):
        ctrl = make_controller("proposed", robot, ctrl_cfg)
        plant = DoubleIntegrators(robot.nominal_inertia, robot.sample_time)
        plant.q = np.array((0.5, -1.5, 1.0))
        ctrl.reset(tuple(plant.q))
        refs = References(RefMode.JOINT, q=(0.7, -1.5, 1.0))
        worst = 0.0
        for _ in range(300):
            cmd = ctrl.update(Measurement(tuple(plant.q), 0.0), refs)
            sent = (0.0, 0.0, 0.0)  # a gate that never lets torque through
            if tell:
                ctrl.torque_applied(sent)
            plant.step(sent)
            worst = max(worst, float(np.max(np.abs(cmd.internals.tau_d_hat))))
        if tell:
            assert worst < 1e-6
        else:
            assert worst > 1.0


def test_the_baselines_pinv_is_numpys_to_the_bit():
    """``control.base.pinv`` repeats ``np.linalg.pinv``'s steps without its checks: the same
    bits on random matrices, rank-deficient ones and the arm's Jacobians near the
    stretched, singular pose."""
    import numpy as np  # noqa: PLC0415

    from hpfc_base.kinematics import PlanarArm3  # noqa: PLC0415
    from hpfc_hil.config import load_robot  # noqa: PLC0415
    from hpfc_hil.control.base import pinv  # noqa: PLC0415

    rng = np.random.default_rng(7)
    mats = [rng.normal(size=(3, 3)) for _ in range(200)]
    mats += [np.outer(rng.normal(size=3), rng.normal(size=3)) for _ in range(50)]  # rank 1
    arm = PlanarArm3.from_lengths(load_robot().links.lengths)
    mats += [np.asarray(arm.jacobian((1e-6 * k, -2e-6 * k, 1e-6 * k))) for k in range(50)]
    for rcond in (1e-6, 1e-15):
        for a in mats:
            assert np.array_equal(pinv(a, rcond), np.linalg.pinv(a, rcond=rcond))
