"""Contract tests written to kill mutants (docs/mutation.md): the pure objects of the
control core (hpfc_hil/control), one call or one cycle at a time, against values derived
here from the paper's equations with plain numpy, not read back from the code.

A controller is "primed" by setting the IDOB state to (q̂, q̇̂, τ̂_d) and measuring exactly q̂:
the correction is then zero and the cycle runs on that estimate, so the acceleration
reference of each law can be checked against its equation:

* HPFC (41)-(44): q̈ = J⁺(K_phx S (X^ref - X̂) - K_dhx J q̇̂) + K_phf J^T (I - S)(F^ref - F);
* DRAC (45)-(46): q̈ = J⁺(K_px (X^ref - X̂) - K_dx J q̇̂ - J̇ q̇̂), with x^ref from (13)-(15);
* proposed (Fig. 2): one LM step to X^ref, then per joint PFC μ_1 = k_p (s - q̂) - k_d q̇̂ (39)
  clipped to the torque constraint (37);
* all three: τ = sat(J_n q̈ + τ̂_d) (35), and the IDOB is fed that saturated τ.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
from scipy.signal import place_poles

from hpfc_base.kinematics import PlanarArm3
from hpfc_hil.config import DracGains, HpfcGains
from hpfc_hil.control import (
    CONTROLLER_NAMES,
    Command,
    DracController,
    HpfcController,
    Measurement,
    ProposedController,
    References,
    RefMode,
    make_controller,
)
from hpfc_hil.control.base import IdobAccelerationController
from hpfc_hil.control.force_law import ForceLowPass, force_gain, implicit_x_reference
from hpfc_hil.control.idob import IdentityDisturbanceObserver, design_joint_observer
from hpfc_hil.control.inverse_kinematics import LevenbergMarquardtIK, lm_step_numpy
from hpfc_hil.control.pfc import JointPfc, design_pfc, forced_response
from hpfc_hil.control.saturation import saturate

NAN, INF = math.nan, math.inf
TS = 1e-3


def up(x: float) -> float:
    return math.nextafter(x, math.inf)


def down(x: float) -> float:
    return math.nextafter(x, -math.inf)


# --- saturation (Section IV: saturation at the plant and the IDOB input) --------------------


def test_saturate_flags_exactly_the_joints_it_clipped_or_zeroed():
    assert saturate((2.0, 0.5, NAN), (1.0, 1.0, 1.0)) == ((1.0, 0.5, 0.0), (True, False, True))
    assert saturate((NAN, 0.5, 2.0), (1.0, 1.0, 1.0)) == ((0.0, 0.5, 1.0), (True, False, True))
    assert saturate((0.5, -3.0, 0.25), (1.0, 2.0, 3.0)) == ((0.5, -2.0, 0.25), (False, True, False))
    assert saturate((0.5, 0.25, 4.0), (1.0, 2.0, 3.0)) == ((0.5, 0.25, 3.0), (False, False, True))


def test_saturate_turns_every_non_finite_torque_into_a_flagged_zero():
    assert saturate((NAN, INF, -INF), (1.0, 2.0, 3.0)) == ((0.0, 0.0, 0.0), (True, True, True))


def test_saturate_at_the_limit_passes_unflagged_and_one_float_beyond_clips():
    """Each joint has its own limit: 1, 2, 3 N m. At ±limit the torque passes and is not
    counted as clipped; the next float outside is clipped to the limit and flagged."""
    lim = (1.0, 2.0, 3.0)
    assert saturate((1.0, -2.0, 3.0), lim) == ((1.0, -2.0, 3.0), (False, False, False))
    assert saturate((-1.0, 2.0, -3.0), lim) == ((-1.0, 2.0, -3.0), (False, False, False))
    assert saturate((up(1.0), down(-2.0), up(3.0)), lim) == ((1.0, -2.0, 3.0), (True, True, True))
    assert saturate((down(-1.0), up(2.0), down(-3.0)), lim) == ((-1.0, 2.0, -3.0), (True, True, True))
    assert saturate((down(1.0), up(-2.0), 0.0), lim) == ((down(1.0), up(-2.0), 0.0), (False, False, False))


# --- force law, eqs. (13)-(15) ------------------------------------------------------------------


def test_implicit_force_law_sign_eq_15():
    """x^ref = x̂ + (F_x^ref - F_x)/K_f: 1 N short of a 2 N reference with K_f = 10 moves x^ref
    0.1 m forward; pressing 3 N against a 2 N reference moves it back."""
    assert implicit_x_reference(0.0, 2.0, 1.0, 10.0) == pytest.approx(0.1, abs=1e-15)
    assert implicit_x_reference(0.3, 2.0, 3.0, 20.0) == pytest.approx(0.25, abs=1e-15)
    assert implicit_x_reference(0.3, 2.0, 0.0, 20.0) == pytest.approx(0.4, abs=1e-15)


def test_force_gain_is_gain_per_newton_times_the_magnitude_never_below_the_floor():
    assert force_gain(2.0, 10.0, 1.0) == 20.0
    assert force_gain(-2.0, 10.0, 1.0) == 20.0
    assert force_gain(0.05, 10.0, 1.0) == 1.0
    assert force_gain(0.3, 10.0, 1.0) == pytest.approx(3.0, abs=1e-15)
    assert force_gain(0.0, 7.0, 2.5) == 2.5


@pytest.mark.parametrize("tf, ts", [(0.0, 1e-3), (0.05, 0.0), (-0.05, 1e-3), (0.05, -1e-3), (0.0, 0.0)])
def test_low_pass_refuses_a_time_constant_or_period_that_is_not_positive(tf, ts):
    with pytest.raises(ValueError, match=rf"^time_constant = {tf!r}, T_s = {ts!r}; accepted: both > 0$"):
        ForceLowPass(tf, ts)


def test_low_pass_accepts_the_smallest_positive_values():
    assert ForceLowPass(5e-324, 1e-3).a == 0.0  # exp(-inf): passes the input through
    assert ForceLowPass(0.05, 5e-324).a == 1.0


def test_low_pass_starts_at_zero_and_reset_sets_its_state():
    lp = ForceLowPass(0.05, 1e-3)
    a = math.exp(-0.02)
    assert lp.value == 0.0
    assert lp.update(2.0) == pytest.approx(2.0 * (1.0 - a), abs=1e-15)
    assert lp.update(-1.0) == pytest.approx(a * 2.0 * (1.0 - a) - (1.0 - a), abs=1e-15)
    lp.reset()
    assert lp.value == 0.0 and lp.update(0.0) == 0.0
    lp.reset(3)
    assert type(lp.value) is float and lp.value == 3.0
    assert lp.update(1.0) == pytest.approx(3.0 * a + (1.0 - a), abs=1e-15)


# --- inverse kinematics, eqs. (16)-(21) -------------------------------------------------------

ARM = PlanarArm3(0.2, 0.2, 0.2)


def test_ik_default_singular_bias_is_the_printed_plus_x_e_of_eq_19():
    """Eq. (19) as printed: M = J^T W_e X_e + X_e, i.e. β = 1 unless configured."""
    default = LevenbergMarquardtIK(ARM, (100.0, 50.0, 10.0), 1e-8, 10.0)
    assert default.bias == 1.0
    q, X = (0.3, -1.5, 1.0), (0.35, 0.1, 0.2)
    want = lm_step_numpy(ARM, np.array(q), np.array(X), np.array((100.0, 50.0, 10.0)), 1e-8, 10.0, 1.0)
    assert default.step(X, q_from=q) == pytest.approx(tuple(want), abs=1e-12)


def test_ik_starts_from_the_zero_pose_before_any_reset():
    ik = LevenbergMarquardtIK(ARM, (100.0, 50.0, 10.0), 1e-8, 10.0, 1.0)
    assert ik.q == (0.0, 0.0, 0.0)
    X = (0.45, 0.05, 0.1)
    want = lm_step_numpy(ARM, np.zeros(3), np.array(X), np.array((100.0, 50.0, 10.0)), 1e-8, 10.0, 1.0)
    assert ik.step(X) == pytest.approx(tuple(want), abs=1e-12)


@pytest.mark.parametrize("w", [(100.0, 50.0, 10.0), (3.0, 70.0, 0.5), (20.0, 1.0, 400.0)])
def test_ik_step_with_three_different_weights_equals_eqs_16_to_21(w):
    """Eq. (16)-(21) written out here: W_e = diag(w), W_n = (½ X_e^T W_e X_e + λ) I,
    q̃ = (J^T W_e J + W_n)^-1 (J^T W_e X_e + β X_e), J the analytic Jacobian (3)."""
    q = np.array((0.4, -1.1, 0.7))
    X = np.array((0.3, 0.2, -0.1))
    lam, beta = 1e-3, 0.7
    th = np.cumsum(q)
    lengths = np.array((0.2, 0.2, 0.2))
    X_now = np.array((lengths @ np.cos(th), lengths @ np.sin(th), th[-1]))
    J = np.array(
        [
            [-(lengths[i:] @ np.sin(th[i:])) for i in range(3)],
            [lengths[i:] @ np.cos(th[i:]) for i in range(3)],
            [1.0, 1.0, 1.0],
        ]
    )
    e = X - X_now
    We = np.diag(w)
    step = np.linalg.solve(J.T @ We @ J + (0.5 * e @ We @ e + lam) * np.eye(3), J.T @ We @ e + beta * e)
    ik = LevenbergMarquardtIK(ARM, w, lam, 10.0, beta)
    assert ik.step(tuple(X), q_from=tuple(q)) == pytest.approx(tuple(q + step), abs=1e-12)
    assert lm_step_numpy(ARM, q, X, np.array(w), lam, 10.0, beta) == pytest.approx(q + step, abs=1e-12)


# --- PFC, eqs. (22)-(40) ------------------------------------------------------------------------


@pytest.mark.parametrize("T_ref", [0.05, 0.3, 1.0, 4.0])
def test_closed_loop_poles_are_the_roots_of_the_denominator_of_eq_40(T_ref):
    """Eq. (40): (1 + T_s² k_p + T_s k_d) z² - (T_s k_d + 2) z + 1 — the backward-Euler image
    s = (1 - z⁻¹)/T_s of s² + k_d s + k_p, so each pole is 1/(1 - p T_s) for a root p of
    s² + k_d s + k_p; and by Vieta the sum and the product of the roots are
    (T_s k_d + 2)/a and 1/a with a = 1 + T_s² k_p + T_s k_d."""
    d = design_pfc(T_ref, TS, 3)
    z = d.closed_loop_poles()
    a = 1.0 + TS * TS * d.kp + TS * d.kd
    assert len(z) == 2
    assert complex(np.sum(z)).real == pytest.approx((TS * d.kd + 2.0) / a, rel=1e-12)
    assert complex(np.prod(z)).real == pytest.approx(1.0 / a, rel=1e-12)
    p = np.roots([1.0, d.kd, d.kp])
    want = np.sort_complex(1.0 / (1.0 - p * TS))
    assert np.sort_complex(z.astype(complex)) == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("n", [0, 4, -1])
def test_pfc_refuses_a_number_of_coincidence_points_outside_1_to_3(n):
    msg = rf"^coincidence_points = {n}; accepted: 1, 2 or 3$"
    with pytest.raises(ValueError, match=msg):
        design_pfc(1.0, TS, n)
    with pytest.raises(ValueError, match=msg):
        forced_response(10, TS, n)


def test_pfc_checks_the_number_of_points_before_t_ref():
    """n is refused first, whatever T_ref is."""
    with pytest.raises(ValueError, match=r"^coincidence_points = 4; accepted: 1, 2 or 3$"):
        design_pfc(NAN, TS, 4)


def test_pfc_default_is_three_coincidence_points_step_ramp_parabola():
    """Section III: three base functions (step, ramp, parabola) unless configured."""
    d = design_pfc(1.0, TS)
    assert d.n == 3 and d.h == (333, 500, 1000)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_pfc_design_keeps_y_b_and_f_fo_of_eq_33(n):
    """Y_b's column j is y_b(h_j); f_fo, the first row of (Y_b Y_b^T)^-1 Y_b, is for a square
    Y_b the x with Y_b x = e_1; and (39): k_p = f_fo · (1 - α^h), k_d = f_fo · h T_s."""
    d = design_pfc(0.8, TS, n)
    assert d.Yb == pytest.approx(np.column_stack([forced_response(hj, TS, n) for hj in d.h]), rel=1e-15)
    assert d.Yb @ d.f_fo == pytest.approx(np.eye(n)[0], abs=1e-9)
    alpha = math.exp(-3 * TS / 0.8)
    assert d.r_fi == pytest.approx(1.0 - alpha ** np.array(d.h), rel=1e-12)
    assert d.kp == pytest.approx(float(d.f_fo @ (1.0 - alpha ** np.array(d.h))), rel=1e-12)
    assert d.kd == pytest.approx(float(d.f_fo @ (np.array(d.h) * TS)), rel=1e-12)
    assert (d.T_ref, d.Ts) == (0.8, TS)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_pfc_accepts_one_to_three_coincidence_points(n):
    d = design_pfc(1.0, TS, n)
    assert d.n == n and len(d.h) == n and d.Yb.shape == (n, n)
    assert len(forced_response(10, TS, n)) == n


def test_forced_response_at_h_1_is_zero_and_h_0_is_refused():
    """y_b(1) = Σ_{i=0}^{0} (0 - i) ... = 0: one sample after rest the input has not acted."""
    assert list(forced_response(1, TS, 3)) == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"^h = 0; accepted: a whole number of samples >= 1$"):
        forced_response(0, TS, 3)


@pytest.mark.parametrize("T_ref", [NAN, INF, -INF, 0.0, -1.0])
def test_design_pfc_refuses_a_t_ref_that_is_not_a_finite_positive_number(T_ref):
    with pytest.raises(ValueError, match=rf"^T_ref = {T_ref!r}; accepted: a finite number > 0$"):
        design_pfc(T_ref, TS, 3)


@pytest.mark.parametrize("Ts", [0.0, -1e-3])
def test_design_pfc_refuses_a_period_that_is_not_positive(Ts):
    with pytest.raises(ValueError, match=r"^T_ref = 1.0; accepted: a finite number > 0$"):
        design_pfc(1.0, Ts, 3)


def test_design_pfc_message_names_the_points_and_the_minimum():
    """T_ref = 5 ms at 1 ms, n = 3: h = round(5/3, 5/2, 5/1) = (2, 2, 5), two equal."""
    with pytest.raises(ValueError) as e:
        design_pfc(0.005, TS, 3)
    assert str(e.value) == (
        "T_ref = 0.005 s gives coincidence points (2, 2, 5) at T_s = 0.001 s; accepted: "
        "T_ref >= 0.006 s so that they are distinct and >= 2 samples"
    )


def test_joint_pfc_constraint_at_exactly_the_bound_is_not_active():
    """(37): the constraint is active when the unconstrained μ_1 leaves the torque interval;
    at exactly the bound it is not (as for the saturation at exactly τ_limit)."""
    d = design_pfc(1.0, TS, 3)
    u = d.kp  # q̂ = q̇̂ = 0, s = 1: μ_1 = k_p
    assert JointPfc(1.0, TS, 3, 1.0, u).update(0.0, 0.0, 0.0, 1.0) == (u, u, False)
    assert JointPfc(1.0, TS, 3, 1.0, u).update(0.0, 0.0, 0.0, -1.0) == (-u, -u, False)
    assert JointPfc(1.0, TS, 3, 1.0, down(u)).update(0.0, 0.0, 0.0, 1.0) == (down(u), u, True)
    assert JointPfc(1.0, TS, 3, 1.0, down(u)).update(0.0, 0.0, 0.0, -1.0) == (-down(u), -u, True)


def test_joint_pfc_bounds_are_the_torque_interval_over_j_n():
    """(37): q̈ ∈ [(-τ_limit - τ̂_d)/j_n, (τ_limit - τ̂_d)/j_n] with j_n = 2, τ_limit = 3,
    τ̂_d = 1: [-2, 1]."""
    p = JointPfc(1.0, TS, 3, 2, 3)
    assert type(p.j_n) is float and type(p.tau_limit) is float
    assert p.update(0.0, 0.0, 1.0, 10.0)[0] == pytest.approx(1.0, abs=1e-15)
    assert p.update(0.0, 0.0, 1.0, -10.0)[0] == pytest.approx(-2.0, abs=1e-15)
    assert p.kp == design_pfc(1.0, TS, 3).kp and p.kd == design_pfc(1.0, TS, 3).kd


# --- IDOB, eqs. (4)-(11) ------------------------------------------------------------------------


def _reference_observer(jn: float, Ts: float, poles):
    """A_d, B_d of the extended model by hand (Ā nilpotent: the ZOH series ends at Ā²),
    L by scipy's pole placement on the dual pair (A_d^T, (C A_d)^T): eig(A_d - L C A_d) =
    exp(p T_s)."""
    Ad = np.array([[1.0, Ts, -(Ts**2) / (2 * jn)], [0.0, 1.0, -Ts / jn], [0.0, 0.0, 1.0]])
    Bd = np.array([Ts**2 / (2 * jn), Ts / jn, 0.0])
    CA = np.array([[1.0, 0.0, 0.0]]) @ Ad
    L = place_poles(Ad.T, CA.T, np.exp(np.array(poles) * Ts)).gain_matrix[0]
    return Ad, Bd, L


JN = (2.6683, 1.6772, 0.8155)
POLES = (-40.0, -41.0, -42.0, -60.0, -70.0, -80.0, -25.0, -30.0, -90.0)


def test_observer_design_matrices_and_gain_are_the_zoh_and_the_placed_poles():
    for i in range(3):
        d = design_joint_observer(JN[i], TS, POLES[3 * i : 3 * i + 3])
        Ad, Bd, L = _reference_observer(JN[i], TS, POLES[3 * i : 3 * i + 3])
        assert d.j_n == JN[i] and d.Ts == TS and d.poles == POLES[3 * i : 3 * i + 3]
        assert d.Ad == pytest.approx(Ad, abs=1e-15)
        assert d.Bd == pytest.approx(Bd, abs=1e-15)
        gain = d.L
        assert gain == pytest.approx(L, rel=1e-7)


def test_observer_runs_the_current_estimator_of_its_design():
    """predict ζ⁻ = A_d ζ̂ + B_d τ, correct ζ̂ = ζ⁻ + L (y - ζ⁻_q), per joint, checked for a
    few cycles against the matrices built in this file; the three joints differ in j_n and
    poles, so a mixed-up joint index shows."""
    obs = IdentityDisturbanceObserver(JN, TS, POLES)
    zeta = np.array([[0.1, -0.2, 0.3], [0.5, 0.4, -0.6], [-0.7, 0.8, 0.9]])  # rows: joints
    obs.reset(tuple(zeta[:, 0]), tuple(zeta[:, 1]), tuple(zeta[:, 2]))
    ref = [_reference_observer(JN[i], TS, POLES[3 * i : 3 * i + 3]) for i in range(3)]
    for k in range(4):
        y = (0.1 + 0.01 * k, 0.5 - 0.02 * k, -0.7 + 0.03 * k)
        est = obs.correct(y)
        for i in range(3):
            Ad, Bd, L = ref[i]
            zeta[i] = zeta[i] + L * (y[i] - zeta[i][0])
        assert est.q == pytest.approx(tuple(zeta[:, 0]), abs=1e-12)
        assert est.dq == pytest.approx(tuple(zeta[:, 1]), abs=1e-9)
        assert est.tau_d == pytest.approx(tuple(zeta[:, 2]), abs=1e-7)
        assert obs.estimate == est
        tau = (3.0 - k, -2.0 + k, 1.5)
        obs.predict(tau)
        for i in range(3):
            Ad, Bd, L = ref[i]
            zeta[i] = Ad @ zeta[i] + Bd * tau[i]


def test_a_new_observer_starts_from_rest_at_zero():
    """Before any reset the state is ζ = 0 for every joint: the first correction is L y."""
    obs = IdentityDisturbanceObserver(JN, TS, POLES)
    y = (0.1, -0.2, 0.3)
    est = obs.correct(y)
    for i in range(3):
        L = _reference_observer(JN[i], TS, POLES[3 * i : 3 * i + 3])[2]
        assert (est.q[i], est.dq[i], est.tau_d[i]) == pytest.approx(tuple(L * y[i]), rel=1e-7)


def test_observer_design_takes_integer_poles_as_the_same_floats():
    a = design_joint_observer(2.0, TS, (-40, -41, -42))
    b = design_joint_observer(2.0, TS, (-40.0, -41.0, -42.0))
    assert np.array_equal(a.L, b.L) and a.poles == b.poles and all(type(p) is float for p in a.poles)


def test_adjust_input_is_predicting_with_the_torque_plus_delta():
    a = IdentityDisturbanceObserver(JN, TS, POLES)
    b = IdentityDisturbanceObserver(JN, TS, POLES)
    for o in (a, b):
        o.reset((0.1, 0.2, 0.3), (1.0, -1.0, 0.5), (0.2, 0.3, -0.4))
    a.predict((1.0, 2.0, 3.0))
    a.adjust_input((-4.0, 0.5, 2.0))
    b.predict((-3.0, 2.5, 5.0))
    y = (0.11, 0.19, 0.31)
    ea, eb = a.correct(y), b.correct(y)
    for f in ("q", "dq", "tau_d"):
        assert getattr(ea, f) == pytest.approx(getattr(eb, f), rel=1e-12, abs=1e-12)


def test_observer_reset_defaults_to_rest_without_disturbance():
    obs = IdentityDisturbanceObserver(JN, TS, POLES)
    assert obs.estimate.q == obs.estimate.dq == obs.estimate.tau_d == (0.0, 0.0, 0.0)
    obs.reset((1.0, 2.0, 3.0), (4.0, 5.0, 6.0), (7.0, 8.0, 9.0))
    obs.reset((0.5, 0.6, 0.7))
    assert obs.estimate.dq == (0.0, 0.0, 0.0) and obs.estimate.tau_d == (0.0, 0.0, 0.0)
    obs.reset((1, 2, 3), (4, 5, 6), (7, 8, 9))
    e = obs.correct((1.0, 2.0, 3.0))
    assert (e.q, e.dq, e.tau_d) == ((1.0, 2.0, 3.0), (4.0, 5.0, 6.0), (7.0, 8.0, 9.0))
    assert all(type(v) is float for v in e.q + e.dq + e.tau_d)


@pytest.mark.parametrize(
    "jn, poles",
    [((1.0, 2.0), POLES), ((1.0, 2.0, 3.0, 4.0), POLES), (JN, POLES[:8]), (JN, (*POLES, -99.0))],
)
def test_observer_needs_three_inertias_and_nine_poles(jn, poles):
    with pytest.raises(ValueError, match=r"^IDOB needs 3 nominal inertias and 9 poles \(3 per joint\)$"):
        IdentityDisturbanceObserver(jn, TS, poles)


@pytest.mark.parametrize("jn, ts", [(0.0, TS), (-1.0, TS), (1.0, 0.0), (1.0, -TS)])
def test_observer_design_refuses_an_inertia_or_period_that_is_not_positive(jn, ts):
    with pytest.raises(ValueError, match=rf"^j_n = {jn!r}, T_s = {ts!r}; accepted: both > 0$"):
        design_joint_observer(jn, ts, (-40.0, -41.0, -42.0))


@pytest.mark.parametrize(
    "poles", [(0.0, -41.0, -42.0), (-40.0, -41.0, NAN), (-INF, -41.0, -42.0), (-40.0, -40.0, -42.0)]
)
def test_observer_design_refuses_a_pole_that_is_zero_non_finite_or_repeated(poles):
    msg = rf"^poles = {re.escape(repr(poles))}; accepted: three distinct finite negative numbers$"
    with pytest.raises(ValueError, match=msg):
        design_joint_observer(1.0, TS, poles)


def test_observer_design_accepts_tiny_positive_inertia_and_period_and_tiny_negative_poles():
    d = design_joint_observer(1e-300, 1e-300, (-1e-300, -2e-300, -3e-300))
    assert d.j_n == 1e-300


# --- the controllers: shared helpers ------------------------------------------------------------

LENGTHS = np.array((0.2, 0.2, 0.2))  # robot.yaml links.lengths


def fk(q) -> np.ndarray:
    th = np.cumsum(q)
    return np.array((LENGTHS @ np.cos(th), LENGTHS @ np.sin(th), th[-1]))


def jac(q) -> np.ndarray:
    """Eq. (3) written out: ∂x/∂q_i = -Σ_{k>=i} l_k sin θ_k, ∂y/∂q_i = Σ_{k>=i} l_k cos θ_k."""
    th = np.cumsum(q)
    return np.array(
        [
            [-(LENGTHS[i:] @ np.sin(th[i:])) for i in range(3)],
            [LENGTHS[i:] @ np.cos(th[i:]) for i in range(3)],
            [1.0, 1.0, 1.0],
        ]
    )


def jac_dot(q, dq, h: float = 1e-6) -> np.ndarray:
    """J̇ = dJ/dt along q̇, by a central difference."""
    q, dq = np.asarray(q), np.asarray(dq)
    return (jac(q + h * dq) - jac(q - h * dq)) / (2 * h)


def primed(ctrl, q, dq=(0.0, 0.0, 0.0), td=(0.0, 0.0, 0.0), q_reset=None):
    """Reset, then set the IDOB state to (q, dq, td): measuring q gives exactly that estimate."""
    ctrl.reset(q if q_reset is None else q_reset)
    ctrl.observer.reset(q, dq, td)
    return ctrl


def low_pass_first_sample(force: float, tf: float = 0.05) -> float:
    return (1.0 - math.exp(-TS / tf)) * force


@pytest.fixture(scope="module")
def robot3(robot):
    """robot.yaml with three different torque limits, so that a joint index mixed up shows."""
    return dataclasses.replace(robot, torque_limits=(20.0, 15.0, 10.0))


JN_ROBOT = np.array((2.6683, 1.6772, 0.8155))  # robot.yaml nominal_inertia
LIM3 = np.array((20.0, 15.0, 10.0))


def expected_tau(ddq, td, lim=LIM3):
    raw = JN_ROBOT * np.asarray(ddq) + np.asarray(td)
    return np.clip(raw, -lim, lim), raw, tuple(bool(v) for v in np.abs(raw) > lim)


def check_actuation(cmd: Command, ddq, q, dq, td, force: float, tf: float = 0.05):
    """τ = sat(J_n q̈ + τ̂_d) and the telemetry that goes with it."""
    tau, raw, clipped = expected_tau(ddq, td)
    i = cmd.internals
    assert i.ddq_ref == pytest.approx(tuple(ddq), abs=1e-9)
    assert cmd.tau == pytest.approx(tuple(tau), abs=1e-9)
    assert i.tau_unconstrained == pytest.approx(tuple(raw), abs=1e-9)
    assert i.saturated == clipped
    assert (i.q_hat, i.dq_hat, i.tau_d_hat) == (tuple(q), tuple(dq), tuple(td))
    assert i.X_hat == pytest.approx(tuple(fk(q)), abs=1e-12)
    assert i.force_filtered == pytest.approx(low_pass_first_sample(force, tf), abs=1e-15)


Q = (0.3, -1.2, 0.9)
DQ = (1.0, -0.8, 0.6)
TD = (0.5, -0.3, 0.2)

HPFC_GAINS = HpfcGains(k_phx=(30.0, 20.0, 10.0), k_dhx=(11.0, 9.0, 7.0), k_phf=(40.0, 30.0, 20.0))
DRAC_GAINS = DracGains(k_px=(15.0, 25.0, 35.0), k_dx=(7.0, 9.0, 12.0))


# --- HPFC, eqs. (41)-(44) -------------------------------------------------------------------------


def test_hpfc_workspace_mode_is_eq_43_with_s_the_identity(robot3, ctrl_cfg):
    ctrl = primed(HpfcController(robot3, ctrl_cfg, HPFC_GAINS), Q, DQ, TD)
    X_ref = tuple(fk(Q) + np.array((0.01, -0.02, 0.03)))
    cmd = ctrl.update(Measurement(Q, 1.5), References(RefMode.WORKSPACE, X=X_ref, fx=2.0))
    J = jac(Q)
    kp, kd = np.array(HPFC_GAINS.k_phx), np.array(HPFC_GAINS.k_dhx)
    ddq = np.linalg.pinv(J, rcond=1e-6) @ (kp * (np.array(X_ref) - fk(Q)) - kd * (J @ np.array(DQ)))
    check_actuation(cmd, ddq, Q, DQ, TD, 1.5)
    assert cmd.internals.X_ref == pytest.approx(X_ref, abs=0.0)
    assert cmd.internals.q_ref == Q


def test_hpfc_force_mode_adds_eq_44_on_x_and_masks_the_x_position_error(robot3, ctrl_cfg):
    ctrl = primed(HpfcController(robot3, ctrl_cfg, HPFC_GAINS), Q, DQ, TD)
    X_ref = tuple(fk(Q) + np.array((0.05, -0.02, 0.03)))
    F, fx = 1.5, 2.0
    cmd = ctrl.update(Measurement(Q, F), References(RefMode.FORCE, X=X_ref, fx=fx))
    J = jac(Q)
    kp, kd, kf = (np.array(v) for v in (HPFC_GAINS.k_phx, HPFC_GAINS.k_dhx, HPFC_GAINS.k_phf))
    S = np.array((0.0, 1.0, 1.0))
    f = low_pass_first_sample(F)
    ddq = np.linalg.pinv(J, rcond=1e-6) @ (kp * S * (np.array(X_ref) - fk(Q)) - kd * (J @ np.array(DQ)))
    ddq = ddq + kf * (J.T @ np.array((fx - f, 0.0, 0.0)))
    check_actuation(cmd, ddq, Q, DQ, TD, F)
    assert cmd.internals.X_ref == pytest.approx(X_ref, abs=0.0)


def test_hpfc_and_drac_joint_mode_is_a_pd_per_joint(robot3, ctrl_cfg):
    for q_ref, flags in (((1.8, -1.2, 0.9), (True, False, False)), ((0.3, -1.2, 2.9), (None, False, True))):
        for ctrl, kp, kd in (
            (HpfcController(robot3, ctrl_cfg, HPFC_GAINS), HPFC_GAINS.k_phx, HPFC_GAINS.k_dhx),
            (DracController(robot3, ctrl_cfg, DRAC_GAINS), DRAC_GAINS.k_px, DRAC_GAINS.k_dx),
        ):
            primed(ctrl, Q, DQ, TD)
            refs = References(RefMode.JOINT, q=q_ref, X=(9.0, 9.0, 9.0), fx=3.0)
            cmd = ctrl.update(Measurement(Q, 0.7), refs)
            ddq = np.array(kp) * (np.array(q_ref) - Q) - np.array(kd) * np.array(DQ)
            check_actuation(cmd, ddq, Q, DQ, TD, 0.7)
            # joint 1 only 1.5 rad off; then joint 3 2 rad off (clipped at its 10 N m)
            assert all(f is None or got == f for got, f in zip(cmd.internals.saturated, flags, strict=True))
            assert cmd.internals.q_ref == q_ref
            assert cmd.internals.X_ref == pytest.approx(tuple(fk(q_ref)), abs=1e-12)


def test_hpfc_uses_the_configured_pinv_rcond(robot3, ctrl_cfg):
    """At q = (0.3, 0.02, 0.01) the singular values of J are 1.87, 0.26 and 1.6e-3: a
    configured cut-off of 1e-2 drops the last one, NumPy's default would not."""
    cfg = dataclasses.replace(ctrl_cfg, hpfc=dataclasses.replace(ctrl_cfg.hpfc, pinv_rcond=1e-2))
    q = (0.3, 0.02, 0.01)
    ctrl = primed(HpfcController(robot3, cfg, HPFC_GAINS), q)
    X_ref = tuple(fk(q) + np.array((0.0, 0.001, 0.001)))
    cmd = ctrl.update(Measurement(q), References(RefMode.WORKSPACE, X=X_ref))
    J = jac(q)
    rhs = np.array(HPFC_GAINS.k_phx) * (np.array(X_ref) - fk(q))
    assert cmd.internals.ddq_ref == pytest.approx(tuple(np.linalg.pinv(J, rcond=1e-2) @ rhs), abs=1e-9)
    assert np.max(np.abs(np.linalg.pinv(J) @ rhs - np.linalg.pinv(J, rcond=1e-2) @ rhs)) > 1.0


# --- DRAC, eqs. (45)-(46) ---------------------------------------------------------------------------


def drac_ddq(q, dq, X_ref, gains=DRAC_GAINS, rcond=1e-6):
    J = jac(q)
    e = np.array(X_ref) - fk(q)
    dq = np.array(dq)
    rhs = np.array(gains.k_px) * e - np.array(gains.k_dx) * (J @ dq) - jac_dot(q, dq) @ dq
    return np.linalg.pinv(J, rcond=rcond) @ rhs


def test_drac_workspace_mode_is_eq_46(robot3, ctrl_cfg):
    ctrl = primed(DracController(robot3, ctrl_cfg, DRAC_GAINS), Q, DQ, TD)
    X_ref = tuple(fk(Q) + np.array((0.01, -0.02, 0.03)))
    cmd = ctrl.update(Measurement(Q, 1.5), References(RefMode.WORKSPACE, X=X_ref, fx=2.0))
    check_actuation(cmd, drac_ddq(Q, DQ, X_ref), Q, DQ, TD, 1.5)
    assert cmd.internals.X_ref == X_ref
    assert cmd.internals.q_ref == Q


def test_drac_force_mode_takes_x_ref_from_the_force_law_and_y_phi_from_the_reference(robot3, ctrl_cfg):
    """x^ref = x̂ + (F_x^ref - F_f)/K_f with K_f = 10 F_x^ref = 30, F_f the first low-pass
    sample of a 1.5 N reading; y^ref, φ^ref = X^ref[1], X^ref[2]."""
    ctrl = primed(DracController(robot3, ctrl_cfg, DRAC_GAINS), Q, DQ, TD)
    X = (0.9, 0.05, 0.4)
    cmd = ctrl.update(Measurement(Q, 1.5), References(RefMode.FORCE, X=X, fx=3.0))
    x_ref = fk(Q)[0] + (3.0 - low_pass_first_sample(1.5)) / 30.0
    assert cmd.internals.X_ref == pytest.approx((x_ref, 0.05, 0.4), abs=1e-12)
    check_actuation(cmd, drac_ddq(Q, DQ, (x_ref, 0.05, 0.4)), Q, DQ, TD, 1.5)


def test_drac_uses_the_configured_pinv_rcond(robot3, ctrl_cfg):
    cfg = dataclasses.replace(ctrl_cfg, drac=dataclasses.replace(ctrl_cfg.drac, pinv_rcond=1e-2))
    q = (0.3, 0.02, 0.01)
    ctrl = primed(DracController(robot3, cfg, DRAC_GAINS), q)
    X_ref = tuple(fk(q) + np.array((0.0, 0.001, 0.001)))
    cmd = ctrl.update(Measurement(q), References(RefMode.WORKSPACE, X=X_ref))
    want = drac_ddq(q, (0.0, 0.0, 0.0), X_ref, rcond=1e-2)
    assert cmd.internals.ddq_ref == pytest.approx(tuple(want), abs=1e-9)
    assert np.max(np.abs(drac_ddq(q, (0.0, 0.0, 0.0), X_ref, rcond=1e-15) - want)) > 1.0


def test_drac_at_the_near_singular_pose_stays_bounded_with_the_default_rcond(robot3, ctrl_cfg):
    """q2 = 1e-7: σ_min/σ_max ≈ 4e-9, below the configured 1e-6, so J⁺ drops it; with NumPy's
    default cut-off q̈ would be ~1e5 times larger."""
    q = (0.2, 1e-7, 0.0)
    ctrl = primed(DracController(robot3, ctrl_cfg, DRAC_GAINS), q)
    X_ref = tuple(fk(q) + np.array((0.001, 0.001, 0.001)))
    cmd = ctrl.update(Measurement(q), References(RefMode.WORKSPACE, X=X_ref))
    assert np.max(np.abs(cmd.internals.ddq_ref)) < 1.0
    want = drac_ddq(q, (0.0, 0.0, 0.0), X_ref, rcond=1e-6)
    assert cmd.internals.ddq_ref == pytest.approx(tuple(want), abs=1e-9)


# --- the proposed controller (Fig. 2) ---------------------------------------------------------------


def proposed_cfg(ctrl_cfg, **ik):
    """Three different T_ref and IK weights, β = 0.5: no two joints or weights alike."""
    return dataclasses.replace(
        ctrl_cfg,
        pfc=dataclasses.replace(ctrl_cfg.pfc, t_ref=(1.0, 0.5, 2.0)),
        ik=dataclasses.replace(ctrl_cfg.ik, weights=(100.0, 60.0, 10.0), singular_bias=0.5, **ik),
    )


def pfc_expected(s, q, dq, td, t_ref=(1.0, 0.5, 2.0), lim=LIM3):
    """Per joint μ_1 = k_p (s - q̂) - k_d q̇̂ (39), clipped to [(-τ_l - τ̂_d)/j_n, (τ_l - τ̂_d)/j_n]."""
    u, v, active = [], [], []
    for i in range(3):
        d = design_pfc(t_ref[i], TS, 3)
        unc = d.kp * (s[i] - q[i]) - d.kd * dq[i]
        lo, hi = (-lim[i] - td[i]) / JN_ROBOT[i], (lim[i] - td[i]) / JN_ROBOT[i]
        u.append(min(max(unc, lo), hi))
        v.append(unc)
        active.append(not lo <= unc <= hi)
    return np.array(u), np.array(v), tuple(active)


def check_proposed(cmd: Command, s, q, dq, td, force: float):
    u, v, active = pfc_expected(s, q, dq, td)
    i = cmd.internals
    assert i.q_ref == pytest.approx(tuple(s), abs=1e-12)
    assert i.ddq_ref == pytest.approx(tuple(u), rel=1e-12, abs=1e-12)
    assert cmd.tau == pytest.approx(tuple(np.clip(JN_ROBOT * u + td, -LIM3, LIM3)), abs=1e-9)
    assert i.tau_unconstrained == pytest.approx(tuple(JN_ROBOT * v + td), abs=1e-9)
    assert i.saturated == active
    assert (i.q_hat, i.dq_hat, i.tau_d_hat) == (tuple(q), tuple(dq), tuple(td))
    assert i.X_hat == pytest.approx(tuple(fk(q)), abs=1e-12)
    assert i.force_filtered == pytest.approx(low_pass_first_sample(force), abs=1e-15)


def test_proposed_joint_mode_runs_pfc_on_q_ref_and_reports_fk_of_it(robot3, ctrl_cfg):
    ctrl = primed(ProposedController(robot3, proposed_cfg(ctrl_cfg)), Q, DQ, TD)
    q_ref = (1.3, -1.35, 0.8)  # joint 1: k_p · 1 ≈ 27 rad/s² needs 73 N m > 20: constrained
    cmd = ctrl.update(Measurement(Q, 0.4), References(RefMode.JOINT, q=q_ref, X=(9.0, 9.0, 9.0), fx=2.0))
    check_proposed(cmd, q_ref, Q, DQ, TD, 0.4)
    assert cmd.internals.saturated == (True, False, False)
    assert cmd.internals.X_ref == pytest.approx(tuple(fk(q_ref)), abs=1e-12)
    assert ctrl.ik.q == q_ref  # the IK follows the joint reference (bumpless switch)


def test_proposed_workspace_mode_takes_one_lm_step_from_the_estimate(robot3, ctrl_cfg):
    """ik.anchor: estimate — q(k) of (16) is q̂(k), the step bounded by offset_limit (1 rad);
    the IK's own state (reset to another pose) is not used."""
    cfg = proposed_cfg(ctrl_cfg)
    assert cfg.ik.anchor == "estimate" and cfg.ik.offset_limit == 1.0
    ctrl = primed(ProposedController(robot3, cfg), Q, DQ, TD, q_reset=(0.5, -1.0, 0.6))
    X_ref = (0.3, 0.12, 0.1)
    cmd = ctrl.update(Measurement(Q, 0.0), References(RefMode.WORKSPACE, X=X_ref))
    s = lm_step_numpy(ARM, np.array(Q), np.array(X_ref), np.array((100.0, 60.0, 10.0)), 1e-8, 1.0, 0.5)
    check_proposed(cmd, s, Q, DQ, TD, 0.0)
    assert cmd.internals.X_ref == X_ref
    assert ctrl.ik.q == pytest.approx(tuple(s), abs=1e-12)


def test_proposed_force_mode_x_from_the_force_law_y_phi_from_the_reference(robot3, ctrl_cfg):
    """With the constant law (K_f = 10 F_x^ref = 30 N/m); the adaptive law has its own
    tests (tests/control/test_adaptive_force_gain.py)."""
    cfg = proposed_cfg(ctrl_cfg)
    cfg = cfg.with_force(law="constant")
    ctrl = primed(ProposedController(robot3, cfg), Q, DQ, TD)
    X = (0.9, 0.15, 0.4)
    cmd = ctrl.update(Measurement(Q, 1.5), References(RefMode.FORCE, X=X, fx=3.0))
    X_ref = (fk(Q)[0] + (3.0 - low_pass_first_sample(1.5)) / 30.0, 0.15, 0.4)
    assert cmd.internals.X_ref == pytest.approx(X_ref, abs=1e-12)
    s = lm_step_numpy(ARM, np.array(Q), np.array(X_ref), np.array((100.0, 60.0, 10.0)), 1e-8, 1.0, 0.5)
    check_proposed(cmd, s, Q, DQ, TD, 1.5)


def test_proposed_with_anchor_reference_steps_from_the_previous_set_point(robot3, ctrl_cfg):
    """ik.anchor: reference — q(k) of (16) is q^ref(k-1) (here the reset pose), the step
    bounded by increment_limit · T_s = π mrad."""
    cfg = proposed_cfg(ctrl_cfg, anchor="reference", increment_limit=math.pi)
    q0 = (0.5, -1.0, 0.6)
    ctrl = primed(ProposedController(robot3, cfg), Q, DQ, TD, q_reset=q0)
    assert ctrl.ik.max_step == pytest.approx(math.pi * 1e-3, rel=1e-15)
    X_ref = (0.3, 0.12, 0.1)
    cmd = ctrl.update(Measurement(Q, 0.0), References(RefMode.WORKSPACE, X=X_ref))
    s = lm_step_numpy(
        ARM, np.array(q0), np.array(X_ref), np.array((100.0, 60.0, 10.0)), 1e-8, math.pi * 1e-3, 0.5
    )
    assert np.max(np.abs(s - q0)) == pytest.approx(math.pi * 1e-3, rel=1e-12)
    check_proposed(cmd, s, Q, DQ, TD, 0.0)


def test_proposed_builds_its_ik_from_the_configuration(robot3, ctrl_cfg):
    cfg = proposed_cfg(ctrl_cfg, offset_limit=0.25, damping_bias=0.01)
    ik = ProposedController(robot3, cfg).ik
    assert (ik.w, ik.lam, ik.bias, ik.max_step) == ((100.0, 60.0, 10.0), 0.01, 0.5, 0.25)
    assert ik.arm == ARM


def test_proposed_designs_its_pfc_per_joint_from_the_configuration(robot3, ctrl_cfg):
    cfg = dataclasses.replace(
        proposed_cfg(ctrl_cfg),
        pfc=dataclasses.replace(ctrl_cfg.pfc, t_ref=(1.0, 0.5, 2.0), coincidence_points=2),
    )
    ctrl = ProposedController(robot3, cfg)
    assert ctrl.t_ref == (1.0, 0.5, 2.0)
    for i, p in enumerate(ctrl.pfc):
        assert p.design.n == 2 and p.kp == design_pfc((1.0, 0.5, 2.0)[i], TS, 2).kp
        assert (p.j_n, p.tau_limit) == (JN_ROBOT[i], LIM3[i])
    designs = ctrl.design_t_ref((0.7, 0.8, 0.9))
    assert [d.n for d in designs] == [2, 2, 2]
    assert [d.kd for d in designs] == [design_pfc(t, TS, 2).kd for t in (0.7, 0.8, 0.9)]
    assert ctrl.t_ref == (1.0, 0.5, 2.0)  # design_t_ref changes nothing


def test_proposed_set_t_ref_names_the_joint_it_refuses(robot3, ctrl_cfg):
    ctrl = ProposedController(robot3, proposed_cfg(ctrl_cfg))
    with pytest.raises(ValueError) as e:
        ctrl.set_t_ref((1.0, 0.001, 1.0))
    assert str(e.value).startswith("t_ref[1]: T_ref = 0.001 s gives coincidence points ")
    assert e.value.__cause__ is None and e.value.__suppress_context__
    assert ctrl.t_ref == (1.0, 0.5, 2.0)


@pytest.mark.parametrize("count", [2, 4])
def test_proposed_use_designs_with_another_count_than_three_raises_and_changes_nothing(
    robot3, ctrl_cfg, count
):
    ctrl = ProposedController(robot3, proposed_cfg(ctrl_cfg))
    d = design_pfc(0.3, TS, 3)
    before = [(p.design, p.kp, p.kd) for p in ctrl.pfc]
    with pytest.raises(ValueError):
        ctrl.use_designs((d,) * count)  # type: ignore[arg-type]
    assert [(p.design, p.kp, p.kd) for p in ctrl.pfc] == before
    ctrl.use_designs((d, d, d))
    assert [(p.design, p.kp, p.kd) for p in ctrl.pfc] == [(d, d.kp, d.kd)] * 3


# --- the shared base: observer input, torque_applied, reset --------------------------------------


def reference_idob(robot, ctrl_cfg, q, dq, td):
    obs = IdentityDisturbanceObserver(robot.nominal_inertia, robot.sample_time, ctrl_cfg.idob.poles)
    obs.reset(q, dq, td)
    obs.correct(q)
    return obs


def _next_estimate_and_reference(ctrl, robot3, ctrl_cfg, sent):
    """The controller's next internals after measuring y, and the reference observer's
    estimate for the same y when ``sent`` was the torque applied (from Q, DQ, TD)."""
    ref = reference_idob(robot3, ctrl_cfg, Q, DQ, TD)
    ref.predict(sent)
    y = (0.31, -1.19, 0.905)
    got = ctrl.update(Measurement(y), References(RefMode.JOINT, q=Q)).internals
    return got, ref.correct(y)


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_the_observer_is_fed_the_saturated_torque_of_the_cycle(robot3, ctrl_cfg, name):
    ctrl = primed(make_controller(name, robot3, ctrl_cfg), Q, DQ, TD)
    cmd = ctrl.update(Measurement(Q), References(RefMode.JOINT, q=(2.3, -1.2, 0.9)))
    assert cmd.internals.saturated[0] and abs(cmd.tau[0]) == 20.0
    got, want = _next_estimate_and_reference(ctrl, robot3, ctrl_cfg, cmd.tau)
    assert got.q_hat == pytest.approx(want.q, abs=1e-12)
    assert got.dq_hat == pytest.approx(want.dq, abs=1e-12)
    assert got.tau_d_hat == pytest.approx(want.tau_d, abs=1e-9)


def test_torque_applied_tells_the_observer_the_difference_once(robot3, ctrl_cfg):
    ctrl = primed(make_controller("hpfc", robot3, ctrl_cfg), Q, DQ, TD)
    cmd = ctrl.update(Measurement(Q), References(RefMode.JOINT, q=(0.4, -1.3, 1.0)))
    assert all(t != 0.0 for t in cmd.tau)
    ctrl.torque_applied(cmd.tau)  # what it computed was sent: nothing to tell
    sent = (1.0, -2.0, 0.5)
    ctrl.torque_applied(sent)
    ctrl.torque_applied(sent)  # the same torque again: no second correction
    got, want = _next_estimate_and_reference(ctrl, robot3, ctrl_cfg, sent)
    assert got.q_hat == pytest.approx(want.q, abs=1e-12)
    assert got.dq_hat == pytest.approx(want.dq, abs=1e-12)
    assert got.tau_d_hat == pytest.approx(want.tau_d, abs=1e-9)


@pytest.mark.parametrize("unit", [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)])
def test_torque_applied_corrects_a_difference_on_a_single_joint(robot3, ctrl_cfg, unit):
    """The last report differs from the one before on one joint only, by exactly 1 N m."""
    ctrl = primed(make_controller("drac", robot3, ctrl_cfg), Q, DQ, TD)
    ctrl.update(Measurement(Q), References(RefMode.JOINT, q=(0.4, -1.3, 1.0)))
    ctrl.torque_applied((0.0, 0.0, 0.0))
    ctrl.torque_applied(unit)
    got, want = _next_estimate_and_reference(ctrl, robot3, ctrl_cfg, unit)
    assert got.q_hat == pytest.approx(want.q, abs=1e-12)
    assert got.dq_hat == pytest.approx(want.dq, abs=1e-12)


def test_a_new_controller_has_sent_no_torque_yet(robot3, ctrl_cfg):
    """Before its first cycle a controller has sent nothing: a report of zero torque is no
    difference to correct."""
    told, untold = (make_controller("proposed", robot3, ctrl_cfg) for _ in range(2))
    told.torque_applied((0.0, 0.0, 0.0))
    refs = References(RefMode.JOINT, q=(0.4, -1.3, 1.0))
    assert told.update(Measurement(Q), refs) == untold.update(Measurement(Q), refs)


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_reset_forgets_the_filter_the_observer_and_the_last_torque(robot3, ctrl_cfg, name):
    """A controller used for a while and reset behaves exactly like a new one, also when
    the supervisor then reports a zero torque (no stale "last torque" to correct from)."""
    used = make_controller(name, robot3, ctrl_cfg)
    used.reset((0.1, 0.2, 0.3))
    for k in range(5):
        used.update(
            Measurement((0.1 + 0.01 * k, 0.2, 0.3), 4.0), References(RefMode.JOINT, q=(1.0, 0.0, 0.0))
        )
    fresh = make_controller(name, robot3, ctrl_cfg)
    outs = []
    for c in (used, fresh):
        c.reset(Q)
        c.torque_applied((0.0, 0.0, 0.0))
        refs = References(RefMode.JOINT, q=(0.4, -1.3, 1.0))
        outs.append(
            [c.update(Measurement(Q, 0.0), refs), c.update(Measurement((0.301, -1.2, 0.9), 0.0), refs)]
        )
    assert outs[0] == outs[1]
    assert outs[0][0].internals.force_filtered == 0.0
    assert outs[0][0].internals.q_hat == Q and outs[0][0].internals.dq_hat == (0.0, 0.0, 0.0)


def test_the_controller_uses_the_configured_force_gain_and_low_pass(robot3, ctrl_cfg):
    cfg = dataclasses.replace(
        ctrl_cfg,
        force=dataclasses.replace(
            ctrl_cfg.force, gain_per_newton=7.0, gain_floor=3.0, lowpass_time_constant=0.02
        ),
    )
    ctrl = primed(IdobAccelerationController(robot3, cfg), Q)
    assert ctrl.force_gain(2.0) == 14.0 and ctrl.force_gain(-2.0) == 14.0 and ctrl.force_gain(0.1) == 3.0
    assert ctrl.name == "base"
    ctrl = primed(DracController(robot3, cfg, DRAC_GAINS), Q)
    cmd = ctrl.update(Measurement(Q, 1.0), References(RefMode.FORCE, X=tuple(fk(Q)), fx=2.0))
    f = low_pass_first_sample(1.0, 0.02)
    assert cmd.internals.force_filtered == pytest.approx(f, abs=1e-15)
    assert cmd.internals.X_ref[0] == pytest.approx(fk(Q)[0] + (2.0 - f) / 14.0, abs=1e-12)


def test_base_holds_the_robot_values_per_joint(robot3, ctrl_cfg):
    ctrl = IdobAccelerationController(robot3, ctrl_cfg)
    assert ctrl.j_n == tuple(JN_ROBOT) and ctrl.tau_limit == tuple(LIM3) and ctrl.Ts == TS
    assert ctrl.arm == ARM


# --- the package: make_controller and the records --------------------------------------------------


def test_make_controller_builds_each_controller_with_the_chosen_gain_set(robot, ctrl_cfg):
    assert CONTROLLER_NAMES == ("proposed", "hpfc", "drac")
    p = make_controller("proposed", robot, ctrl_cfg)
    assert type(p) is ProposedController and p.name == "proposed"
    for name, cls, sets in (("hpfc", HpfcController, ctrl_cfg.hpfc), ("drac", DracController, ctrl_cfg.drac)):
        c = make_controller(name, robot, ctrl_cfg)
        assert type(c) is cls and c.name == name
        assert c.gains == sets.gain_sets["2N"]  # the default
        assert make_controller(name, robot, ctrl_cfg, "5N").gains == sets.gain_sets["5N"]


def test_make_controller_refusals_name_the_value_and_what_is_accepted(robot, ctrl_cfg):
    with pytest.raises(ValueError, match=r"^controller = 'pid'; accepted: proposed, hpfc, drac$"):
        make_controller("pid", robot, ctrl_cfg)
    for name in ("hpfc", "drac"):
        with pytest.raises(ValueError, match=rf"^gain_set = '9N'; accepted for {name}: 2N, 5N$"):
            make_controller(name, robot, ctrl_cfg, "9N")


def test_reference_and_measurement_defaults():
    assert (RefMode.JOINT, RefMode.WORKSPACE, RefMode.FORCE) == (0, 1, 2)
    r = References()
    assert (r.mode, r.q, r.X, r.fx) == (RefMode.JOINT, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    assert Measurement((1.0, 2.0, 3.0)).force == 0.0
