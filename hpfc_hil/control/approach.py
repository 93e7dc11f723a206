"""The approach speed of the adaptive law, derived from the contact the user declares and
what the contact reflex can absorb (docs/method.md, "The approach speed").

A tip approaching at v meets a contact of stiffness K (as the tip sees it: the cell and
the mount in series with the arm's own compliance). The reflex sees the touch in the
cycle the raw reading passes its threshold F_th; its brake acts on the encoders' speed,
which is a cycle and a half old, and its torque is latched at the next SYNC: the tip
runs on by v·t_d before the brake bites (t_d = 3.5 T_s). The drives then stop it; at
most they stop it with their whole torque, in β v (β: the time the slowest joint's drive
needs to stop a unit tip speed, from J_n × ``impact_inertia`` and τ_limit at the pose), a
further β v²/2.
The run-on d(v) = v t_d + β v²/2 is pressed into the contact:

    F_peak(v) = F_th + K d(v)                                         (impact model)

an estimate, not a bound: the contact's own reaction helps the brake, the arm's real
inertia is not J_n, and a light link ahead of flexible gears strikes the cell before any
torque can act (docs/method.md compares it with the emulator's peaks). The law approaches
at the largest v with F_peak(v) ≤ ``impact_force`` for K = ``max_contact_stiffness``,
and never faster than the paper's law's terminal speed in free space (K_f = 10 F_x^ref:
k_p x̃ / k_d with x̃ = 1 / gain_per_newton, 2.3 m/s with T_ref = 1 s: a bound that only a
very compliant declared contact reaches).

Pure arithmetic on the arm's geometry and nominal values; the controller calls
:func:`approach_speed` once, when force control starts, at the pose it starts from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hpfc_base.kinematics import PlanarArm3
from hpfc_hil.control.types import Vec3


@dataclass(frozen=True)
class ImpactModel:
    """What the impact model needs of the arm, the cell and the reflex."""

    stiffness: float  #: K: the declared stiffest contact, as the tip sees it [N/m]
    threshold: float  #: F_th: the reflex's touch threshold [N]
    delay: float  #: t_d: from the touch to the brake's torque at the drives [s]
    stop_time_per_speed: float  #: β: the saturated stop's time per unit tip speed [s²/m]

    def run_on(self, v: float) -> float:
        """d(v): how far the tip runs on into the contact after the touch [m]."""
        return v * self.delay + 0.5 * self.stop_time_per_speed * v * v

    def peak_force(self, v: float) -> float:
        """F_peak(v) = F_th + K d(v) [N]."""
        return self.threshold + self.stiffness * self.run_on(v)

    def fastest(self, force: float) -> float:
        """The largest v with F_peak(v) ≤ ``force`` (0 if even a touch at rest exceeds
        it): the positive root of (β/2) v² + t_d v − (force − F_th)/K."""
        room = (force - self.threshold) / self.stiffness
        if room <= 0.0:
            return 0.0
        c, b = 0.5 * self.stop_time_per_speed, self.delay
        if not math.isfinite(c):
            return 0.0
        if c == 0.0:
            return room / b if b > 0 else math.inf
        return (-b + math.sqrt(b * b + 4.0 * c * room)) / (2.0 * c)


def unit_x_joint_speeds(arm: PlanarArm3, q: Vec3) -> Vec3:
    """q̇ = J⁻¹ e_x: the joint speeds that move the tip along x at 1 m/s with y and φ
    held [rad/s per m/s]; zeros at a singular pose."""
    (a, b, c), (d, e, f), (g, h, i) = arm.jacobian(q)
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if abs(det) < 1e-12:
        return (0.0, 0.0, 0.0)
    # the first column of J⁻¹ = adj(J)/det: the cofactors of J's first row
    return ((e * i - f * h) / det, -(d * i - f * g) / det, (d * h - e * g) / det)


def stop_time_per_speed(arm: PlanarArm3, j_n: Vec3, tau_limit: Vec3, q: Vec3) -> float:
    """β: a tip moving along x at unit speed, y and φ held, has joint speeds q̇ = J⁻¹ e_x;
    the drives stop joint i in J_n,i |q̇_i| / τ_limit,i; β is the slowest [s per m/s].
    inf at a singular pose (no finite joint speed gives the tip that motion)."""
    dq = unit_x_joint_speeds(arm, q)
    if dq == (0.0, 0.0, 0.0):
        return math.inf
    return max(j_n[k] * abs(dq[k]) / tau_limit[k] for k in range(3))


def paper_speed(kp: float, kd: float, gain_per_newton: float) -> float:
    """The free-space speed of the paper's law: x̃ = F^ref / (10 F^ref) = 1/gain_per_newton
    drives the joint loop at k_p x̃ / k_d [m/s]."""
    return kp / (kd * gain_per_newton)


def approach_speed(model: ImpactModel, impact_force: float, cap: float) -> float:
    """The adaptive law's approach speed: the fastest the impact model allows against
    the declared contact, at most ``cap`` (the paper's speed)."""
    return min(model.fastest(impact_force), cap)
