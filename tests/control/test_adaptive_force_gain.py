"""The adaptive force gain (hpfc_hil/control/force_law.py, ``force.law: adaptive``) against
expectations worked out here, not read back from the code: the damping of the linearised
force-loop model T_f s³ + (1 + T_f k_d) s² + k_d s + G from numpy's roots, the closed form
G* = (k_d / 2ζ)² when T_f = 0, the stiffness of a simulated contact, and bounds derived by
hand from the rate limits.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hpfc_hil.control import Measurement, ProposedController, References, RefMode
from hpfc_hil.control.force_law import (
    AdaptiveForceGain,
    AdaptiveGainParams,
    ForceLowPass,
    implicit_x_reference,
    loop_gain_for_damping,
)
from hpfc_hil.control.pfc import design_pfc
from hpfc_hil.paper import q0_reference

T_F = 0.05  #: controller.yaml force.lowpass_time_constant [s]
ZETA = 0.7  #: controller.yaml force.damping_ratio
#: the law's v_a when nobody sets one (AdaptiveGainParams' default; the controller sets
#: the derived one when force control starts, tests/control/test_contact_reflex.py)
V_A = 0.002


def model_damping(loop_gain: float, kd: float, t_f: float) -> float:
    """Damping ratio of the least damped complex pair of T_f s³ + (1 + T_f k_d) s² + k_d s + G,
    from numpy's roots (1.0 when every root is real)."""
    coeffs = (t_f, 1.0 + t_f * kd, kd, loop_gain) if t_f > 0 else (1.0, kd, loop_gain)
    roots = np.roots(coeffs)
    assert np.all(roots.real < 0), f"unstable at G = {loop_gain}: {roots}"
    pair = [r for r in roots if abs(r.imag) > 1e-12 * abs(r)]
    return min(-r.real / abs(r) for r in pair) if pair else 1.0


def params_of(force_cfg, **overrides) -> AdaptiveGainParams:
    return AdaptiveGainParams.of(force_cfg, **overrides)


def make_law(robot, ctrl_cfg, t_ref: float = 1.0, **overrides) -> AdaptiveForceGain:
    d = design_pfc(t_ref, robot.sample_time, ctrl_cfg.pfc.coincidence_points)
    params = params_of(ctrl_cfg.force, **overrides)
    return AdaptiveForceGain(params, d.kp, d.kd, ctrl_cfg.force.lowpass_time_constant, robot.sample_time)


def adaptive(ctrl_cfg, t_ref=None):
    cfg = ctrl_cfg.with_force(law="adaptive")
    if t_ref is not None:
        cfg = dataclasses.replace(cfg, pfc=dataclasses.replace(cfg.pfc, t_ref=t_ref))
    return cfg


def test_the_configuration_is_the_one_these_expectations_assume(robot, ctrl_cfg):
    f = ctrl_cfg.force
    assert (f.lowpass_time_constant, f.damping_ratio, f.gain_per_newton) == (T_F, ZETA, 10.0)
    assert (f.gain_max, f.contact_fraction, f.min_deflection) == (1e6, 0.2, 1e-5)
    assert AdaptiveGainParams.of(f).approach_speed == V_A  # until the controller sets its own
    assert robot.sample_time == 1e-3 and ctrl_cfg.pfc.t_ref == (1.0, 1.0, 1.0)
    d = design_pfc(1.0, robot.sample_time, ctrl_cfg.pfc.coincidence_points)
    assert d.kd == pytest.approx(12.0, rel=2e-3)  # "k_d = 12 for T_ref = 1 s"


# --- 1. G*: the loop gain at which the model's damping is ζ ------------------------------------


@pytest.mark.parametrize("kd", [0.5, 3.0, 6.0, 12.0, 12.012012012023876, 24.0, 50.0, 240.0])
@pytest.mark.parametrize("t_f", [0.0, T_F])
@pytest.mark.parametrize("zeta", [0.3, ZETA, 0.9])
def test_loop_gain_for_damping_puts_the_least_damped_pair_at_zeta(kd, t_f, zeta):
    g = loop_gain_for_damping(kd, t_f, zeta)
    assert model_damping(g, kd, t_f) == pytest.approx(zeta, abs=1e-6)
    assert model_damping(0.99 * g, kd, t_f) > zeta  # a little less gain: better damped
    assert model_damping(1.01 * g, kd, t_f) < zeta  # a little more: worse than ζ
    if t_f == 0.0:
        # s² + k_d s + G: ζ = k_d / (2 √G)
        assert g == pytest.approx((kd / (2.0 * zeta)) ** 2, rel=1e-12)
    else:
        # the low-pass only costs phase: it never allows more gain than the second-order loop
        assert g < (kd / (2.0 * zeta)) ** 2


def test_loop_gain_for_damping_at_kd_12_by_hand():
    # T_f = 0: (12 / 1.4)² = 73.4693877...
    assert loop_gain_for_damping(12.0, 0.0, 0.7) == pytest.approx(144.0 / 1.96, rel=1e-12)
    g = loop_gain_for_damping(12.0, T_F, 0.7)
    # the cubic 0.05 s³ + 1.6 s² + 12 s + G* has a pair at ζ = 0.7: s = ω(-0.7 ± j√0.51); divide
    # it out by hand: (s² + 1.4 ω s + ω²)(0.05 s + c) matches s², s¹ and s⁰ when
    # c = 1.6 - 0.07 ω, 1.4 ω c + 0.05 ω² = 12 → -0.048 ω² + 2.24 ω - 12 = 0, G* = c ω²
    w = (2.24 - math.sqrt(2.24**2 - 4 * 0.048 * 12.0)) / (2 * 0.048)
    assert g == pytest.approx((1.6 - 0.07 * w) * w * w, rel=1e-9)


@pytest.mark.parametrize("bad", [(0.0, T_F, 0.7), (12.0, -0.1, 0.7), (12.0, T_F, 0.0), (12.0, T_F, 1.0)])
def test_loop_gain_for_damping_rejects_what_has_no_answer(bad):
    with pytest.raises(ValueError):
        loop_gain_for_damping(*bad)


# --- 2. the contact gain keeps ζ over the stiffness range; the free gain caps the speed ---------


@pytest.mark.parametrize("t_ref", [1.0, 0.5, 2.0])
def test_the_contact_gain_keeps_the_force_loop_damped_over_1e3_to_1e6_n_per_m(robot, ctrl_cfg, t_ref):
    law = make_law(robot, ctrl_cfg, t_ref)
    d = design_pfc(t_ref, robot.sample_time, ctrl_cfg.pfc.coincidence_points)
    for k_e in np.logspace(3, 6, 31):
        k_f = law.contact_gain(k_e)
        assert model_damping(d.kp * k_e / k_f, d.kd, T_F) >= ZETA - 1e-12
        # and the gain the law heads for with that stiffness known is at least as damped
        for fx in (0.1, 2.0, 5.0, 50.0):
            law.k_e_hat = k_e
            k_t = law.target(fx)
            assert k_t <= ctrl_cfg.force.gain_max
            assert model_damping(d.kp * k_e / k_t, d.kd, T_F) >= ZETA - 1e-12


@pytest.mark.parametrize("fx", [0.1, 0.5, 2.0, 5.0, 50.0])
def test_the_free_space_gain_caps_the_approach_speed(robot, ctrl_cfg, fx):
    law = make_law(robot, ctrl_cfg)
    d = design_pfc(1.0, robot.sample_time, ctrl_cfg.pfc.coincidence_points)
    k_free = law.free_space_gain(fx)
    v_a = V_A
    # free space: x̃ = F_ref / K_f, and the joint loop drives the tip at k_p x̃ / k_d
    assert d.kp / d.kd * fx / k_free <= v_a * (1 + 1e-12)
    assert k_free >= ctrl_cfg.force.gain_per_newton * fx
    # with T_ref = 1 s the speed cap binds: k_p / (k_d v_a) = 27.297 / (12.012 · 0.002) ≈ 1136 N/m per N
    assert k_free == pytest.approx(27.29690981954165 / (12.012012012023876 * 0.002) * fx, rel=1e-9)
    assert law.free_space_gain(-fx) == k_free


# --- 3. monotone in K̂_e --------------------------------------------------------------------------


@pytest.mark.parametrize("fx", [0.1, 2.0, 50.0])
@pytest.mark.parametrize("gain_max", [1e6, 1e4, 5.0])
def test_the_target_gain_never_falls_as_the_stiffness_estimate_rises(robot, ctrl_cfg, fx, gain_max):
    law = make_law(robot, ctrl_cfg, gain_max=gain_max)
    targets = []
    for k_e in np.concatenate(([0.0], np.logspace(-2, 10, 400))):
        law.k_e_hat = float(k_e)
        targets.append(law.target(fx))
    assert np.all(np.diff(targets) >= 0.0)
    assert targets[0] == law.free_space_gain(fx)  # nothing known: the free-space gain
    assert targets[-1] == max(gain_max, law.free_space_gain(fx))  # very stiff: the cap


def test_driving_updates_with_stiffer_contacts_gives_larger_gains(robot, ctrl_cfg):
    """The same ramp into walls of rising stiffness: the settled K_f does not fall."""
    law = make_law(robot, ctrl_cfg)
    settled = []
    for k_e in (1e3, 3e3, 1e4, 3e4, 1e5, 3e5, 1e6):
        law.reset()
        for f in np.linspace(0.0, 6.0, 300):
            law.update(2.0, f, 0.3 + f / k_e)
        for _ in range(200):
            law.update(2.0, 6.0, 0.3 + 6.0 / k_e)
        settled.append(law.k_f)
    assert np.all(np.diff(settled) >= 0.0)
    assert settled[-1] > settled[0]


# --- 4. bounded ----------------------------------------------------------------------------------


def wild_inputs(rng, n, fx):
    """Forces from 0 to huge, x̂ with tiny, zero and negative steps."""
    kind = rng.integers(0, 4, n)
    f = np.where(
        kind == 0,
        0.0,
        np.where(kind == 1, rng.uniform(0, 3 * fx, n), 10.0 ** rng.uniform(-3, 9, n)),
    )
    f = np.where(kind == 3, -f, f)
    steps = np.where(rng.random(n) < 0.3, -(10.0 ** rng.uniform(-9, -2, n)), 10.0 ** rng.uniform(-12, -3, n))
    steps = np.where(rng.random(n) < 0.1, 0.0, steps)
    return f, 0.4 + np.cumsum(steps)


@pytest.mark.parametrize("gain_max", [1e6, 1e3, 50.0])
def test_the_gain_stays_between_the_free_space_gain_and_the_cap_whatever_the_inputs(
    robot, ctrl_cfg, gain_max
):
    ts = robot.sample_time
    rise = math.exp(ts / ctrl_cfg.force.rise_time_constant)
    fall = math.exp(-ts / ctrl_cfg.force.fall_time_constant)
    law = make_law(robot, ctrl_cfg, gain_max=gain_max)
    hit_cap = 0
    for seed in range(12):
        rng = np.random.default_rng(seed)
        fx = float(rng.uniform(0.1, 50.0))
        f, x = wild_inputs(rng, 1500, fx)
        law.reset()
        free = law.free_space_gain(fx)
        upper = max(gain_max, free)
        k_old = 0.0
        for fk, xk in zip(f.tolist(), x.tolist(), strict=True):
            k = law.update(fx, fk, xk)
            assert math.isfinite(k)
            assert free * (1 - 1e-12) <= k <= upper * (1 + 1e-12)
            if gain_max >= free:
                assert k <= gain_max
            if k_old:  # 5. rate limited both ways
                assert fall * (1 - 1e-12) <= k / k_old <= rise * (1 + 1e-12)
            k_old = k
            hit_cap += k == upper
    assert hit_cap > 0  # the huge forces did drive it to the cap


def test_with_the_reference_changing_every_cycle_the_gain_stays_below_the_cap_and_catches_up(robot, ctrl_cfg):
    """F_ref jumping 0.1..50 N each cycle: K_f ≤ gain_max (which is above every free-space
    gain here) and, rate limited, is never below min(free-space gain, K_f(k-1) · e^{T_s/τ_rise})."""
    ts = robot.sample_time
    rise = math.exp(ts / ctrl_cfg.force.rise_time_constant)
    law = make_law(robot, ctrl_cfg)
    rng = np.random.default_rng(2024)
    fxs = rng.uniform(0.1, 50.0, 3000)
    f, x = wild_inputs(rng, 3000, 5.0)
    assert law.free_space_gain(50.0) < ctrl_cfg.force.gain_max
    k_old = 0.0
    for fx, fk, xk in zip(fxs.tolist(), f.tolist(), x.tolist(), strict=True):
        k = law.update(fx, fk, xk)
        assert 0.0 < k <= ctrl_cfg.force.gain_max
        free = law.free_space_gain(fx)
        assert k >= (free if not k_old else min(free, k_old * rise)) * (1 - 1e-12)
        k_old = k


# --- 5. bumpless at first contact ----------------------------------------------------------------


@pytest.mark.parametrize("k_e", [1e3, 1e4, 1e5])
@pytest.mark.parametrize("fx", [0.5, 2.0, 5.0])
def test_first_contact_changes_the_x_reference_smoothly(robot, ctrl_cfg, k_e, fx):
    ts, fc = robot.sample_time, ctrl_cfg.force
    law = make_law(robot, ctrl_cfg)
    lp = ForceLowPass(fc.lowpass_time_constant, ts)
    rise, fall = math.exp(ts / fc.rise_time_constant), math.exp(-ts / fc.fall_time_constant)
    # |1/K_new - 1/K_old| ≤ c / K_old for K_new/K_old in [fall, rise]
    c = max(1.0 - 1.0 / rise, 1.0 / fall - 1.0)
    x_c = 0.45
    # approach at v_a for 0.3 s, then the force rises to 3 F_ref in 0.3 s and is held 0.5 s
    raw_x = [x_c - V_A * ts * (300 - i) for i in range(300)]
    raw_f = [0.0] * 300
    for i in range(800):
        fi = 3 * fx * min(1.0, (i + 1) / 300)
        raw_f.append(fi)
        raw_x.append(x_c + fi / k_e)
    k_free = law.free_space_gain(fx)
    prev = None
    jumps = []
    for xk, fk in zip(raw_x, raw_f, strict=True):
        ff = lp.update(fk)
        k = law.update(fx, ff, xk)
        x_ref = implicit_x_reference(xk, fx, ff, k)
        assert x_ref == xk + (fx - ff) / k
        if prev is not None:
            x0, f0, k0, r0 = prev
            jump = abs(x_ref - r0)
            bound = abs(xk - x0) + abs(ff - f0) / k0 + c * abs(fx - ff) / k0
            assert jump <= bound * (1 + 1e-9) + 1e-15
            assert jump <= abs(xk - x0) + abs(ff - f0) / k0 + abs(fx - ff) * abs(1 / k - 1 / k0) + 1e-15
            jumps.append(jump)
        prev = (xk, ff, k, x_ref)
    assert max(jumps) < fx / k_free  # never a jump as large as the free-space offset
    # not vacuous: the contact was seen, K_f settled on the law's target, and against the
    # walls stiff enough for it that is well above the free-space gain
    assert law.k_e_hat > 0.0
    assert law.k_f == pytest.approx(max(k_free, law.contact_gain(law.k_e_hat)), rel=1e-9)
    if law.contact_gain(k_e) > 2.5 * k_free:
        assert law.k_f > 2 * k_free


# --- 6. the stiffness estimate -------------------------------------------------------------------


def ramp_into_wall(law, k_e, fx, f_max, x_c=0.45, approach=600, ramp=300, hold=1000):
    """x̂ rises at a constant speed for ``approach`` cycles in free space, then through the
    wall until F = K_e (x̂ - x_c) = f_max, then is held; the force fed exactly. Returns
    the forces fed."""
    v = f_max / k_e / ramp  # per cycle
    fed = []
    for i in range(approach + ramp + 1):
        x = x_c + v * (i - approach)
        f = k_e * max(0.0, x - x_c)
        law.update(fx, f, x)
        fed.append(f)
    for _ in range(hold):
        law.update(fx, f, x)
    return fed


@pytest.mark.parametrize(
    ("k_e", "fx"), [(1e3, 2.0), (1e4, 2.0), (1e4, 0.5), (1e5, 2.0), (1e5, 5.0), (1e6, 20.0)]
)
def test_the_stiffness_estimate_converges_to_the_wall_stiffness(robot, ctrl_cfg, k_e, fx):
    law = make_law(robot, ctrl_cfg)
    ramp_into_wall(law, k_e, fx, 3 * fx)
    assert law.k_e_hat == pytest.approx(k_e, rel=0.02)


@pytest.mark.parametrize(("k_e", "fx"), [(1e4, 2.0), (1e5, 2.0), (1e5, 5.0)])
def test_after_an_approach_at_v_a_the_contact_is_still_damped_at_zeta(robot, ctrl_cfg, k_e, fx):
    """What the controller does: approach at v_a, the wall stops the tip, the force rises to
    3 F_ref in 0.3 s and is held 1 s; the law gets the low-passed force and the reading of
    the same cycle, as the controller gives them. (An estimate from the low-passed force and
    a low-passed x̂ was biased low by the approach: 0.24-0.76 K_e, ζ 0.17-0.57.)"""
    ts, fc = robot.sample_time, ctrl_cfg.force
    d = design_pfc(1.0, ts, ctrl_cfg.pfc.coincidence_points)
    law = make_law(robot, ctrl_cfg)
    lp = ForceLowPass(fc.lowpass_time_constant, ts)
    x_c = 0.45
    for i in range(300):
        law.update(fx, lp.update(0.0), x_c - V_A * ts * (300 - i), 0.0)
    for i in range(1300):
        f = 3 * fx * min(1.0, (i + 1) / 300)
        law.update(fx, lp.update(f), x_c + f / k_e, f)
    assert model_damping(d.kp * k_e / law.k_f, d.kd, T_F) >= ZETA - 1e-6
    assert law.k_e_hat == pytest.approx(k_e, rel=0.02)


def test_a_deflection_below_min_deflection_caps_the_estimate_at_df_over_min_deflection(robot, ctrl_cfg):
    fc = ctrl_cfg.force
    law = make_law(robot, ctrl_cfg)
    k_e, fx, f_max = 1e6, 2.0, 5.0  # 5 µm in all, below the 10 µm believed
    assert f_max / k_e < fc.min_deflection
    fed = ramp_into_wall(law, k_e, fx, f_max)
    f_touch = next(f for f in fed if f >= fc.contact_fraction * fx)
    assert law.k_e_hat == pytest.approx((max(fed) - f_touch) / fc.min_deflection, rel=1e-9)
    assert law.k_e_hat < k_e  # an underestimate, never an overestimate


def test_reset_clears_the_estimate_and_the_gain(robot, ctrl_cfg):
    law = make_law(robot, ctrl_cfg)
    ramp_into_wall(law, 1e4, 2.0, 6.0)
    assert law.k_e_hat > 0 and law.k_f > law.free_space_gain(2.0)
    law.reset()
    assert law.k_e_hat == 0.0 and law.k_f == 0.0
    # restarts at the free-space gain, with no memory of the wall
    assert law.update(2.0, 0.0, 0.3) == law.free_space_gain(2.0)


# --- 7. in the ProposedController ----------------------------------------------------------------


@pytest.fixture
def q0(robot, ctrl_cfg):
    return q0_reference(robot, ctrl_cfg.ik.elbow)


def force_cycles(ctrl, q, n, force, fx=2.0):
    X = tuple(ctrl.arm.fk(q))
    for _ in range(n):
        ctrl.update(Measurement(q, force), References(RefMode.FORCE, X=X, fx=fx))
        assert ctrl.k_f == ctrl.gain_law.k_f


@pytest.mark.parametrize("leave", [RefMode.JOINT, RefMode.WORKSPACE])
def test_the_controller_uses_the_law_in_force_mode_and_resets_it_after(robot, ctrl_cfg, q0, leave):
    ctrl = ProposedController(robot, adaptive(ctrl_cfg))
    ctrl.reset(q0)
    law = ctrl.gain_law
    assert isinstance(law, AdaptiveForceGain)
    force_cycles(ctrl, q0, 1, 0.0)
    # first cycle, no force: the free-space gain k_p F_ref / (k_d v_a), v_a the derived one
    v_a = ctrl.approach_speed
    assert v_a == ctrl.derived_approach_speed(q0) and law.approach_speed == v_a
    assert ctrl.k_f == pytest.approx(27.29690981954165 * 2.0 / (12.012012012023876 * v_a), rel=1e-9)
    # pressing harder with the arm held: no deflection seen; the reflex brakes for the
    # first hold_time (no sample of K̂_e), the readings after it enter the fit
    hold = round(ctrl_cfg.force.reflex.hold_time / robot.sample_time)
    for f, n in ((0.5, hold + 10), (2.0, 50), (5.0, 50)):
        force_cycles(ctrl, q0, n, f)
    assert law.k_e_hat > 0.0 and law.k_f > 0.0
    X = tuple(ctrl.arm.fk(q0))
    ctrl.update(Measurement(q0, 5.0), References(leave, q=q0, X=X, fx=2.0))
    assert law.k_f == 0.0 and law.k_e_hat == 0.0
    # and force control starts again from the free-space gain
    force_cycles(ctrl, q0, 1, 5.0)
    assert ctrl.k_f == law.free_space_gain(2.0)


def test_set_t_ref_retunes_the_law_to_the_new_joint_loop(robot, ctrl_cfg, q0):
    ctrl = ProposedController(robot, adaptive(ctrl_cfg))
    ctrl.reset(q0)
    law = ctrl.gain_law
    d1 = design_pfc(1.0, robot.sample_time, ctrl_cfg.pfc.coincidence_points)
    assert model_damping(law.loop_gain_limit, d1.kd, T_F) == pytest.approx(ZETA, abs=1e-6)
    old = law.loop_gain_limit
    ctrl.set_t_ref((0.5, 0.5, 0.5))
    d = design_pfc(0.5, robot.sample_time, ctrl_cfg.pfc.coincidence_points)
    assert law.loop_gain_limit == pytest.approx(loop_gain_for_damping(d.kd, T_F, ZETA), rel=1e-12)
    assert model_damping(law.loop_gain_limit, d.kd, T_F) == pytest.approx(ZETA, abs=1e-6)
    assert law.loop_gain_limit > 2 * old  # k_d doubled: much more loop gain allowed
    k_e = 1e4
    assert model_damping(d.kp * k_e / law.contact_gain(k_e), d.kd, T_F) >= ZETA - 1e-12
    # the free-space gain too: k_p / k_d · F_ref / K_free = v_a on the new loop
    assert d.kp / d.kd * 2.0 / law.free_space_gain(2.0) == pytest.approx(V_A, rel=1e-9)


def test_with_unequal_t_ref_every_joint_loop_is_damped_at_the_contact_gain(robot, ctrl_cfg, q0):
    ctrl = ProposedController(robot, adaptive(ctrl_cfg, t_ref=(1.0, 0.5, 2.0)))
    law = ctrl.gain_law
    k_e = 1e4
    k_f = law.contact_gain(k_e)
    zetas = [model_damping(p.kp * k_e / k_f, p.kd, T_F) for p in ctrl.pfc]
    assert min(zetas) >= ZETA - 1e-9, zetas


@pytest.mark.parametrize(("fx", "expected"), [(2.0, 20.0), (5.0, 50.0), (0.05, 1.0)])
def test_with_the_constant_law_k_f_is_10_f_ref(robot, ctrl_cfg, q0, fx, expected):
    cfg = ctrl_cfg.with_force(law="constant")
    ctrl = ProposedController(robot, cfg)
    ctrl.reset(q0)
    assert ctrl.gain_law is None
    X = tuple(ctrl.arm.fk(q0))
    for force in (0.0, 3.0, 30.0):
        ctrl.update(Measurement(q0, force), References(RefMode.FORCE, X=X, fx=fx))
        assert ctrl.k_f == pytest.approx(expected, rel=1e-12)  # 10 F_ref, floor 1 N/m
