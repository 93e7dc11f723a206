"""The proposed robust HPFC (Fig. 2): IDOB → FK → implicit force law → LM IK → PFC per
joint with the torque constraint → τ = J_n q̈^ref + τ̂_d.

Reference handling per mode (docs/method.md):

* JOINT: the PFC set point is the joint reference (the move to q0_ref computed offline);
  the IK state follows it, so a later switch to WORKSPACE or FORCE starts bumpless.
* WORKSPACE: one IK iteration toward X^ref per cycle gives the set point.
* FORCE: x^ref = x̂ + (F_x^ref - F_x)/K_f (13)-(15), y^ref and φ^ref from the
  workspace reference; one IK iteration per cycle.

The IK iteration starts from q̂(k) (``ik.anchor: estimate``, default) or from the
previous set point (``reference``); see :mod:`hpfc_hil.control.inverse_kinematics`.
"""

from __future__ import annotations

from hpfc_hil.config import ControllerConfig, RobotConfig
from hpfc_hil.control.base import IdobAccelerationController
from hpfc_hil.control.inverse_kinematics import LevenbergMarquardtIK
from hpfc_hil.control.pfc import JointPfc, PfcDesign, design_pfc
from hpfc_hil.control.types import Command, Measurement, References, RefMode, Vec3


class ProposedController(IdobAccelerationController):
    """IDOB + PFC + implicit force law + LM IK (Section III)."""

    name = "proposed"

    def __init__(self, robot: RobotConfig, cfg: ControllerConfig):
        super().__init__(robot, cfg)
        ik = cfg.ik
        self.anchor_estimate = ik.anchor == "estimate"
        max_step = ik.offset_limit if self.anchor_estimate else ik.increment_limit * self.Ts
        self.ik = LevenbergMarquardtIK(self.arm, ik.weights, ik.damping_bias, max_step, ik.singular_bias)
        self.pfc = tuple(
            JointPfc(cfg.pfc.t_ref[i], self.Ts, cfg.pfc.coincidence_points, self.j_n[i], self.tau_limit[i])
            for i in range(3)
        )

    @property
    def t_ref(self) -> Vec3:
        return (self.pfc[0].design.T_ref, self.pfc[1].design.T_ref, self.pfc[2].design.T_ref)

    def design_t_ref(self, t_ref: Vec3) -> tuple[PfcDesign, PfcDesign, PfcDesign]:
        """The three PFC designs for ``t_ref`` (O(n) each, eq. 33 in closed form); changes
        nothing. ValueError (naming the joint) for a T_ref the PFC cannot be designed for."""
        out = []
        for i, t in enumerate(t_ref):
            try:
                out.append(design_pfc(float(t), self.Ts, self.pfc[i].design.n))
            except ValueError as e:
                raise ValueError(f"t_ref[{i}]: {e}") from None
        return (out[0], out[1], out[2])

    def use_designs(self, designs: tuple[PfcDesign, PfcDesign, PfcDesign]) -> None:
        """Switch the three PFCs to designs made by :meth:`design_t_ref` (no computing: the
        loop calls this at a cycle boundary). All or nothing: a count other than three
        raises ValueError before any joint changes."""
        pairs = list(zip(self.pfc, designs, strict=True))
        for p, d in pairs:
            p.design, p.kp, p.kd = d, d.kp, d.kd

    def set_t_ref(self, t_ref: Vec3) -> None:
        """Retune the three PFCs (Section IV-D); all or nothing: a rejected T_ref raises
        ValueError and leaves every joint as it was."""
        self.use_designs(self.design_t_ref(t_ref))

    def reset(self, q0: Vec3) -> None:
        super().reset(q0)
        self.ik.reset(q0)

    def update(self, meas: Measurement, refs: References) -> Command:
        est, f_filt = self._sense(meas)
        X_hat = self.arm.fk(est.q)
        mode = refs.mode
        if mode == RefMode.JOINT:
            s = refs.q
            self.ik.reset(s)
            X_ref = self.arm.fk(s)
        else:
            if mode == RefMode.FORCE:
                X_ref = (self._force_x_reference(X_hat[0], refs, f_filt), refs.X[1], refs.X[2])
            else:
                X_ref = refs.X
            s = self.ik.step(X_ref, est.q if self.anchor_estimate else None)
        p0, p1, p2 = self.pfc
        td, q, dq = est.tau_d, est.q, est.dq
        u0, v0, c0 = p0.update(q[0], dq[0], td[0], s[0])
        u1, v1, c1 = p1.update(q[1], dq[1], td[1], s[1])
        u2, v2, c2 = p2.update(q[2], dq[2], td[2], s[2])
        return self._actuate(est, (u0, u1, u2), s, X_hat, X_ref, f_filt, (c0, c1, c2), (v0, v1, v2))
