"""Levenberg–Marquardt IK, eqs. (16)-(21)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from hpfc_base.kinematics import PlanarArm3, UnreachableError
from hpfc_hil.control.inverse_kinematics import LevenbergMarquardtIK, lm_step_numpy

ARM = PlanarArm3(0.2, 0.2, 0.2)
W = (100.0, 100.0, 10.0)
LAM = 1e-8
STEP = math.pi * 1e-3  # π rad/s · T_s
X0 = (0.45, 0.0, 0.0)


def make(bias: float = 1.0, step: float = STEP) -> LevenbergMarquardtIK:
    return LevenbergMarquardtIK(ARM, W, LAM, step, bias)


def test_from_the_singular_pose_it_converges_without_nan_or_large_increments():
    ik = make()
    ik.reset((0.0, 0.0, 0.0))
    q_prev = np.zeros(3)
    iterations = None
    for k in range(20_000):
        q = np.array(ik.step(X0))
        assert np.all(np.isfinite(q))
        assert np.max(np.abs(q - q_prev)) <= STEP * (1 + 1e-12)
        q_prev = q
        if np.max(np.abs(np.subtract(X0, ARM.fk(tuple(q))))) < 1e-10:
            iterations = k + 1
            break
    assert iterations is not None, "IK did not converge"
    # the elbow travel is 1.79 rad at π rad/s: at least 570 iterations; measured 577,
    # ending on the q2 > 0 branch (the sign of X_e picks it through the "+ X_e" term)
    assert 570 <= iterations < 2000
    branch = "up" if q[1] < 0 else "down"
    assert q == pytest.approx(ARM.ik_closed_form(X0, branch), abs=1e-8)


def test_plain_sugihara_lm_cannot_leave_the_exact_singularity():
    """Why the '+ X_e' term of (19) is kept: without it the step at q = 0 is exactly 0."""
    ik = make(bias=0.0)
    ik.reset((0.0, 0.0, 0.0))
    assert ik.step(X0) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("elbow", ["up", "down"])
@given(X=st.tuples(st.floats(0.25, 0.5), st.floats(-0.15, 0.15), st.floats(-0.6, 0.6)))
@settings(max_examples=15, deadline=None)
def test_elbow_choice_is_respected(elbow, X):
    """Started on a branch (a pose near the solution on that branch), LM converges to the
    closed-form solution of that branch. (The box of X holds a corner the arm cannot
    reach, e.g. (0.5, -0.125, 0.5625): wrist 0.404 m out of 0.4; those are skipped.)"""
    try:
        q_star = ARM.ik_closed_form(X, elbow)
    except UnreachableError:
        assume(False)
    ik = make(step=0.05)
    ik.reset(tuple(v + 0.2 * (-1) ** i for i, v in enumerate(q_star)))
    for _ in range(5000):
        q = ik.step(X)
    assert q == pytest.approx(q_star, abs=1e-7)


@given(
    q=st.tuples(*[st.floats(-math.pi, math.pi)] * 3),
    X=st.tuples(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-math.pi, math.pi)),
    bias=st.sampled_from([0.0, 1.0]),
    step=st.sampled_from([STEP, 10.0]),
)
@settings(max_examples=200, deadline=None)
def test_scalar_step_equals_the_numpy_reference(q, X, bias, step):
    ik = make(bias, step)
    ik.reset(q)
    got = ik.step(X)
    want = lm_step_numpy(ARM, np.array(q), np.array(X), np.array(W), LAM, step, bias)
    assert got == pytest.approx(tuple(want), abs=1e-9)


def test_step_from_a_given_pose_does_not_need_the_state():
    ik = make(step=10.0)
    ik.reset((9.0, 9.0, 9.0))
    q = (0.3, -1.5, 1.0)
    assert ik.step(X0, q_from=q) == pytest.approx(
        tuple(lm_step_numpy(ARM, np.array(q), np.array(X0), np.array(W), LAM, 10.0)), abs=1e-12
    )


def test_increment_limit_keeps_the_step_direction():
    ik = make(step=1e-3)
    q = (0.3, -1.5, 1.0)
    free = np.array(lm_step_numpy(ARM, np.array(q), np.array((0.3, 0.1, 0.2)), np.array(W), LAM, 1e9)) - q
    got = np.array(ik.step((0.3, 0.1, 0.2), q_from=q)) - q
    assert np.max(np.abs(got)) == pytest.approx(1e-3)
    assert got / np.linalg.norm(got) == pytest.approx(free / np.linalg.norm(free), abs=1e-12)
