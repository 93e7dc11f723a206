"""An in-process rigid-body model of the arm with a spring wall: the nominal plant.

Plain numpy, no bus: it is what the control-core tests and the first demo close the
loop on (the PyBullet emulator behind CAN frames is the real test bench). Horizontal
plane, so no gravity acts on the joints.

Model
-----
* Links: uniform rods of mass m1, m3, m5 and length l_i (centre of mass at mid-link,
  inertia m l²/12 about it); motors: point masses m2, m4 at joints 2 and 3.
* Reflected rotor inertia J_r,i N_i² on each joint (diagonal). By default it is chosen so
  that the diagonal of M(q) at a reference pose equals J_n, scaled by ``inertia_scale``;
  the off-diagonal coupling and the pose dependence are left in, so the observer has
  real work to do.
* Friction per joint: viscous b q̇ plus Coulomb f_c tanh(q̇ / v_s).
* M(q) q̈ + h(q, q̇) + friction = τ + J_tipᵀ F_tip + τ_push, with
  h = Σ m Jvᵀ (J̇v q̇) over the point masses (planar rotations add no velocity terms).
* Wall: a plane x = x_wall present from ``wall_from`` on; contact force
  F = max(0, k δ + c δ̇) with δ = x_tip - x_wall, pushing the tip toward -x.
  The load cell reads F cos φ (the end-effector axis) plus optional Gaussian noise.
* Integration: ``substeps`` semi-implicit Euler steps per control period, torque held
  (zero-order hold).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hpfc_base.kinematics import PlanarArm3, Vec3
from hpfc_base.robot import RobotConfig


@dataclass(frozen=True)
class PlantOptions:
    inertia_scale: float = 1.0  #: plant reflected inertia / nominal (1.0: M_ii(q_ref) = J_n)
    reference_pose: Vec3 = (0.0, 0.0, 0.0)  #: pose where diag M = scale · J_n
    viscous: Vec3 = (0.5, 0.4, 0.2)  #: b [N m s/rad]
    coulomb: Vec3 = (0.3, 0.25, 0.15)  #: f_c [N m]
    coulomb_velocity: float = 1e-3  #: v_s of the tanh [rad/s]
    wall_x: float | None = 0.48  #: wall plane x [m]; None: no wall
    #: the wall exists from this time on [s]: the start pose X(0) = [0.6, 0, 0] lies
    #: beyond any mount in front of X0_ref, so the mount is put in place after the move
    wall_from: float = 0.0
    wall_stiffness: float = 1e3  #: k [N/m] (a compliant wall; see docs/method.md)
    wall_damping: float = 50.0  #: c [N s/m]
    force_noise: float = 0.0  #: load-cell noise std [N]
    substeps: int = 4
    seed: int = 0
    push: object | None = field(default=None)  #: callable t -> joint torques, or None


class RigidArmPlant:
    """The nominal plant. ``step(tau)`` advances one control period."""

    def __init__(self, robot: RobotConfig, options: PlantOptions | None = None):
        self.opt = options or PlantOptions()
        self.Ts = robot.sample_time
        self.arm = PlanarArm3.from_lengths(robot.links.lengths)
        self._points = mass_points(robot)
        self._l = tuple(robot.links.lengths)
        self._rotor = reflected_inertia(robot, self.opt.reference_pose, self.opt.inertia_scale)
        self.q: Vec3 = (0.0, 0.0, 0.0)
        self.dq: Vec3 = (0.0, 0.0, 0.0)
        self.t = 0.0
        self.contact_force = 0.0
        self._rng = np.random.default_rng(self.opt.seed)

    def reset(self, q: Vec3, dq: Vec3 = (0.0, 0.0, 0.0)) -> None:
        self.q = (float(q[0]), float(q[1]), float(q[2]))
        self.dq = (float(dq[0]), float(dq[1]), float(dq[2]))
        self.t = 0.0
        self.contact_force = 0.0

    # --- dynamics -----------------------------------------------------------------
    def _mass_and_bias(self, q: Vec3, dq: Vec3) -> tuple[list[list[float]], list[float]]:
        return mass_and_bias(self._points, self._l, self._rotor, q, dq)

    def mass_matrix(self, q: Vec3) -> np.ndarray:
        return np.array(self._mass_and_bias(tuple(q), (0.0, 0.0, 0.0))[0])

    def _acceleration(self, q: Vec3, dq: Vec3, tau: Vec3) -> Vec3:
        M, h = self._mass_and_bias(q, dq)
        o = self.opt
        rhs = [
            tau[i] - h[i] - o.viscous[i] * dq[i] - o.coulomb[i] * math.tanh(dq[i] / o.coulomb_velocity)
            for i in range(3)
        ]
        self.contact_force = 0.0
        if o.wall_x is not None and self.t >= o.wall_from:
            X, J = self.arm.fk_jacobian(q)
            delta = X[0] - o.wall_x
            if delta > 0.0:
                ddelta = J[0][0] * dq[0] + J[0][1] * dq[1] + J[0][2] * dq[2]
                F = max(0.0, o.wall_stiffness * delta + o.wall_damping * ddelta)
                self.contact_force = F
                for i in range(3):
                    rhs[i] -= F * J[0][i]
        if o.push is not None:
            ext = o.push(self.t)  # type: ignore[operator]
            for i in range(3):
                rhs[i] += float(ext[i])
        return _solve3(M, rhs)

    def step(self, tau: Vec3) -> None:
        """Advance one control period T_s with τ held."""
        u = (float(tau[0]), float(tau[1]), float(tau[2]))
        n = self.opt.substeps
        dt = self.Ts / n
        q, dq = self.q, self.dq
        for _ in range(n):
            a = self._acceleration(q, dq, u)
            dq = (dq[0] + dt * a[0], dq[1] + dt * a[1], dq[2] + dt * a[2])
            q = (q[0] + dt * dq[0], q[1] + dt * dq[1], q[2] + dt * dq[2])
            self.t += dt
        self.q, self.dq = q, dq

    # --- sensors ------------------------------------------------------------------
    def joint_angles(self) -> Vec3:
        return self.q

    def load_cell(self) -> float:
        """Force along the end-effector axis [N], compression positive."""
        phi = self.q[0] + self.q[1] + self.q[2]
        f = self.contact_force * math.cos(phi)
        if self.opt.force_noise > 0:
            f += self._rng.normal(0.0, self.opt.force_noise)
        return float(f)

    def tip(self) -> Vec3:
        return self.arm.fk(self.joint_angles())


def _solve3(M: list[list[float]], b: list[float]) -> Vec3:
    """Solve the 3x3 system M x = b by Cramer's rule (M is symmetric positive definite)."""
    (a, bb, c), (d, e, f), (g, h, i) = M
    c00 = e * i - f * h
    c01 = f * g - d * i
    c02 = d * h - e * g
    det = a * c00 + bb * c01 + c * c02
    x0 = (b[0] * c00 + b[1] * (c * h - bb * i) + b[2] * (bb * f - c * e)) / det
    x1 = (b[0] * c01 + b[1] * (a * i - c * g) + b[2] * (c * d - a * f)) / det
    x2 = (b[0] * c02 + b[1] * (bb * g - a * h) + b[2] * (a * e - bb * d)) / det
    return (x0, x1, x2)


def mass_points(robot: RobotConfig) -> tuple[tuple[int, float, float, float], ...]:
    """(link index, distance along the link, mass, inertia about its COM) of the rods
    m1, m3, m5 and the motors m2, m4."""
    l1, l2, l3 = robot.links.lengths
    m1, m3, m5 = robot.links.masses
    m2, m4 = robot.links.motor_masses
    return (
        (0, l1 / 2, m1, m1 * l1 * l1 / 12),
        (0, l1, m2, 0.0),
        (1, l2 / 2, m3, m3 * l2 * l2 / 12),
        (1, l2, m4, 0.0),
        (2, l3 / 2, m5, m5 * l3 * l3 / 12),
    )


def mass_and_bias(
    points: tuple, lengths: tuple, rotor: tuple, q: Vec3, dq: Vec3
) -> tuple[list[list[float]], list[float]]:
    """M(q) and h(q, q̇) = Σ m Jvᵀ J̇v q̇, in scalar arithmetic (3x3 is too small
    for numpy to pay off)."""
    th = (q[0], q[0] + q[1], q[0] + q[1] + q[2])
    om = (dq[0], dq[0] + dq[1], dq[0] + dq[1] + dq[2])
    cs = [(math.cos(t), math.sin(t)) for t in th]
    M = [[0.0] * 3 for _ in range(3)]
    h = [0.0, 0.0, 0.0]
    for i in range(3):
        M[i][i] = rotor[i]
    for k, d, m, ic in points:
        # column j of Jv = Σ_{i=j..k} len_i u'(θ_i); J̇v q̇ = -Σ_{i<=k} len_i ω_i² u(θ_i)
        jx = [0.0, 0.0, 0.0]
        jy = [0.0, 0.0, 0.0]
        ax = ay = 0.0
        accx = accy = 0.0
        for i in range(k, -1, -1):
            length = d if i == k else lengths[i]
            c, s_ = cs[i]
            ax -= length * s_
            ay += length * c
            jx[i], jy[i] = ax, ay
            w2 = om[i] * om[i]
            accx -= length * w2 * c
            accy -= length * w2 * s_
        for a in range(k + 1):
            h[a] += m * (jx[a] * accx + jy[a] * accy)
            for b in range(k + 1):
                M[a][b] += m * (jx[a] * jx[b] + jy[a] * jy[b]) + ic
    return M, h


def rigid_body_mass_matrix(robot: RobotConfig, q: Vec3) -> np.ndarray:
    """M(q) of the links and motors alone (no rotor inertia)."""
    M, _ = mass_and_bias(mass_points(robot), tuple(robot.links.lengths), (0.0, 0.0, 0.0), q, (0.0, 0.0, 0.0))
    return np.array(M)


def reflected_inertia(robot: RobotConfig, reference_pose: Vec3, scale: float = 1.0) -> Vec3:
    """J_r N² per joint such that diag M(reference_pose) = scale · J_n."""
    M = rigid_body_mass_matrix(robot, reference_pose)
    rotor = tuple(scale * robot.nominal_inertia[i] - float(M[i, i]) for i in range(3))
    if min(rotor) < 0:
        raise ValueError("inertia_scale too small: rigid-body inertia alone exceeds it")
    return rotor  # type: ignore[return-value]
