"""Friction feed-forward in contact from the IDOB's own estimate (docs/method.md, "The
last newtons").

On a stiff contact the arm barely moves: the rotors sit in stiction, which holds the force
anywhere in a band of ±f_c / J_x (1.6 N at the tip for 0.25 N m on joint 2 at q0_ref),
and the force law's demand q̈^ref, tiny when K_f is large, has to integrate through the
IDOB across that whole band before anything moves. The approach tells what the band is:
at a steady speed in free space nothing but friction loads a planar arm, so the IDOB's
disturbance estimate τ̂_d,i is joint i's friction at that speed (Coulomb and viscous),
signed as its motion. The compensation learns f̂_i = τ̂_d,i sgn q̇̂_i while the reflex is
armed and the joint moves (|q̇̂_i| ≥ ``speed_min``), and once in contact adds

    τ_ff,i = s f̂_i tanh(q̈^ref_i / a_0)                                    (feed-forward)

to the torque, in the direction the loop asks the joint to go: a share s < 1 of the
friction (``friction_compensation``, 0.8) so that it never drives a joint on its own, and
faded by tanh below a_0 (``friction_sign_acceleration``, 0.003 rad/s²) so that it does not chatter
where the loop asks for nothing. It goes in as q̈^ref (τ_ff / J_n), so the saturation,
the observer's input and the supervisor's limits apply to it as to the rest.
"""

from __future__ import annotations

import math

from hpfc_hil.control.types import Vec3

#: the EWMA weight of a new sample of the friction estimate (a 100-cycle memory)
LEARN_RATE = 0.01


class FrictionCompensation:
    """f̂ per joint, learnt in free motion; τ_ff in contact (see the module text)."""

    __slots__ = ("_gains", "_inv_a0", "a0", "estimate", "share", "speed_min")

    def __init__(self, share: float, sign_acceleration: float, speed_min: float = 1e-3):
        if not (0.0 <= share <= 1.0 and sign_acceleration > 0 and speed_min > 0):
            raise ValueError(
                f"share = {share!r}, sign acceleration = {sign_acceleration!r}, speed_min = "
                f"{speed_min!r}; accepted: 0 <= share <= 1, the other two > 0"
            )
        self.share, self.a0, self.speed_min = float(share), float(sign_acceleration), float(speed_min)
        self._inv_a0 = 1.0 / self.a0
        self.reset()

    def reset(self) -> None:
        self.estimate = [0.0, 0.0, 0.0]  #: f̂ per joint [N m]
        self._gains: Vec3 | None = None  # s max(f̂, 0) per joint, fixed at the first torque()

    def learn(self, dq: Vec3, tau_d: Vec3) -> None:
        """One cycle of free motion: each moving joint's τ̂_d, signed as its speed."""
        f, vmin = self.estimate, self.speed_min
        self._gains = None
        for i in (0, 1, 2):
            v = dq[i]
            if v >= vmin or v <= -vmin:
                sample = tau_d[i] if v > 0 else -tau_d[i]
                fi = f[i]
                f[i] = sample if fi == 0.0 else fi + LEARN_RATE * (sample - fi)

    def torque(self, ddq_ref: Vec3) -> Vec3:
        """τ_ff for this cycle's q̈^ref [N m]. The estimate is frozen at the first call (the
        contact: nothing more is learnt there); a negative f̂, e.g. learnt while something
        pushed the arm along, gives none."""
        g = self._gains
        if g is None:
            s, f = self.share, self.estimate
            g = self._gains = (s * max(f[0], 0.0), s * max(f[1], 0.0), s * max(f[2], 0.0))
        k, tanh = self._inv_a0, math.tanh
        return (g[0] * tanh(ddq_ref[0] * k), g[1] * tanh(ddq_ref[1] * k), g[2] * tanh(ddq_ref[2] * k))
