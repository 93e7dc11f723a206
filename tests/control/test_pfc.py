"""Predictive functional control, eqs. (22)-(40), checked against the method itself:
predictions are produced by simulating the internal model, the cost (30) is minimised
numerically, and the closed loop is simulated on an exactly discretised double
integrator."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hpfc_hil.control.pfc import JointPfc, coincidence_points, design_pfc, forced_response

TS = 1e-3
Aq = np.array([[1.0, TS], [0.0, 1.0]])
Bq = np.array([0.0, TS])


def simulate_model(x0: np.ndarray, u_seq: np.ndarray) -> float:
    """Output of the internal model (22)-(26) after len(u_seq) steps."""
    x = x0.astype(float).copy()
    for u in u_seq:
        x = Aq @ x + Bq * u
    return float(x[0])


def test_coincidence_points_and_alpha_for_t_ref_1s():
    assert coincidence_points(1.0, TS, 3) == (333, 500, 1000)
    d = design_pfc(1.0, TS, 3)
    assert d.alpha == pytest.approx(math.exp(-3e-3))


def _exact_gains(T_ref: float, h: tuple[int, ...]) -> tuple[float, float]:
    """k_p and k_d of (39) in exact rational arithmetic, by a route that shares nothing with
    the code: y_b(h) of (32) as the plain integer sums Σ_{i=0}^{h−1} (h−1−i) i^b (T_s powers
    kept apart), the n × n system Y_b f = e_1 solved by Gauss–Jordan elimination on
    Fractions (with n = len(h) coincidence points, Y_b is square and the least-squares
    solution of (33) is f_fo = Y_b^{-T} e_1), then k_p = f_fo · (1 − α^h), k_d = f_fo · h T_s."""

    ts = Fraction(1, 1000)
    n = len(h)
    Yb = [[sum((hj - 1 - i) * i**b for i in range(hj)) * ts ** (b + 2) for hj in h] for b in range(n)]
    # rows of Y_b are the base functions b, columns the coincidence points j:
    # f_fo = first row of (Y_b Y_b^T)^{-1} Y_b = Y_b^{-T} e_1, i.e. the x with Y_b x = e_1
    A = [[*Yb[b], Fraction(int(b == 0))] for b in range(n)]
    for c in range(n):
        p = next(r for r in range(c, n) if A[r][c] != 0)
        A[c], A[p] = A[p], A[c]
        A[c] = [v / A[c][c] for v in A[c]]
        for r in range(n):
            if r != c:
                A[r] = [a - A[r][c] * b for a, b in zip(A[r], A[c], strict=True)]
    f = [A[j][n] for j in range(n)]
    alpha = math.exp(-3e-3 / T_ref)
    kp = sum(float(fj) * (1.0 - alpha**hj) for fj, hj in zip(f, h, strict=True))
    kd = float(sum(fj * hj * ts for fj, hj in zip(f, h, strict=True)))
    return kp, kd


@pytest.mark.parametrize("T_ref", [0.5, 1.0, 1.2])
def test_equivalent_gains_equal_the_exact_rational_solution(T_ref):
    """(39) for n = 3 against _exact_gains (independent of the code's Faulhaber sums and numpy
    solve); for T_ref = 1 s they are k_p = 27.297, k_d = 12.012 (reported in docs/method.md)."""
    d = design_pfc(T_ref, TS, 3)
    kp, kd = _exact_gains(T_ref, d.h)
    assert d.kp == pytest.approx(kp, rel=1e-9)
    assert d.kd == pytest.approx(kd, rel=1e-9)


@pytest.mark.parametrize("T_ref, h", [(1.0, 1000), (0.5, 500)])
def test_one_coincidence_point_gives_the_closed_form_gains(T_ref, h):
    """n = 1: y_b(h) = T_s² h(h−1)/2, so k_p = 2(1 − α^h)/(T_s² h(h−1)) and
    k_d = 2/(T_s (h−1)) (for T_ref = 1 s: 1.902 33 and 2.002 00)."""
    d = design_pfc(T_ref, TS, 1)
    assert d.h == (h,)
    alpha = math.exp(-3 * TS / T_ref)
    assert d.kp == pytest.approx(2 * (1 - alpha**h) / (TS**2 * h * (h - 1)), rel=1e-12)
    assert d.kd == pytest.approx(2 / (TS * (h - 1)), rel=1e-12)


@pytest.mark.parametrize("h", [2, 7, 333])
def test_forced_response_equals_simulated_base_function_response(h):
    yb = forced_response(h, TS, 3)
    i = np.arange(h) * TS
    for b in range(3):
        assert yb[b] == pytest.approx(simulate_model(np.zeros(2), i**b), rel=1e-12, abs=1e-18)


@pytest.mark.parametrize("h", [1, 2, 3, 1000, 20_000, 60_000])
def test_forced_response_closed_form_equals_the_exact_integer_sum(h):
    """The closed form against the defining sum Σ (h-1-i) i^b in exact integers."""
    yb = forced_response(h, TS, 3)
    for b in range(3):
        exact = sum((h - 1 - i) * i**b for i in range(h))
        assert yb[b] == pytest.approx(exact * TS ** (b + 2), rel=1e-12, abs=0.0)


def test_design_at_the_longest_t_ref_is_exact_and_stable():
    """T_ref = 60 s (the config's upper bound): h = 20 000, 30 000, 60 000 samples; the
    design is made from the same sums as at 1 s, and the closed loop (40) is stable."""
    d = design_pfc(60.0, TS, 3)
    assert d.h == (20_000, 30_000, 60_000)
    assert np.all(np.abs(d.closed_loop_poles()) < 1.0)
    assert d.kp > 0 and d.kd > 0 and d.kp < design_pfc(1.0, TS, 3).kp


def mu_by_least_squares(T_ref: float, q: float, dq: float, s: float) -> np.ndarray:
    """Minimise V(k) of (30) directly: predictions from simulation, then lstsq."""
    h = coincidence_points(T_ref, TS, 3)
    alpha = math.exp(-3 * TS / T_ref)
    rows, rhs = [], []
    for hj in h:
        i = np.arange(hj) * TS
        rows.append([simulate_model(np.zeros(2), i**b) for b in range(3)])
        free = simulate_model(np.array([q, dq]), np.zeros(hj))
        target = s - alpha**hj * (s - q)  # T(k + h_j), eq. (27)
        rhs.append(target - free)
    return np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]


@given(
    T_ref=st.sampled_from([0.3, 0.7, 1.0, 1.2]),
    q=st.floats(-3, 3),
    dq=st.floats(-5, 5),
    s=st.floats(-3, 3),
)
@settings(max_examples=25, deadline=None)
def test_unconstrained_output_is_the_minimiser_of_v_and_equals_kp_kd_form(T_ref, q, dq, s):
    p = JointPfc(T_ref, TS, 3, j_n=1.0, tau_limit=1e12)
    mu = mu_by_least_squares(T_ref, q, dq, s)
    u, _, active = p.update(q, dq, 0.0, s)
    scale = 1.0 + abs(mu[0])
    assert not active
    assert u == pytest.approx(mu[0], abs=1e-6 * scale)
    assert u == pytest.approx(p.kp * (s - q) - p.kd * dq, abs=1e-9 * scale)
    assert p.design.solve_mu(q, dq, s) == pytest.approx(mu, rel=1e-6, abs=1e-6 * scale)


@pytest.mark.parametrize("T_ref", np.geomspace(0.01, 30.0, 25))
def test_closed_loop_poles_inside_unit_circle(T_ref):
    d = design_pfc(float(T_ref), TS, 3)
    assert np.max(np.abs(d.closed_loop_poles())) < 1.0  # eq. (40)
    # and the loop actually closed: exact ZOH double integrator with u = -kp q - kd q̇
    Ad = np.array([[1, TS], [0, 1]])
    Bd = np.array([[TS * TS / 2], [TS]])
    Acl = Ad - Bd @ np.array([[d.kp, d.kd]])
    assert np.max(np.abs(np.linalg.eigvals(Acl))) < 1.0


@pytest.mark.parametrize("T_ref", [0.2, 0.5, 1.0, 2.0, 5.0])
def test_step_response_settles_in_about_t_ref(T_ref):
    """Measured: the 5 % settling time is 1.12·T_ref for every T_ref (2 %: 1.42·T_ref),
    without overshoot: T_ref is the time constant of α, and 3/T_ref is the dominant
    closed-loop pole (e^-3 = 5 %)."""
    p = JointPfc(T_ref, TS, 3, j_n=1.0, tau_limit=1e12)
    q = dq = 0.0
    qs = []
    for _ in range(round(3 * T_ref / TS)):
        u, _, _ = p.update(q, dq, 0.0, 1.0)
        q, dq = q + dq * TS + 0.5 * u * TS * TS, dq + u * TS
        qs.append(q)
    qs = np.array(qs)
    t5 = (np.flatnonzero(np.abs(qs - 1.0) > 0.05)[-1] + 1) * TS
    assert t5 / T_ref == pytest.approx(1.12, abs=0.01)
    assert qs.max() <= 1.0 + 1e-6


@given(
    tau_d=st.floats(-200, 200),
    q=st.floats(-3, 3),
    dq=st.floats(-20, 20),
    s=st.floats(-3, 3),
    T_ref=st.sampled_from([0.1, 0.5, 1.0, 2.0]),
    j_n=st.sampled_from([0.8155, 1.6772, 2.6683]),
    tau_limit=st.sampled_from([12.672, 20.736]),
)
@settings(max_examples=300, deadline=None)
def test_torque_constraint_holds_for_any_disturbance_and_state(tau_d, q, dq, s, T_ref, j_n, tau_limit):
    p = JointPfc(T_ref, TS, 3, j_n, tau_limit)
    u, u_unc, active = p.update(q, dq, tau_d, s)
    tau = j_n * u + tau_d  # eq. (35)
    assert abs(tau) <= tau_limit * (1 + 1e-12)
    feasible = abs(j_n * u_unc + tau_d) <= tau_limit
    if feasible:
        assert u == u_unc and not active
    else:
        assert active and abs(abs(tau) - tau_limit) < 1e-9 * tau_limit


def test_clipping_is_the_constrained_optimum_of_v():
    """With μ1 bounded, V minimised over μ2, μ3 is smallest at the clipped μ1."""
    T_ref, q, dq, s = 1.0, 0.0, 0.0, 1.0
    d = design_pfc(T_ref, TS, 3)
    u_unc = d.kp * (s - q) - d.kd * dq
    hi = 0.4 * u_unc  # an active upper bound

    def best_v(mu1: float) -> float:
        e = np.array([hj * TS * dq for hj in d.h]) - d.r_fi * (s - q)
        Y = d.Yb.T  # rows: y_b(h_j)^T
        rest = np.linalg.lstsq(Y[:, 1:], -(e + Y[:, 0] * mu1), rcond=None)[0]
        r = e + Y[:, 0] * mu1 + Y[:, 1:] @ rest
        return float(r @ r)

    p = JointPfc(T_ref, TS, 3, j_n=1.0, tau_limit=hi)
    u, _, active = p.update(q, dq, 0.0, s)
    assert active and u == pytest.approx(hi)
    for mu1 in np.linspace(-hi, hi, 41)[:-1]:
        assert best_v(u) <= best_v(float(mu1))


def test_too_short_t_ref_is_rejected_with_the_accepted_range():
    with pytest.raises(ValueError, match=r"T_ref >= 0.006 s"):
        design_pfc(0.004, TS, 3)
