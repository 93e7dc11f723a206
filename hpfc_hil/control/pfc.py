"""Predictive functional control per joint, eqs. (22)-(40) — the "PFC" block of Fig. 2.

Internal model (22)-(26): the IDOB-nominalised joint is a double integrator, discretised
as the paper prints it,

    x_q(k+1) = [[1, T_s], [0, 1]] x_q(k) + [0, T_s] u(k),   y = [1, 0] x_q,

with u = q̈^ref. Note that B_q = [0, T_s] is the forward-Euler discretisation of 1/s²
(the exact ZOH one is [T_s²/2, T_s]); we keep the paper's model.

Reference trajectory (27)-(28): T(k+i) = s - α^i (s - y(k)), α = exp(-3 T_s / T_ref);
s is held constant over the horizon (the set point from IK or q0_ref).

Coincidence points (29): h_j = round(T_ref / (T_s (n - j + 1))), j = 1..n
(333, 500, 1000 samples for T_ref = 1 s, n = 3).

Base functions (32): step, ramp and parabola, u(k+i) = Σ_b μ_b (i T_s)^b, i = 0..h-1, so
the forced response at h is y_b(h)_b = Σ_{i=0}^{h-1} C_q A_q^{h-1-i} B_q (i T_s)^b
= Σ_i (h-1-i) T_s² (i T_s)^b.

Closed form (33): with e_j = C_q (A_q^{h_j} - I) x_q + (α^{h_j} - 1)(s - y),
μ = -(Σ_j y_b(h_j) y_b(h_j)^T)^-1 Σ_j e_j y_b(h_j); u(k) = μ_1. Because e_j is linear in
(s - q̂) and q̇̂, μ_1 = k_p (s - q̂) - k_d q̇̂ exactly (eq. 39), with k_p, k_d computed
once per T_ref.

Torque constraint (34)-(37): τ = j_n q̈^ref + τ̂_d must stay in ±τ_limit, i.e.
q̈^ref ∈ [(-τ_limit - τ̂_d)/j_n, (τ_limit - τ̂_d)/j_n]. The QP "minimise V subject to
that bound on μ_1" is solved exactly by clipping μ_1: V minimised over the other μ for a
fixed μ_1 is a convex parabola in μ_1 whose minimum is the unconstrained μ_1 (docs/method.md).
The interval is never empty (τ_limit > 0), whatever τ̂_d is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class PfcDesign:
    """Everything PFC precomputes for one joint and one T_ref."""

    T_ref: float
    Ts: float
    n: int
    alpha: float  #: eq. (28)
    h: tuple[int, ...]  #: coincidence points, eq. (29)
    Yb: np.ndarray  #: n x n, column j = y_b(h_j)
    f_fo: np.ndarray  #: first row of (Σ y_b y_b^T)^-1 [y_b(h_1) ... y_b(h_n)]
    r_fi: np.ndarray  #: 1 - α^{h_j}
    kp: float  #: eq. (39) [1/s²]
    kd: float  #: eq. (39) [1/s]

    def solve_mu(self, q_hat: float, dq_hat: float, s: float) -> np.ndarray:
        """All n coefficients μ of (33), for inspection and tests."""
        e = np.array([hj * self.Ts * dq_hat for hj in self.h]) - self.r_fi * (s - q_hat)
        G = self.Yb @ self.Yb.T
        return -np.linalg.solve(G, self.Yb @ e)

    def closed_loop_poles(self) -> np.ndarray:
        """Roots of the denominator of G(z), eq. (40)."""
        Ts, kp, kd = self.Ts, self.kp, self.kd
        return np.roots([1.0 + Ts * Ts * kp + Ts * kd, -(Ts * kd + 2.0), 1.0])


def coincidence_points(T_ref: float, Ts: float, n: int) -> tuple[int, ...]:
    """Eq. (29): h_j = T_ref / (T_s (n - j + 1)), rounded to whole samples."""
    return tuple(round(T_ref / (Ts * (n - j + 1))) for j in range(1, n + 1))


def forced_response(h: int, Ts: float, n: int) -> np.ndarray:
    """y_b(h): output at sample h of the internal model from rest, per base function.

    y_b(h)_b = Σ_{i=0}^{h-1} (h-1-i) T_s² (i T_s)^b = T_s^{b+2} (m S_b(m) - S_{b+1}(m)), m = h-1,
    with the power sums S_p(m) = Σ_{i=0}^{m} i^p in closed form (Faulhaber), so the cost is
    O(n) whatever h is: m(m+1)/2, (m-1)m(m+1)/6 and (m-1)m²(m+1)/12 for b = 0, 1, 2.
    Computed in exact integers, then scaled."""
    if not 1 <= n <= 3:
        raise ValueError(f"coincidence_points = {n!r}; accepted: 1, 2 or 3")
    m = int(h) - 1
    if m < 0:
        raise ValueError(f"h = {h!r}; accepted: a whole number of samples >= 1")
    sums = (m * (m + 1) // 2, (m - 1) * m * (m + 1) // 6, (m - 1) * m * m * (m + 1) // 12)
    return np.array([float(sums[b]) * Ts ** (b + 2) for b in range(n)])


def design_pfc(T_ref: float, Ts: float, n: int = 3) -> PfcDesign:
    """Precompute α, h_j, y_b(h_j) and the gains of (39) for one joint."""
    if not (1 <= n <= 3):
        raise ValueError(f"coincidence_points = {n!r}; accepted: 1, 2 or 3")
    if not (math.isfinite(T_ref) and T_ref > 0 and Ts > 0):
        raise ValueError(f"T_ref = {T_ref!r}; accepted: a finite number > 0")
    h = coincidence_points(T_ref, Ts, n)
    if T_ref < 2 * n * Ts or h[0] < 2 or len(set(h)) != n:
        raise ValueError(
            f"T_ref = {T_ref:g} s gives coincidence points {h} at T_s = {Ts:g} s; accepted: "
            f"T_ref >= {2 * n * Ts:g} s so that they are distinct and >= 2 samples"
        )
    alpha = math.exp(-3.0 * Ts / T_ref)
    Yb = np.column_stack([forced_response(hj, Ts, n) for hj in h])
    G = Yb @ Yb.T
    f_fo = np.linalg.solve(G, Yb)[0]
    r_fi = np.array([1.0 - alpha**hj for hj in h])
    kp = float(f_fo @ r_fi)
    kd = float(f_fo @ (np.array(h) * Ts))
    return PfcDesign(T_ref, Ts, n, alpha, h, Yb, f_fo, r_fi, kp, kd)


class JointPfc:
    """PFC of one joint with the torque constraint (37)."""

    __slots__ = ("design", "j_n", "kd", "kp", "tau_limit")

    def __init__(self, T_ref: float, Ts: float, n: int, j_n: float, tau_limit: float):
        self.j_n = float(j_n)
        self.tau_limit = float(tau_limit)
        self.design = design_pfc(T_ref, Ts, n)
        self.kp = self.design.kp
        self.kd = self.design.kd

    def update(self, q_hat: float, dq_hat: float, tau_d_hat: float, s: float) -> tuple[float, float, bool]:
        """Return (q̈^ref, unconstrained q̈^ref, constraint active) under (37)."""
        u = self.kp * (s - q_hat) - self.kd * dq_hat
        lo = (-self.tau_limit - tau_d_hat) / self.j_n
        hi = (self.tau_limit - tau_d_hat) / self.j_n
        if u > hi:
            return hi, u, True
        if u < lo:
            return lo, u, True
        return u, u, False
