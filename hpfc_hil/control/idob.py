"""Identity disturbance observer (IDOB), eqs. (4)-(11) — the "IDOB" block of Fig. 2.

Per joint the J_n-nominalised plant with the disturbance as an extra state,

    d/dt [q, q̇, τ_d] = Ā [q, q̇, τ_d] + B̄ τ,   y = C̄ [q, q̇, τ_d],
    Ā = [[0, 1, 0], [0, 0, -1/j_n], [0, 0, 0]],  B̄ = [0, 1/j_n, 0],  C̄ = [1, 0, 0]

(eqs. 5-9 written per joint: J_n is diagonal, so the 9-state system of the paper splits
into three 3-state ones; joint i gets the poles ``poles[3i:3i+3]``).

Discretisation (a choice, see docs/method.md): the plant is discretised exactly under a
zero-order hold on τ — Ā is nilpotent, so A_d = I + Ā T_s + Ā² T_s²/2 and
B_d = (I T_s + Ā T_s²/2) B̄ with no truncation — and the observer gain is then placed
*in discrete time* at z_i = exp(p_i T_s) for the paper's continuous poles p_i, in the
"current estimator" (predict / correct) form

    predict:  ζ⁻(k) = A_d ζ̂(k-1) + B_d τ_sat(k-1)
    correct:  ζ̂(k)  = ζ⁻(k) + L (y(k) - C̄ ζ⁻(k))

so that the estimation error obeys e(k) = (I - L C̄) A_d e(k-1) exactly and its
eigenvalues are exactly exp(p_i T_s). L comes from Ackermann's formula on the pair
(A_d, C̄ A_d). Discretising the continuous observer (10) by Euler or Tustin would move the
poles; placing them in discrete time keeps them by construction.

The observer is fed the *saturated* torque (Section IV: "a saturation function ... for the
plant input as well as for the IDOB input").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hpfc_hil.control.types import Vec3


@dataclass(frozen=True, slots=True)
class JointObserverDesign:
    """Discrete matrices and gain of one joint's observer."""

    j_n: float
    Ts: float
    poles: tuple[float, float, float]  #: continuous-time design poles [1/s]
    Ad: np.ndarray  #: 3x3 exact ZOH discretisation of Ā
    Bd: np.ndarray  #: 3-vector, B_d
    L: np.ndarray  #: 3-vector, current-estimator gain

    def error_matrix(self) -> np.ndarray:
        """(I - L C̄) A_d: the estimation-error transition matrix."""
        C = np.array([[1.0, 0.0, 0.0]])
        return (np.eye(3) - np.outer(self.L, C)) @ self.Ad


def design_joint_observer(j_n: float, Ts: float, poles: tuple[float, float, float]) -> JointObserverDesign:
    """Exact ZOH discretisation and discrete pole placement at exp(p·T_s)."""
    if not (j_n > 0 and Ts > 0):
        raise ValueError(f"j_n = {j_n!r}, T_s = {Ts!r}; accepted: both > 0")
    if any(not (p < 0 and math.isfinite(p)) for p in poles) or len(set(poles)) != 3:
        raise ValueError(f"poles = {poles!r}; accepted: three distinct finite negative numbers")
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0 / j_n], [0.0, 0.0, 0.0]])
    B = np.array([0.0, 1.0 / j_n, 0.0])
    Ad = np.eye(3) + A * Ts + A @ A * (Ts**2 / 2.0)  # exact: A³ = 0
    Bd = (np.eye(3) * Ts + A * (Ts**2 / 2.0)) @ B  # exact: A² B = 0
    C = np.array([1.0, 0.0, 0.0])
    Cp = C @ Ad  # output map of the current-estimator form
    obsv = np.vstack([Cp, Cp @ Ad, Cp @ Ad @ Ad])
    z = np.exp(np.asarray(poles) * Ts)
    coeffs = np.poly(z)  # z³ + a2 z² + a1 z + a0
    phi = np.linalg.matrix_power(Ad, 3) + coeffs[1] * Ad @ Ad + coeffs[2] * Ad + coeffs[3] * np.eye(3)
    L = phi @ np.linalg.solve(obsv, np.array([0.0, 0.0, 1.0]))
    return JointObserverDesign(j_n, Ts, tuple(float(p) for p in poles), Ad, Bd, L)  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class ObserverEstimate:
    q: Vec3
    dq: Vec3
    tau_d: Vec3


class IdentityDisturbanceObserver:
    """Three decoupled joint observers; state [q̂, q̇̂, τ̂_d] per joint.

    Call :meth:`correct` with the measured joint angles at the start of a cycle, then
    :meth:`predict` with the saturated torque sent in that cycle.
    """

    def __init__(self, nominal_inertia: tuple[float, ...], Ts: float, poles: tuple[float, ...]):
        if len(nominal_inertia) != 3 or len(poles) != 9:
            raise ValueError("IDOB needs 3 nominal inertias and 9 poles (3 per joint)")
        self.designs = tuple(
            design_joint_observer(float(nominal_inertia[i]), Ts, tuple(poles[3 * i : 3 * i + 3]))  # type: ignore[arg-type]
            for i in range(3)
        )
        # The nonzero entries of A_d, B_d and L as floats for the scalar hot path.
        self._coef = tuple(
            (
                float(d.Ad[0, 1]),
                float(d.Ad[0, 2]),
                float(d.Ad[1, 2]),
                float(d.Bd[0]),
                float(d.Bd[1]),
                float(d.L[0]),
                float(d.L[1]),
                float(d.L[2]),
            )
            for d in self.designs
        )
        self._q = [0.0, 0.0, 0.0]  # predicted state ζ⁻ between predict() and correct()
        self._dq = [0.0, 0.0, 0.0]
        self._td = [0.0, 0.0, 0.0]
        self.estimate = ObserverEstimate((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def reset(self, q0: Vec3, dq0: Vec3 = (0.0, 0.0, 0.0), tau_d0: Vec3 = (0.0, 0.0, 0.0)) -> None:
        """Set the initial state; Section IV-A sets q̂(0) from q0_ref."""
        self._q = [float(v) for v in q0]
        self._dq = [float(v) for v in dq0]
        self._td = [float(v) for v in tau_d0]
        self.estimate = ObserverEstimate(tuple(self._q), tuple(self._dq), tuple(self._td))  # type: ignore[arg-type]

    def correct(self, y: Vec3) -> ObserverEstimate:
        """Correct the prediction with the measured angles y(k) (eq. 10, ``L y`` term)."""
        q, dq, td = self._q, self._dq, self._td
        c0, c1, c2 = self._coef
        # per joint i: r = y_i - q_i; q_i += L_0 r; dq_i += L_1 r; td_i += L_2 r (written out:
        # the 1 kHz path)
        r = y[0] - q[0]
        q0, dq0, td0 = q[0] + c0[5] * r, dq[0] + c0[6] * r, td[0] + c0[7] * r
        r = y[1] - q[1]
        q1, dq1, td1 = q[1] + c1[5] * r, dq[1] + c1[6] * r, td[1] + c1[7] * r
        r = y[2] - q[2]
        q2, dq2, td2 = q[2] + c2[5] * r, dq[2] + c2[6] * r, td[2] + c2[7] * r
        q[0], q[1], q[2] = q0, q1, q2
        dq[0], dq[1], dq[2] = dq0, dq1, dq2
        td[0], td[1], td[2] = td0, td1, td2
        self.estimate = ObserverEstimate((q0, q1, q2), (dq0, dq1, dq2), (td0, td1, td2))
        return self.estimate

    def adjust_input(self, delta: Vec3) -> None:
        """The torque actually applied differed from the one :meth:`predict` was given by
        ``delta``: correct the prediction (it is linear in the input)."""
        q, dq = self._q, self._dq
        for i in range(3):
            _, _, _, b0, b1 = self._coef[i][:5]
            q[i] += b0 * delta[i]
            dq[i] += b1 * delta[i]

    def predict(self, tau: Vec3) -> None:
        """Propagate through A_d, B_d with the torque applied this cycle (saturated)."""
        q, dq, td = self._q, self._dq, self._td
        c0, c1, c2 = self._coef
        # per joint i, with u = τ_i: q_i ← q_i + a01 dq_i + a02 td_i + b0 u (the old dq_i);
        # dq_i ← dq_i + a12 td_i + b1 u
        u = tau[0]
        q[0] = q[0] + c0[0] * dq[0] + c0[1] * td[0] + c0[3] * u
        dq[0] = dq[0] + c0[2] * td[0] + c0[4] * u
        u = tau[1]
        q[1] = q[1] + c1[0] * dq[1] + c1[1] * td[1] + c1[3] * u
        dq[1] = dq[1] + c1[2] * td[1] + c1[4] * u
        u = tau[2]
        q[2] = q[2] + c2[0] * dq[2] + c2[1] * td[2] + c2[3] * u
        dq[2] = dq[2] + c2[2] * td[2] + c2[4] * u
