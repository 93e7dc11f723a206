"""Levenberg–Marquardt inverse kinematics, eqs. (16)-(21) — the "IK" block of Fig. 2.

One LM iteration per control cycle turns the workspace reference X^ref into the joint
set point q^ref:

    q^ref(k) = q(k) + q̃^ref(k)                              (16)
    q̃^ref(k) = H(k) M(k)                                    (17)
    H(k) = (J^T W_e J + W_n(k))^-1                          (18)
    M(k) = J^T W_e X_e(k) + β X_e(k)                        (19)
    W_e = diag(w1, w2, w3)                                  (20)
    W_n(k) = E_k I + λ I,   E_k = ½ X_e^T W_e X_e           (21)

with X_e = X^ref - FK(q(k)) and J = J_aco(q(k)). Readings chosen (docs/method.md):

* q(k) in (16) is the IK's own state, i.e. the previous set point q^ref(k-1). The IK is
  an integrator on the reference side that converges to FK⁻¹(X^ref) over cycles; the
  increment limit π rad/s then bounds the speed of the set point, which is what the paper
  says it is for (the motors' nominal 30 rpm).
* (21) as printed, diag(X_e), can be indefinite (X_e has negative entries) and mixes
  units; Sugihara's damping E_k = ½ X_e^T W_e X_e (which the paper cites as [23]) is used.
* The "+ X_e" of (19) is kept, scaled by β (``singular_bias``, 1 as printed): at the
  stretched singular pose q = 0 with X_e along x, J^T W_e X_e is exactly 0 and plain
  LM cannot move; the β X_e term is what moves it off the singularity. At a solution
  X_e = 0, so it does not move the fixed point. β = 0 gives plain Sugihara LM.
* The increment limit scales the whole step so that max_i |q̃_i| <= rate · T_s,
  keeping its direction (per-element clipping would bend the path).
"""

from __future__ import annotations

import numpy as np

from hpfc_base.kinematics import PlanarArm3
from hpfc_hil.control.types import Vec3


class LevenbergMarquardtIK:
    """Stateful one-iteration-per-cycle LM IK. Scalar arithmetic (hot path)."""

    __slots__ = ("arm", "bias", "lam", "max_step", "q", "w")

    def __init__(
        self,
        arm: PlanarArm3,
        weights: tuple[float, ...],
        damping_bias: float,
        max_step: float,
        singular_bias: float = 1.0,
    ):
        """``max_step``: bound on max_i |q̃_i| per iteration [rad] (π rad/s · T_s for the
        paper's increment limit)."""
        self.arm = arm
        self.w = (float(weights[0]), float(weights[1]), float(weights[2]))
        self.lam = float(damping_bias)
        self.max_step = float(max_step)
        self.bias = float(singular_bias)
        self.q: Vec3 = (0.0, 0.0, 0.0)

    def reset(self, q: Vec3) -> None:
        """Set the IK state (the set point the next iteration starts from)."""
        self.q = (float(q[0]), float(q[1]), float(q[2]))

    def step(self, X_ref: Vec3, q_from: Vec3 | None = None) -> Vec3:
        """One iteration of (16)-(21); returns and stores q^ref(k).

        ``q_from``: the q(k) of (16) to start from; default the IK's own state (the
        previous result).
        """
        q = self.q if q_from is None else q_from
        X, J = self.arm.fk_jacobian(q)
        e0, e1, e2 = X_ref[0] - X[0], X_ref[1] - X[1], X_ref[2] - X[2]
        w0, w1, w2 = self.w
        d = 0.5 * (w0 * e0 * e0 + w1 * e1 * e1 + w2 * e2 * e2) + self.lam  # E_k + λ
        # the φ row of J_aco is (1, 1, 1) (φ = q1 + q2 + q3), so its terms are w2 and f2
        (j00, j01, j02), (j10, j11, j12), _ = J
        # A = J^T W_e J + (E_k + λ) I (symmetric)
        a00 = w0 * j00 * j00 + w1 * j10 * j10 + w2 + d
        a01 = w0 * j00 * j01 + w1 * j10 * j11 + w2
        a02 = w0 * j00 * j02 + w1 * j10 * j12 + w2
        a11 = w0 * j01 * j01 + w1 * j11 * j11 + w2 + d
        a12 = w0 * j01 * j02 + w1 * j11 * j12 + w2
        a22 = w0 * j02 * j02 + w1 * j12 * j12 + w2 + d
        # M = J^T W_e X_e + β X_e
        f0, f1, f2 = w0 * e0, w1 * e1, w2 * e2
        b = self.bias
        m0 = j00 * f0 + j10 * f1 + f2 + b * e0
        m1 = j01 * f0 + j11 * f1 + f2 + b * e1
        m2 = j02 * f0 + j12 * f1 + f2 + b * e2
        # H M via the adjugate of the symmetric positive-definite A
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        c11 = a00 * a22 - a02 * a02
        c12 = a01 * a02 - a00 * a12
        c22 = a00 * a11 - a01 * a01
        det = a00 * c00 + a01 * c01 + a02 * c02
        s0 = (c00 * m0 + c01 * m1 + c02 * m2) / det
        s1 = (c01 * m0 + c11 * m1 + c12 * m2) / det
        s2 = (c02 * m0 + c12 * m1 + c22 * m2) / det
        big = max(abs(s0), abs(s1), abs(s2))
        if big > self.max_step:
            k = self.max_step / big
            s0, s1, s2 = s0 * k, s1 * k, s2 * k
        self.q = (q[0] + s0, q[1] + s1, q[2] + s2)
        return self.q


def lm_step_numpy(
    arm: PlanarArm3,
    q: np.ndarray,
    X_ref: np.ndarray,
    weights: np.ndarray,
    damping_bias: float,
    max_step: float,
    singular_bias: float = 1.0,
) -> np.ndarray:
    """The same iteration written plainly with numpy, as the reference the scalar
    :class:`LevenbergMarquardtIK` is tested and benchmarked against."""
    X = np.array(arm.fk(tuple(q)))
    J = np.array(arm.jacobian(tuple(q)))
    e = X_ref - X
    We = np.diag(weights)
    Wn = (0.5 * e @ We @ e + damping_bias) * np.eye(3)
    dq = np.linalg.solve(J.T @ We @ J + Wn, J.T @ We @ e + singular_bias * e)
    big = np.max(np.abs(dq))
    if big > max_step:
        dq = dq * (max_step / big)
    return q + dq
