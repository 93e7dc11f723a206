"""Identity disturbance observer, eqs. (4)-(11): discretisation, poles, tracking."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from hpfc_hil.control.idob import IdentityDisturbanceObserver, design_joint_observer

TS = 1e-3
JN = (2.6683, 1.6772, 0.8155)
POLES = tuple(float(p) for p in range(-40, -49, -1))


def test_discretisation_is_the_exact_zoh_of_the_extended_model():
    for i, jn in enumerate(JN):
        d = design_joint_observer(jn, TS, POLES[3 * i : 3 * i + 3])
        A = np.array([[0, 1, 0], [0, 0, -1 / jn], [0, 0, 0]])
        B = np.array([[0], [1 / jn], [0]])
        # Van Loan: expm([[A, B], [0, 0]] T) = [[A_d, B_d], [0, I]]
        big = expm(np.block([[A, B], [np.zeros((1, 4))]]) * TS)
        assert d.Ad == pytest.approx(big[:3, :3], abs=1e-15)
        assert d.Bd == pytest.approx(big[:3, 3], abs=1e-15)


def test_error_dynamics_eigenvalues_are_exp_of_the_design_poles():
    obs = IdentityDisturbanceObserver(JN, TS, POLES)
    for i, d in enumerate(obs.designs):
        eig = np.sort(np.linalg.eigvals(d.error_matrix()).real)
        want = np.sort(np.exp(np.array(POLES[3 * i : 3 * i + 3]) * TS))
        assert eig == pytest.approx(want, rel=1e-9)
        assert np.max(np.abs(np.linalg.eigvals(d.error_matrix()).imag)) < 1e-9


def test_bad_design_inputs_are_rejected():
    with pytest.raises(ValueError, match="distinct finite negative"):
        design_joint_observer(1.0, TS, (-40.0, -40.0, -41.0))
    with pytest.raises(ValueError, match="distinct finite negative"):
        design_joint_observer(1.0, TS, (-40.0, 2.0, -41.0))


def _simulate(dist, seconds: float, tau_fn, sub: int = 20):
    """Nominal plant j_n q̈ = τ - d(t), integrated finely (independent of A_d, B_d)."""
    obs = IdentityDisturbanceObserver(JN, TS, POLES)
    obs.reset((0.0, 0.0, 0.0))
    q, dq = np.zeros(3), np.zeros(3)
    dt = TS / sub
    out = []
    for k in range(round(seconds / TS)):
        t = k * TS
        est = obs.correct(tuple(q))
        tau = tau_fn(t)
        for s in range(sub):
            a = (tau - dist(t + s * dt)) / np.array(JN)
            q, dq = q + dq * dt + 0.5 * a * dt * dt, dq + a * dt
        obs.predict(tuple(tau))
        out.append((t, np.array(est.tau_d), dist(t), np.array(est.dq), dq.copy()))
    return obs, out


def test_constant_disturbance_is_estimated_exactly():
    d0 = np.array([1.5, -0.7, 0.4])
    _, out = _simulate(lambda t: d0, 2.0, lambda t: np.array([2 * math.sin(3 * t), -1.0, 0.5]))
    td = out[-1][1]
    # a constant disturbance is in the observer's model: the error decays to round-off
    assert td == pytest.approx(d0, abs=1e-6)


def test_sinusoidal_disturbance_error_matches_the_observer_frequency_response():
    """τ̂_d tracks constant + sinusoid; the steady error amplitude equals the analytic
    |E(e^{jωT})|·A of the current estimator within 3 % (measured: within 1 %).
    Measured bounds: 0.5 Hz, A = 0.8 N m -> max error 0.181 N m on joint 1;
    1 Hz, A = 0.3 -> 0.124 N m on joint 2; the constant part is removed exactly."""
    f = np.array([0.5, 1.0, 5.0])
    A = np.array([0.8, 0.3, 0.2])
    c = np.array([1.5, -0.7, 0.4])

    def dist(t):
        return c + A * np.sin(2 * math.pi * f * t)

    obs, out = _simulate(dist, 8.0, lambda t: np.array([2 * math.sin(3 * t), -1.0, 0.5]))
    err = np.array([td - d for t, td, d, *_ in out if t > 4.0])
    measured = np.abs(err).max(axis=0) / A
    C = np.array([[1.0, 0.0, 0.0]])
    for i, d in enumerate(obs.designs):
        z = np.exp(1j * 2 * math.pi * f[i] * TS)
        Phi = d.error_matrix()
        g = np.linalg.solve(z * np.eye(3) - Phi, (np.eye(3) - np.outer(d.L, C[0])) @ [0, 0, 1.0])[2] * (z - 1)
        assert measured[i] == pytest.approx(abs(g), rel=0.03)
    assert np.abs(err[:, 0]).max() < 0.19 and np.abs(err[:, 1]).max() < 0.13


def test_reset_sets_the_initial_state():
    obs = IdentityDisturbanceObserver(JN, TS, POLES)
    obs.reset((0.6, -1.8, 1.2))
    assert obs.estimate.q == (0.6, -1.8, 1.2)
    est = obs.correct((0.6, -1.8, 1.2))  # measurement equal to the prediction: no correction
    assert est.q == (0.6, -1.8, 1.2) and est.dq == (0.0, 0.0, 0.0) and est.tau_d == (0.0, 0.0, 0.0)
