"""The proposed robust HPFC (Fig. 2): IDOB → FK → implicit force law → LM IK → PFC per
joint with the torque constraint → τ = J_n q̈^ref + τ̂_d.

Reference handling per mode (docs/method.md):

* JOINT: the PFC set point is the joint reference (the move to q0_ref computed offline);
  the IK state follows it, so a later switch to WORKSPACE or FORCE starts bumpless.
* WORKSPACE: one IK iteration toward X^ref per cycle gives the set point.
* FORCE: x^ref = x̂ + (F_x^ref - F_x)/K_f (13)-(15), y^ref and φ^ref from the
  workspace reference; one IK iteration per cycle. K_f from the adaptive law
  (:class:`~hpfc_hil.control.force_law.AdaptiveForceGain`, ``force.law: adaptive``, designed
  on the PFC's k_p, k_d) or K_f = 10 F_x^ref (``constant``); the adaptive law restarts each
  time force control starts.

The IK iteration starts from q̂(k) (``ik.anchor: estimate``, default) or from the
previous set point (``reference``); see :mod:`hpfc_hil.control.inverse_kinematics`.
"""

from __future__ import annotations

from hpfc_hil.config import ControllerConfig, RobotConfig
from hpfc_hil.control.approach import (
    ImpactModel,
    approach_speed,
    paper_speed,
    stop_time_per_speed,
)
from hpfc_hil.control.base import IdobAccelerationController
from hpfc_hil.control.contact_reflex import ContactReflex, ReflexParams, ReflexPhase
from hpfc_hil.control.force_law import AdaptiveForceGain, AdaptiveGainParams, implicit_x_reference
from hpfc_hil.control.friction import FrictionCompensation
from hpfc_hil.control.inverse_kinematics import LevenbergMarquardtIK
from hpfc_hil.control.pfc import JointPfc, PfcDesign, design_pfc
from hpfc_hil.control.types import Command, Measurement, References, RefMode, Vec3

#: the cycles the brake's encoder speed spans (the speed is SPEED_SPAN/2 cycles old)
SPEED_SPAN = 3


def brake_delay(Ts: float) -> float:
    """t_d of the impact model: from the touch to the brake's full effect — the encoder
    speed's age (SPEED_SPAN/2 cycles), the cycle the reading arrives in and the SYNC that
    latches the torque [s]."""
    return (SPEED_SPAN / 2 + 2) * Ts


_FORCE = RefMode.FORCE
_ARMED, _BRAKING, _TRACKING = ReflexPhase.ARMED, ReflexPhase.BRAKING, ReflexPhase.TRACKING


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
        f = cfg.force
        self.gain_law: AdaptiveForceGain | None = None
        if f.law == "adaptive":
            p0 = self.pfc[0]
            self.gain_law = AdaptiveForceGain(
                AdaptiveGainParams.of(f), p0.kp, p0.kd, f.lowpass_time_constant, self.Ts
            )
            self.gain_law.retune(*self._force_loop_gains())  # prepares G* of every joint's k_d
        #: the contact reflex (the adaptive law's impact phase; None with the paper's law)
        self.reflex: ContactReflex | None = None
        #: the friction feed-forward in contact (with the reflex; None when its share is 0)
        self.friction: FrictionCompensation | None = None
        self._reflex_params = ReflexParams.of(f.reflex)
        if self.gain_law is not None:
            self.reflex = ContactReflex(self._reflex_params, self.Ts)
            if f.friction_compensation > 0:
                self.friction = FrictionCompensation(f.friction_compensation, f.friction_sign_acceleration)
        self._brake_rate = self._reflex_params.brake_rate
        # the last three readings, newest first (None before there are three)
        self._q1: Vec3 | None = None
        self._q2: Vec3 | None = None
        self._q3: Vec3 | None = None
        self._force_on = False  # force control ran last cycle
        #: K_f of the last FORCE cycle [N/m] (nan before any)
        self.k_f = float("nan")
        #: v_a the adaptive law chose when force control last started [m/s] (nan before)
        self.approach_speed = float("nan")

    def _force_loop_gains(self) -> tuple[float, float]:
        """(k_p, k_d) the force law is designed on: of the joint that needs the largest
        K_f to stay damped against a contact (largest k_p / G*(k_d); all equal when the
        T_ref are). G* of each k_d was computed by ``prepare`` beforehand."""
        law = self.gain_law
        assert law is not None
        return max(((p.kp, p.kd) for p in self.pfc), key=lambda g: g[0] / law.prepare(g[1]))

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
        if self.gain_law is not None:
            for d in out:
                self.gain_law.prepare(d.kd)  # G* computed here, not in the loop's cycle
        return (out[0], out[1], out[2])

    def use_designs(self, designs: tuple[PfcDesign, PfcDesign, PfcDesign]) -> None:
        """Switch the three PFCs to designs made by :meth:`design_t_ref` (no computing: the
        loop calls this at a cycle boundary). All or nothing: a count other than three
        raises ValueError before any joint changes."""
        pairs = list(zip(self.pfc, designs, strict=True))
        for p, d in pairs:
            p.design, p.kp, p.kd = d, d.kp, d.kd
        if self.gain_law is not None:
            self.gain_law.retune(*self._force_loop_gains())

    def set_t_ref(self, t_ref: Vec3) -> None:
        """Retune the three PFCs (Section IV-D); all or nothing: a rejected T_ref raises
        ValueError and leaves every joint as it was."""
        self.use_designs(self.design_t_ref(t_ref))

    def reset(self, q0: Vec3) -> None:
        super().reset(q0)
        self.ik.reset(q0)
        self._end_force()

    def _end_force(self) -> None:
        """Force control ended (or never began): the adaptive law forgets K̂_e and the
        reflex re-arms, so that the next start approaches and touches afresh."""
        self._force_on = False
        if self.gain_law is not None:
            self.gain_law.reset()
        if self.reflex is not None:
            self.reflex.reset()
        if self.friction is not None:
            self.friction.reset()

    def impact_model(self, q: Vec3) -> ImpactModel:
        """The impact model (:mod:`hpfc_hil.control.approach`) at pose ``q``: the declared
        stiffest contact, the reflex's threshold before any reading, the brake's delay, and
        the drives' stop for an arm of ``impact_inertia`` × J_n."""
        f = self._fcfg
        return ImpactModel(
            stiffness=f.max_contact_stiffness,
            threshold=self._reflex_params.declared_threshold,
            delay=brake_delay(self.Ts),
            stop_time_per_speed=f.impact_inertia * stop_time_per_speed(self.arm, self.j_n, self.tau_limit, q),
        )

    def _encoder_speed(self, q: Vec3) -> Vec3:
        """The joint speeds from the encoders alone: (q(k) - q(k-3)) / (3 T_s) [rad/s]
        (zeros before three earlier readings)."""
        old = self._q3
        if old is None:
            return (0.0, 0.0, 0.0)
        n = SPEED_SPAN * self.Ts
        return ((q[0] - old[0]) / n, (q[1] - old[1]) / n, (q[2] - old[2]) / n)

    def derived_approach_speed(self, q: Vec3) -> float:
        """v_a the adaptive law approaches at when force control starts at pose ``q``
        [m/s] (nan with the paper's law)."""
        law = self.gain_law
        if law is None:
            return float("nan")
        cap = paper_speed(*law.joint_loop, self._fcfg.gain_per_newton)
        return approach_speed(self.impact_model(q), self._fcfg.impact_force, cap)

    def _start_force(self, q: Vec3) -> None:
        """The first FORCE cycle: the adaptive law's approach speed for this pose."""
        self._force_on = True
        law = self.gain_law
        if law is None:
            return
        self.approach_speed = v = self.derived_approach_speed(q)
        law.set_approach_speed(max(v, 1e-6))

    def _force_x_reference(
        self, x_hat: float, refs: References, f_filt: float, force: float | None = None, fit: bool = True
    ) -> float:
        law = self.gain_law
        self.k_f = k_f = (
            self.force_gain(refs.fx) if law is None else law.update(refs.fx, f_filt, x_hat, force, fit)
        )
        return implicit_x_reference(x_hat, refs.fx, f_filt, k_f)

    def update(self, meas: Measurement, refs: References) -> Command:
        est, f_filt = self._sense(meas)
        X_hat = self.arm.fk(est.q)
        mode = refs.mode
        brake = 0.0
        fit = True  # this cycle's force and x̂ may enter the K̂_e fit
        if mode != _FORCE:
            if self._force_on:
                self._end_force()
        else:
            if not self._force_on:
                self._start_force(est.q)
            reflex = self.reflex
            if reflex is not None:
                brake = reflex.update(meas.force)
                # the impact is no sample of the contact's stiffness (contact_reflex)
                fit = reflex.phase is not _BRAKING
        if mode == RefMode.JOINT:
            s = refs.q
            self.ik.reset(s)
            X_ref = self._fk_of_reference(s)
        else:
            if mode == RefMode.FORCE:
                X_ref = (
                    self._force_x_reference(X_hat[0], refs, f_filt, meas.force, fit),
                    refs.X[1],
                    refs.X[2],
                )
            else:
                X_ref = refs.X
            s = self.ik.step(X_ref, est.q if self.anchor_estimate else None)
        p0, p1, p2 = self.pfc
        td, q, dq = est.tau_d, est.q, est.dq
        u0, v0, c0 = p0.update(q[0], dq[0], td[0], s[0])
        u1, v1, c1 = p1.update(q[1], dq[1], td[1], s[1])
        u2, v2, c2 = p2.update(q[2], dq[2], td[2], s[2])
        fc = self.friction
        if fc is not None and mode == _FORCE:
            phase = self.reflex.phase  # type: ignore[union-attr]
            if phase is _ARMED:
                fc.learn(dq, td)
            elif phase is _TRACKING:
                d0, d1, d2 = fc.torque((u0, u1, u2))
                jn = self.j_n
                u0, u1, u2 = u0 + d0 / jn[0], u1 + d1 / jn[1], u2 + d2 / jn[2]
                v0, v1, v2 = v0 + d0 / jn[0], v1 + d1 / jn[1], v2 + d2 / jn[2]
        if brake:
            b = brake * self._brake_rate
            w = self._encoder_speed(meas.q)
            e0, e1, e2 = b * w[0], b * w[1], b * w[2]
            u0, u1, u2 = u0 - e0, u1 - e1, u2 - e2
            v0, v1, v2 = v0 - e0, v1 - e1, v2 - e2
        self._q3, self._q2, self._q1 = self._q2, self._q1, meas.q
        return self._actuate(est, (u0, u1, u2), s, X_hat, X_ref, f_filt, (c0, c1, c2), (v0, v1, v2))
