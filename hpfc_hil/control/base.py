"""What the three controllers share: the IDOB, the load-cell low-pass, the acceleration
control τ = J_n q̈^ref + τ̂_d (eq. 35; the reading of eqs. 41/45 too) and the saturation at
plant and observer input. Each controller only decides q̈^ref.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from hpfc_base.kinematics import PlanarArm3
from hpfc_hil.config import ControllerConfig, RobotConfig
from hpfc_hil.control.force_law import ForceLowPass, force_gain, implicit_x_reference
from hpfc_hil.control.idob import IdentityDisturbanceObserver, ObserverEstimate
from hpfc_hil.control.saturation import saturate
from hpfc_hil.control.types import Command, ControlInternals, Measurement, References, Vec3


def pinv(a: np.ndarray, rcond: float) -> np.ndarray:
    """``numpy.linalg.pinv(a, rcond=rcond)`` of a real 2-D float64 matrix, computed by the
    same steps (SVD, singular values at or below ``rcond`` × the largest dropped, the rest
    inverted, V Σ⁺ Uᵀ) with the same numpy calls, without its checks and conversions: the
    same result to the bit (checked on 20 000 matrices, the arm's Jacobians at and near
    the singular pose among them), in less time on the baselines' 1 kHz path."""
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    large = s > rcond * np.amax(s, axis=-1, keepdims=True)
    s = np.divide(1, s, where=large, out=s)
    s[~large] = 0
    return np.matmul(np.transpose(vt), np.multiply(s[..., np.newaxis], np.transpose(u)))


class Controller(Protocol):
    """One interface for the proposed method and both baselines."""

    name: str

    def reset(self, q0: Vec3) -> None:
        """Initial IDOB state from q0 (Section IV-A: q0_ref) and clear filters."""

    def update(self, meas: Measurement, refs: References) -> Command:
        """One control period: measurement and references in, saturated torques out."""

    def torque_applied(self, tau: Vec3) -> None:
        """Tell the controller the torque really sent this cycle, if it differs."""


class IdobAccelerationController:
    """Base: IDOB + low-pass in, τ = sat(J_n q̈^ref + τ̂_d) out, observer fed sat(τ)."""

    name = "base"

    def __init__(self, robot: RobotConfig, cfg: ControllerConfig):
        self.Ts = robot.sample_time
        self.arm = PlanarArm3.from_lengths(robot.links.lengths)
        jn = robot.nominal_inertia
        self.j_n: Vec3 = (jn[0], jn[1], jn[2])
        tl = robot.torque_limits
        self.tau_limit: Vec3 = (tl[0], tl[1], tl[2])
        self.observer = IdentityDisturbanceObserver(robot.nominal_inertia, self.Ts, cfg.idob.poles)
        self.lowpass = ForceLowPass(cfg.force.lowpass_time_constant, self.Ts)
        self._fcfg = cfg.force
        self._last_tau: Vec3 = (0.0, 0.0, 0.0)
        self._ref_fk: tuple[object, Vec3] = (None, (0.0, 0.0, 0.0))  # (q^ref, FK of it)

    def reset(self, q0: Vec3) -> None:
        self.observer.reset(q0)
        self.lowpass.reset()
        self._last_tau: Vec3 = (0.0, 0.0, 0.0)

    def torque_applied(self, tau: Vec3) -> None:
        """The torque that was really sent this cycle, when something after the controller
        (the supervisor's gate or rate limit) changed it: the IDOB must see that one."""
        last = self._last_tau
        delta = (tau[0] - last[0], tau[1] - last[1], tau[2] - last[2])
        if delta != (0.0, 0.0, 0.0):
            self.observer.adjust_input(delta)
            self._last_tau = (tau[0], tau[1], tau[2])

    def _fk_of_reference(self, q_ref: Vec3) -> Vec3:
        """FK of a joint reference: computed once per reference (a phase holds one tuple
        for thousands of cycles; a tuple of floats cannot change, so the same object has
        the same FK)."""
        last, X = self._ref_fk
        if q_ref is not last or type(q_ref) is not tuple:
            X = self.arm.fk(q_ref)
            self._ref_fk = (q_ref, X)
        return X

    def force_gain(self, fx_ref: float) -> float:
        """K_f = 10 F_x^ref (configurable rule), eq. (13)."""
        return force_gain(fx_ref, self._fcfg.gain_per_newton, self._fcfg.gain_floor)

    def _sense(self, meas: Measurement) -> tuple[ObserverEstimate, float]:
        est = self.observer.correct(meas.q)
        return est, self.lowpass.update(meas.force)

    def _force_x_reference(self, x_hat: float, refs: References, f_filt: float) -> float:
        return implicit_x_reference(x_hat, refs.fx, f_filt, self.force_gain(refs.fx))

    def _joint_pd(self, est: ObserverEstimate, q_ref: Vec3, kp: Vec3, kd: Vec3) -> Vec3:
        """q̈^ref = K_p (q^ref - q̂) - K_d q̇̂ per joint: what the baselines do with a joint
        reference (JOINT mode), so that all three controllers can make the same joint-space
        move to q0_ref (docs/method.md)."""
        q, dq = est.q, est.dq
        return tuple(kp[i] * (q_ref[i] - q[i]) - kd[i] * dq[i] for i in range(3))  # type: ignore[return-value]

    def _actuate(
        self,
        est: ObserverEstimate,
        ddq: Vec3,
        q_ref: Vec3,
        X_hat: Vec3,
        X_ref: Vec3,
        f_filt: float,
        constrained: tuple[bool, bool, bool] = (False, False, False),
        ddq_unconstrained: Vec3 | None = None,
    ) -> Command:
        td = est.tau_d
        jn = self.j_n
        tau_raw = (jn[0] * ddq[0] + td[0], jn[1] * ddq[1] + td[1], jn[2] * ddq[2] + td[2])
        tau, clipped = saturate(tau_raw, self.tau_limit)
        self.observer.predict(tau)
        self._last_tau = tau
        du = ddq if ddq_unconstrained is None else ddq_unconstrained
        tau_unc = (jn[0] * du[0] + td[0], jn[1] * du[1] + td[1], jn[2] * du[2] + td[2])
        sat = (
            constrained[0] or clipped[0],
            constrained[1] or clipped[1],
            constrained[2] or clipped[2],
        )
        # positional, in the order of ControlInternals' fields: q_hat, dq_hat, tau_d_hat,
        # q_ref, X_hat, X_ref, force_filtered, ddq_ref, tau_unconstrained, saturated
        internals = ControlInternals(est.q, est.dq, td, q_ref, X_hat, X_ref, f_filt, ddq, tau_unc, sat)
        return Command(tau, internals)
