"""The PyBullet plant of the emulator: mass matrix against J_n, agreement with the numpy
rigid-body model, friction, and the closed loop through the whole CAN stack."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from bus_helpers import assert_reached_x0_then_held, bring_up, buses, emulator

from drivers.arm_io import ArmIO
from drivers.bus_config import load_bus
from hpfc_hil.control import make_controller
from hpfc_hil.control.idob import IdentityDisturbanceObserver
from hpfc_hil.loop.lockstep import run_over_bus
from hpfc_hil.paper import q0_reference, standard_phases
from sim_bus.pybullet_arm import Push, PybulletArmPlant, PybulletOptions
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant

NO_FRICTION = {"coulomb": (0.0, 0.0, 0.0), "viscous": (0.0, 0.0, 0.0)}


@pytest.fixture(scope="module")
def q0(robot, ctrl_cfg):
    return q0_reference(robot, ctrl_cfg.ik.elbow)


def test_mass_matrix_is_near_but_not_equal_to_jn(robot, q0):
    """Measured over 500 random poses: diagonal within 4.2 % of J_n, off-diagonal terms
    up to 6.1 % of J_n,i; at q0_ref the diagonal is J_n by construction."""
    p = PybulletArmPlant(robot, PybulletOptions(reference_pose=q0, mount_x=None))
    jn = np.array(robot.nominal_inertia)
    assert np.diag(p.mass_matrix(q0)) == pytest.approx(jn, rel=1e-9)
    rng = np.random.default_rng(0)
    diag_dev, off = 0.0, 0.0
    for _ in range(200):
        M = p.mass_matrix(tuple(rng.uniform(-2.5, 2.5, 3)))
        diag_dev = max(diag_dev, float(np.max(np.abs(np.diag(M) - jn) / jn)))
        off = max(off, float(np.max(np.abs(M - np.diag(np.diag(M))) / jn[:, None])))
    assert 0.01 < diag_dev < 0.05 and 0.01 < off < 0.07
    p.close()


def test_pybullet_agrees_with_the_numpy_rigid_body_model(robot, q0):
    pb_plant = PybulletArmPlant(robot, PybulletOptions(reference_pose=q0, mount_x=None, **NO_FRICTION))
    np_plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_x=None, substeps=10, **NO_FRICTION))
    pb_plant.reset(q0)
    np_plant.reset(q0)
    for _ in range(1000):
        pb_plant.step((1.0, -0.5, 0.2))
        np_plant.step((1.0, -0.5, 0.2))
    # measured: 1.4e-4 rad apart after 1 s and 0.19 rad of travel
    assert pb_plant.joint_angles() == pytest.approx(np_plant.joint_angles(), abs=5e-4)
    assert np.max(np.abs(np.subtract(pb_plant.joint_angles(), q0))) > 0.1
    pb_plant.close()


def test_stiction_holds_below_the_coulomb_level(robot, q0):
    p = PybulletArmPlant(robot, PybulletOptions(reference_pose=q0, mount_x=None))
    p.reset(q0)
    for _ in range(500):
        p.step((0.2, 0.0, 0.0))  # below f_c = 0.3 N m
    assert np.max(np.abs(np.subtract(p.joint_angles(), q0))) < 2e-4  # measured 9.5e-5 (creep)
    for _ in range(500):
        p.step((0.6, 0.0, 0.0))
    assert p.joint_angles()[0] - q0[0] > 0.01
    p.close()


@pytest.mark.parametrize("friction", [True, False])
def test_friction_is_seen_by_the_observer(robot, ctrl_cfg, q0, friction):
    """Constant 2 N m on joint 1: with friction τ̂_d,1 ≈ f_c + b q̇ (measured 0.416 against
    0.437, the observer's lag); without, τ̂_d,1 ≈ 0 (measured -0.001)."""
    opts = (
        PybulletOptions(reference_pose=q0, mount_x=None)
        if friction
        else PybulletOptions(reference_pose=q0, mount_x=None, **NO_FRICTION)
    )
    p = PybulletArmPlant(robot, opts)
    p.reset(q0)
    obs = IdentityDisturbanceObserver(robot.nominal_inertia, robot.sample_time, ctrl_cfg.idob.poles)
    obs.reset(q0)
    td, v = [], []
    for k in range(600):
        est = obs.correct(p.joint_angles())
        p.step((2.0, 0.0, 0.0))
        obs.predict((2.0, 0.0, 0.0))
        if k >= 300:
            td.append(est.tau_d[0])
            v.append(p.joint_state()[1][0])
    if friction:
        expected = opts.coulomb[0] + opts.viscous[0] * float(np.mean(v))
        assert float(np.mean(td)) == pytest.approx(expected, rel=0.10)
    else:
        assert abs(float(np.mean(td))) < 0.02
    p.close()


def test_closed_loop_through_the_can_stack_on_pybullet(robot, soft_cfg, q0):
    """Singular start pose → joint move to X0_ref → 2 N against the mount (the soft plant,
    the adaptive K_f: the touch 2.7 s after force on), every value through frames:
    emulated drives, virtual bus, ArmIO. Measured: force error over the last second of
    10 s 0.001 N."""
    cfg = load_bus()
    with buses(2) as (mbus, ebus):
        plant = PybulletArmPlant(robot, PybulletOptions(reference_pose=q0, mount_from=3.0))
        emu = emulator(ebus, cfg, plant)
        bring_up(mbus, emu, cfg)
        io = ArmIO(mbus, cfg)
        ctrl = make_controller("proposed", robot, soft_cfg)  # 10 mm/s against the soft contact
        run = run_over_bus(
            ctrl, io, standard_phases(q0, 2.0, 3.0, 10.0), plant.arm, robot.sample_time, q0, pump=emu.service
        )
        plant.close()
    tr = run.trace
    assert np.allclose(tr.X[0], (0.6, 0.0, 0.0), atol=1e-5)
    assert_reached_x0_then_held(tr, 2.0, force_tol=0.01)
    assert run.readings_incomplete == 0
    assert np.all(np.abs(run.permille) <= np.array([d.max_torque_permille for d in cfg.drives]))


def test_push_on_a_link_matches_the_jacobian_transpose_torque(robot, q0):
    """15 N along +y at the middle of link 2 (IV-C's hand): PyBullet's external force and
    the numpy model driven by τ = J_pointᵀ F agree (measured 2.4e-4 rad after 0.5 s)."""
    push = Push(link=2, start=0.0, stop=10.0, force=(0.0, 15.0), at=0.5, ramp=0.0)
    pbp = PybulletArmPlant(
        robot, PybulletOptions(reference_pose=q0, mount_x=None, pushes=(push,), **NO_FRICTION)
    )
    npp = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_x=None, substeps=10, **NO_FRICTION))

    def tau_push(_t):
        t1, t12 = npp.q[0], npp.q[0] + npp.q[1]
        jx = (-0.2 * math.sin(t1) - 0.1 * math.sin(t12), -0.1 * math.sin(t12), 0.0)
        jy = (0.2 * math.cos(t1) + 0.1 * math.cos(t12), 0.1 * math.cos(t12), 0.0)
        return tuple(jx[i] * push.force[0] + jy[i] * push.force[1] for i in range(3))

    npp = RigidArmPlant(robot, dataclasses.replace(npp.opt, push=tau_push))
    pbp.reset(q0)
    npp.reset(q0)
    for _ in range(500):
        pbp.step((0.0, 0.0, 0.0))
        npp.step((0.0, 0.0, 0.0))
    assert pbp.joint_angles() == pytest.approx(npp.joint_angles(), abs=1e-3)
    assert pbp.joint_angles()[0] - q0[0] > 0.1
    pbp.close()


def test_push_profile_is_trapezoidal():
    p = Push(link=1, start=1.0, stop=2.0, force=(1.0, 0.0), ramp=0.25)
    assert [p.scale(t) for t in (0.5, 1.0, 1.125, 1.5, 1.875, 2.0, 2.5)] == [0, 0, 0.5, 1, 0.5, 0, 0]


def test_lockstep_on_pybullet_is_bit_for_bit_repeatable(robot, ctrl_cfg, q0):
    """Same seed (load-cell noise included), same frames, same trajectory."""
    cfg = load_bus()
    runs = []
    for _ in range(2):
        with buses(2) as (mbus, ebus):
            plant = PybulletArmPlant(robot, PybulletOptions(reference_pose=q0, mount_from=0.5, seed=11))
            emu = emulator(ebus, cfg, plant)
            bring_up(mbus, emu, cfg)
            io = ArmIO(mbus, cfg)
            ctrl = make_controller("proposed", robot, ctrl_cfg)
            runs.append(
                run_over_bus(
                    ctrl,
                    io,
                    standard_phases(q0, 2.0, 0.5, 0.5),
                    plant.arm,
                    robot.sample_time,
                    q0,
                    pump=emu.service,
                )
            )
            plant.close()
    a, b = runs
    assert np.array_equal(a.trace.q, b.trace.q) and np.array_equal(a.trace.force, b.trace.force)
    assert np.array_equal(a.permille, b.permille)
    assert np.std(a.trace.force[:400]) > 0  # the noise is there (before contact: noise only)
