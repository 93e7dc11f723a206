"""The in-process nominal plant: it is a test instrument, so it is tested too."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bus.rigid_arm import PlantOptions, RigidArmPlant

FRICTIONLESS = {"viscous": (0.0, 0.0, 0.0), "coulomb": (0.0, 0.0, 0.0)}


def kinetic_energy(p: RigidArmPlant) -> float:
    dq = np.array(p.dq)
    return 0.5 * dq @ p.mass_matrix(p.q) @ dq


def test_mass_matrix_is_symmetric_positive_definite_and_near_jn(robot):
    q_ref = (0.6, -1.8, 1.2)
    p = RigidArmPlant(robot, PlantOptions(reference_pose=q_ref))
    M = p.mass_matrix(q_ref)
    assert np.allclose(M, M.T, rtol=0, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    assert np.diag(M) == pytest.approx(robot.nominal_inertia, rel=1e-12)
    # coupling and pose dependence are left in: the IDOB has work to do
    assert abs(M[0, 1]) > 0.01
    assert not np.allclose(p.mass_matrix((0.0, 0.0, 0.0)), M)


def test_rigid_body_inertia_of_the_stretched_arm_about_joint_1(robot):
    """Hand computation: rods m l²/12 + m d², motors m d², at 0.1/0.2/0.3/0.4/0.5 m."""
    p = RigidArmPlant(robot, PlantOptions(reference_pose=(0.0, 0.0, 0.0), inertia_scale=1.0))
    m_rod, m_mot, ll = 0.22, 0.77, 0.2
    rb = 3 * m_rod * ll**2 / 12 + m_rod * (0.1**2 + 0.3**2 + 0.5**2) + m_mot * (0.2**2 + 0.4**2)
    assert p._rotor[0] == pytest.approx(robot.nominal_inertia[0] - rb, rel=1e-12)


def test_energy_is_conserved_without_friction_or_wall(robot):
    p = RigidArmPlant(robot, PlantOptions(wall_x=None, substeps=50, **FRICTIONLESS))
    p.reset((0.3, -1.0, 0.5), (1.0, -2.0, 3.0))
    e0 = kinetic_energy(p)
    for _ in range(2000):
        p.step((0.0, 0.0, 0.0))
    assert kinetic_energy(p) == pytest.approx(e0, rel=1e-5)  # measured 2e-7


def test_work_done_by_torque_equals_energy_gain(robot):
    p = RigidArmPlant(robot, PlantOptions(wall_x=None, substeps=50, **FRICTIONLESS))
    p.reset((0.3, -1.0, 0.5))
    tau = np.array([1.0, -0.5, 0.2])
    q0 = np.array(p.q)
    for _ in range(500):
        p.step(tuple(tau))
    work = tau @ (np.array(p.q) - q0)
    assert kinetic_energy(p) == pytest.approx(work, rel=1e-3)


def test_wall_force_and_load_cell_reading(robot):
    opt = PlantOptions(wall_x=0.5, wall_stiffness=1000.0, wall_damping=0.0, **FRICTIONLESS)
    p = RigidArmPlant(robot, opt)
    # tip at x = 0.51 with φ = 0: 10 mm into the wall -> 10 N along the tool axis
    q = p.arm.ik_closed_form((0.51, 0.0, 0.0), "up")
    p.reset(q)
    p.step((0.0, 0.0, 0.0))
    assert p.load_cell() == pytest.approx(10.0, rel=2e-3)
    # tilted tool: the cell reads the projection on its axis
    q = p.arm.ik_closed_form((0.51, 0.0, 0.3), "up")
    p.reset(q)
    p.step((0.0, 0.0, 0.0))
    assert p.load_cell() == pytest.approx(10.0 * math.cos(0.3), rel=5e-3)


def test_wall_absent_before_wall_from(robot):
    p = RigidArmPlant(robot, PlantOptions(wall_x=0.5, wall_from=0.01))
    p.reset((0.0, 0.0, 0.0))  # tip at 0.6, beyond the wall plane
    p.step((0.0, 0.0, 0.0))
    assert p.load_cell() == 0.0
    for _ in range(10):
        p.step((0.0, 0.0, 0.0))
    assert p.load_cell() > 10.0


def test_push_torque_moves_the_arm(robot):
    p = RigidArmPlant(robot, PlantOptions(wall_x=None, push=lambda t: (0.0, 5.0, 0.0), **FRICTIONLESS))
    p.reset((0.5, -1.5, 1.0))
    for _ in range(100):
        p.step((0.0, 0.0, 0.0))
    assert p.dq[1] > 0.1


def test_inertia_scale_too_small_is_refused(robot):
    with pytest.raises(ValueError, match="inertia_scale"):
        RigidArmPlant(robot, PlantOptions(inertia_scale=0.01))
