"""DOB-based resolved acceleration control (DRAC), eqs. (45)-(46) (baseline).

    τ = J_n q̈^ref + τ̂_d                                                  (45), read as (35)
    q̈^ref = J⁺ (K_px (X^ref - X̂) - K_dx Ẋ̂ - J̇ q̇̂),   Ẋ̂ = J q̇̂            (46)

with the same reference generator as the proposed method ("The IDOB and the reference
generator in DRAC are the same as the proposed method"): in FORCE mode
x^ref = x̂ + (F_x^ref - F_x)/K_f. As in (43), "K_dx q̇" is read as a workspace velocity.
In JOINT mode (the move to q0_ref) the same gains act per joint:
q̈^ref = K_px (q^ref - q̂) - K_dx q̇̂.
"""

from __future__ import annotations

import numpy as np

from hpfc_hil.config import ControllerConfig, DracGains, RobotConfig
from hpfc_hil.control.base import IdobAccelerationController, pinv
from hpfc_hil.control.types import Command, Measurement, References, RefMode, Vec3


class DracController(IdobAccelerationController):
    name = "drac"

    def __init__(self, robot: RobotConfig, cfg: ControllerConfig, gains: DracGains):
        super().__init__(robot, cfg)
        self.gains = gains
        self.k_px = np.array(gains.k_px)
        self.k_dx = np.array(gains.k_dx)
        self.rcond = cfg.drac.pinv_rcond

    def update(self, meas: Measurement, refs: References) -> Command:
        est, f_filt = self._sense(meas)
        X_hat_t, J_t = self.arm.fk_jacobian(est.q)
        J = np.array(J_t)
        dq = np.array(est.dq)
        if refs.mode == RefMode.JOINT:
            ddq_j = self._joint_pd(est, refs.q, self.gains.k_px, self.gains.k_dx)  # type: ignore[arg-type]
            return self._actuate(est, ddq_j, refs.q, X_hat_t, self._fk_of_reference(refs.q), f_filt)
        if refs.mode == RefMode.FORCE:
            X_ref_t = (self._force_x_reference(X_hat_t[0], refs, f_filt), refs.X[1], refs.X[2])
        else:
            X_ref_t = refs.X
        Jdot = np.array(self.arm.jacobian_dot(est.q, est.dq))
        err = np.array(X_ref_t) - np.array(X_hat_t)
        ddq = pinv(J, self.rcond) @ (self.k_px * err - self.k_dx * (J @ dq) - Jdot @ dq)
        a: Vec3 = (float(ddq[0]), float(ddq[1]), float(ddq[2]))
        return self._actuate(est, a, est.q, X_hat_t, X_ref_t, f_filt)
