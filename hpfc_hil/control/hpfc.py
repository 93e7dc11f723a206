"""Conventional HPFC on DOB-based acceleration control, eqs. (41)-(44) (baseline).

    τ = J_n q̈^ref + τ̂_d                                                (41), read as (35)
    q̈^ref = q̈_pos + q̈_force                                            (42)
    q̈_pos = J⁺ (K_phx S (X^ref - X̂) - K_dhx Ẋ̂),  Ẋ̂ = J q̇̂               (43)
    q̈_force = K_phf J^T (I - S)(F^ref - F)                               (44)

S = diag(0, 1, 1) in FORCE mode, I in WORKSPACE mode. In JOINT mode (the move to
q0_ref) the same gains act per joint: q̈^ref = K_phx (q^ref - q̂) - K_dhx q̇̂. The velocity
term of (43) is printed "K_dhx q̇"; a workspace velocity is meant (K_dhx = 2√K_phx is a
critical-damping rule for the workspace PD, and the paper says the velocity feedback
acts on the force axis too), so the damping acts on all three axes, S does not mask it.
F is the low-passed load-cell force.
"""

from __future__ import annotations

import numpy as np

from hpfc_hil.config import ControllerConfig, HpfcGains, RobotConfig
from hpfc_hil.control.base import IdobAccelerationController, pinv
from hpfc_hil.control.types import Command, Measurement, References, RefMode, Vec3


class HpfcController(IdobAccelerationController):
    name = "hpfc"

    def __init__(self, robot: RobotConfig, cfg: ControllerConfig, gains: HpfcGains):
        super().__init__(robot, cfg)
        self.gains = gains
        self.k_phx = np.array(gains.k_phx)
        self.k_dhx = np.array(gains.k_dhx)
        self.k_phf = np.array(gains.k_phf)
        self.rcond = cfg.hpfc.pinv_rcond

    def update(self, meas: Measurement, refs: References) -> Command:
        est, f_filt = self._sense(meas)
        X_hat_t, J_t = self.arm.fk_jacobian(est.q)
        if refs.mode == RefMode.JOINT:
            ddq_j = self._joint_pd(est, refs.q, self.gains.k_phx, self.gains.k_dhx)  # type: ignore[arg-type]
            return self._actuate(est, ddq_j, refs.q, X_hat_t, self._fk_of_reference(refs.q), f_filt)
        X_hat = np.array(X_hat_t)
        J = np.array(J_t)
        dX = J @ np.array(est.dq)
        X_ref = np.array(refs.X)
        S = np.array([0.0, 1.0, 1.0]) if refs.mode == RefMode.FORCE else np.ones(3)
        J_pinv = pinv(J, self.rcond)
        ddq = J_pinv @ (self.k_phx * S * (X_ref - X_hat) - self.k_dhx * dX)
        if refs.mode == RefMode.FORCE:
            # (I - S)(F^ref - F) with I - S = diag(1, 0, 0): the load cell measures F_x only
            dF = np.array([refs.fx - f_filt, 0.0, 0.0])
            ddq = ddq + self.k_phf * (J.T @ dF)
        a: Vec3 = (float(ddq[0]), float(ddq[1]), float(ddq[2]))
        X_used: Vec3 = (float(X_ref[0]), float(X_ref[1]), float(X_ref[2]))
        return self._actuate(est, a, est.q, X_hat_t, X_used, f_filt)
