"""How far the arm's true inertia may lie below the controller's J_n: the linearised joint
loop of the proposed method (IDOB, eqs. 4-11, and the PFC's closed loop q̈ = -k_p q - k_d q̇,
eq. 33) on a plant of inertia J.

Per joint, at a pose where M(q) is taken as diagonal, with no friction and no saturation,
the cycle of the controller and the bus is (k: the SYNC count)

    ζ̂(k)   = ζ⁻(k) + L (q(k) - C̄ ζ⁻(k))                        (IDOB correct)
    τ(k)   = J_n (-k_p q̂(k) - k_d q̇̂(k)) + τ̂_d(k)               (eq. 35)
    ζ⁻(k+1) = A_d ζ̂(k) + B_d τ(k)                               (IDOB predict)
    [q, q̇](k+1) = exact ZOH of q̈ = τ_a / J over one T_s
    τ_a(k+1) = τ(k)   (the drive latches the RPDO at the next SYNC; or τ_a = τ, no delay)

:func:`joint_loop_matrix` is that map as a 6 × 6 matrix on (q, q̇, τ_a, ζ⁻); the loop is
stable when its spectral radius is below 1. With J = J_n and no delay the estimation
error separates from the control (the observer's error eigenvalues exp(p_i T_s) are among
the matrix's). With J < J_n the IDOB attributes the missing inertia to the disturbance and
the loop's gain grows by J_n / J; below :func:`smallest_inertia_ratio` (about 0.17-0.2 for
the shipped poles and T_ref, with or without the delay) it is unstable. Friction damps
it for small motions; a large one (the joint move from the singular pose) limit-cycles at
the torque limits, which is what the emulator shows below 0.2 × J_n (docs/method.md, "IV-B at 2 N
over the arm's true inertia"). The arm's inertia must be known to within that factor:
identify J_n, do not guess it high. (Above J_n the margin is far wider: the model turns
weakly unstable only above 8.8-9.7 × J_n for the shipped poles.)
"""

from __future__ import annotations

import numpy as np

from hpfc_hil.control.idob import design_joint_observer


def joint_loop_matrix(
    j_n: float,
    j_true: float,
    Ts: float,
    poles: tuple[float, float, float],
    kp: float,
    kd: float,
    torque_delay: bool = True,
) -> np.ndarray:
    """The loop's one-cycle map on (q, q̇, τ_a, ζ⁻) (module text)."""
    if not (j_n > 0 and j_true > 0):
        raise ValueError(f"j_n = {j_n!r}, j_true = {j_true!r}; accepted: both > 0")
    o = design_joint_observer(j_n, Ts, poles)
    Ap = np.array([[1.0, Ts], [0.0, 1.0]])
    Bp = np.array([Ts * Ts / 2.0 / j_true, Ts / j_true])
    C = np.array([1.0, 0.0, 0.0])
    M = np.zeros((6, 6))
    for i in range(6):
        e = np.zeros(6)
        e[i] = 1.0
        q, dq, tau_a, zm = e[0], e[1], e[2], e[3:6]
        zh = zm + o.L * (q - C @ zm)
        tau = j_n * (-kp * zh[0] - kd * zh[1]) + zh[2]
        applied = tau_a if torque_delay else tau
        x1 = Ap @ np.array([q, dq]) + Bp * applied
        M[:, i] = (x1[0], x1[1], tau if torque_delay else 0.0, *(o.Ad @ zh + o.Bd * tau))
    return M


def spectral_radius(m: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(m))))


def smallest_inertia_ratio(
    j_n: float,
    Ts: float,
    poles: tuple[float, float, float],
    kp: float,
    kd: float,
    torque_delay: bool = True,
) -> float:
    """The smallest J / J_n in (0, 1] at which the loop is still stable (bisection; the
    loop is stable at J = J_n, checked)."""

    def stable(r: float) -> bool:
        return spectral_radius(joint_loop_matrix(j_n, r * j_n, Ts, poles, kp, kd, torque_delay)) < 1.0

    if not stable(1.0):
        raise ValueError("the loop is not stable at J = J_n: check the poles and T_ref")
    if stable(1e-4):
        return 1e-4
    return _stable_edge(stable, 1.0, 1e-4, 50)


def largest_inertia_ratio(
    j_n: float,
    Ts: float,
    poles: tuple[float, float, float],
    kp: float,
    kd: float,
    hi: float = 50.0,
    torque_delay: bool = True,
) -> float:
    """The largest J / J_n in [1, ``hi``] at which the loop is still stable (bisection;
    ``hi`` if stable all the way): the other end of the band ``hpfc identify`` checks."""

    def stable(r: float) -> bool:
        return spectral_radius(joint_loop_matrix(j_n, r * j_n, Ts, poles, kp, kd, torque_delay)) < 1.0

    if stable(hi):
        return hi
    return _stable_edge(stable, 1.0, hi, 40)


def _stable_edge(stable, good: float, bad: float, steps: int) -> float:
    """Bisect ``steps`` times between a stable ratio ``good`` and an unstable one ``bad``;
    the stable end of the last interval."""
    for _ in range(steps):
        mid = 0.5 * (good + bad)
        if stable(mid):
            good = mid
        else:
            bad = mid
    return good
