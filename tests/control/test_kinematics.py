"""Kinematics against hand-computed poses and finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from hpfc_base.kinematics import PlanarArm3, UnreachableError

ARM = PlanarArm3(0.2, 0.2, 0.2)
angles = st.tuples(*[st.floats(-math.pi, math.pi, allow_nan=False)] * 3)


def test_fk_known_poses():
    assert ARM.fk((0.0, 0.0, 0.0)) == pytest.approx((0.6, 0.0, 0.0))
    assert ARM.fk((math.pi / 2, 0.0, 0.0)) == pytest.approx((0.0, 0.6, math.pi / 2))
    # elbow at 90°, wrist at 90°: (0.2, 0) -> (0.2, 0.2) -> (0, 0.2)
    assert ARM.fk((0.0, math.pi / 2, math.pi / 2)) == pytest.approx((0.0, 0.2, math.pi), abs=1e-12)


@given(angles)
@settings(max_examples=50, deadline=None)
def test_jacobian_is_the_derivative_of_fk(q):
    J = np.array(ARM.jacobian(q))
    h = 1e-6
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = h
        num = (np.array(ARM.fk(tuple(np.add(q, dq)))) - np.array(ARM.fk(tuple(np.subtract(q, dq))))) / (2 * h)
        assert J[:, j] == pytest.approx(num, abs=1e-8)


@given(angles, angles)
@settings(max_examples=50, deadline=None)
def test_jacobian_dot_is_the_time_derivative_of_j(q, dq):
    h = 1e-6
    qp = tuple(q[i] + h * dq[i] for i in range(3))
    qm = tuple(q[i] - h * dq[i] for i in range(3))
    num = (np.array(ARM.jacobian(qp)) - np.array(ARM.jacobian(qm))) / (2 * h)
    assert np.array(ARM.jacobian_dot(q, dq)) == pytest.approx(num, abs=1e-7)


def test_stretched_pose_is_singular():
    assert abs(np.linalg.det(np.array(ARM.jacobian((0.0, 0.0, 0.0))))) < 1e-15


@pytest.mark.parametrize("elbow", ["up", "down"])
@given(X=st.tuples(st.floats(0.2, 0.5), st.floats(-0.2, 0.2), st.floats(-1.0, 1.0)))
@settings(max_examples=50, deadline=None)
def test_closed_form_ik_round_trip_and_branch(elbow, X):
    wrist = math.hypot(X[0] - 0.2 * math.cos(X[2]), X[1] - 0.2 * math.sin(X[2]))
    # away from the two degenerate wrist distances (0: q1 undefined; 0.4: q2 = 0 on both branches)
    assume(1e-3 < wrist < 0.4 - 1e-6)
    q = ARM.ik_closed_form(X, elbow)
    assert ARM.fk(q) == pytest.approx(X, abs=1e-12)
    assert (q[1] < 0) if elbow == "up" else (q[1] > 0)


def test_elbow_up_puts_the_elbow_on_the_plus_y_side():
    q = ARM.ik_closed_form((0.45, 0.0, 0.0), "up")
    elbow_y = 0.2 * math.sin(q[0])
    assert elbow_y > 0


def test_unreachable_pose_says_the_reachable_range():
    with pytest.raises(UnreachableError, match=r"accepted: a wrist distance in \[0.0000, 0.4000\] m"):
        ARM.ik_closed_form((0.7, 0.0, 0.0))
    with pytest.raises(ValueError, match="elbow"):
        ARM.ik_closed_form((0.45, 0.0, 0.0), "left")
