"""Kinematics of the planar 3-link arm: forward kinematics (2), Jacobian (3), its time
derivative (for DRAC, eq. 46) and the closed-form planar inverse kinematics used to
compute q0_ref offline.

Scalar float arithmetic on tuples: at 3x3 this is several times faster than numpy calls
and it is on the 1 kHz path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


class UnreachableError(ValueError):
    """A workspace pose lies outside the arm's reach."""


@dataclass(frozen=True, slots=True)
class PlanarArm3:
    """Geometry of the arm: link lengths L1, L2, L3 [m]. X = [x, y, φ] with φ = q1+q2+q3."""

    l1: float
    l2: float
    l3: float

    @classmethod
    def from_lengths(cls, lengths: tuple[float, ...]) -> PlanarArm3:
        l1, l2, l3 = lengths
        return cls(float(l1), float(l2), float(l3))

    @property
    def reach(self) -> float:
        return self.l1 + self.l2 + self.l3

    def fk(self, q: Vec3) -> Vec3:
        """Eq. (2): X = [J_a1, J_a2, J_a3]."""
        t1 = q[0]
        t2 = t1 + q[1]
        t3 = t2 + q[2]
        return (
            self.l1 * math.cos(t1) + self.l2 * math.cos(t2) + self.l3 * math.cos(t3),
            self.l1 * math.sin(t1) + self.l2 * math.sin(t2) + self.l3 * math.sin(t3),
            t3,
        )

    def fk_jacobian(self, q: Vec3) -> tuple[Vec3, Mat3]:
        """Eq. (2) and eq. (3) together, sharing the trigonometry."""
        t1 = q[0]
        t2 = t1 + q[1]
        t3 = t2 + q[2]
        c1, s1 = math.cos(t1), math.sin(t1)
        c2, s2 = math.cos(t2), math.sin(t2)
        c3, s3 = math.cos(t3), math.sin(t3)
        a3x, a3y = self.l3 * c3, self.l3 * s3
        a2x, a2y = self.l2 * c2 + a3x, self.l2 * s2 + a3y
        a1x, a1y = self.l1 * c1 + a2x, self.l1 * s1 + a2y
        X = (a1x, a1y, t3)
        J = ((-a1y, -a2y, -a3y), (a1x, a2x, a3x), (1.0, 1.0, 1.0))
        return X, J

    def jacobian(self, q: Vec3) -> Mat3:
        """Eq. (3): J_aco(q) = ∂X/∂q."""
        return self.fk_jacobian(q)[1]

    def jacobian_dot(self, q: Vec3, dq: Vec3) -> Mat3:
        """dJ_aco/dt along (q, q̇); the J̇_aco q̇ term of eq. (46)."""
        t1 = q[0]
        t2 = t1 + q[1]
        t3 = t2 + q[2]
        w1 = dq[0]
        w2 = w1 + dq[1]
        w3 = w2 + dq[2]
        b3x, b3y = self.l3 * math.cos(t3) * w3, self.l3 * math.sin(t3) * w3
        b2x, b2y = self.l2 * math.cos(t2) * w2 + b3x, self.l2 * math.sin(t2) * w2 + b3y
        b1x, b1y = self.l1 * math.cos(t1) * w1 + b2x, self.l1 * math.sin(t1) * w1 + b2y
        return ((-b1x, -b2x, -b3x), (-b1y, -b2y, -b3y), (0.0, 0.0, 0.0))

    def ik_closed_form(self, X: Vec3, elbow: str = "up") -> Vec3:
        """Closed-form planar IK: wrist point, law of cosines, then φ.

        ``elbow='up'`` puts the elbow on the +y side of the base-wrist line (q2 < 0);
        ``'down'`` the mirror branch (q2 > 0). Raises :class:`UnreachableError`.
        """
        if elbow not in ("up", "down"):
            raise ValueError(f"elbow = {elbow!r}; accepted: 'up' or 'down'")
        x, y, phi = X
        wx = x - self.l3 * math.cos(phi)
        wy = y - self.l3 * math.sin(phi)
        c2 = (wx * wx + wy * wy - self.l1**2 - self.l2**2) / (2.0 * self.l1 * self.l2)
        if not -1.0 <= c2 <= 1.0:
            r = math.hypot(wx, wy)
            raise UnreachableError(
                f"X = {X!r}: wrist at {r:.4f} m from the base; accepted: a wrist distance "
                f"in [{abs(self.l1 - self.l2):.4f}, {self.l1 + self.l2:.4f}] m"
            )
        q2 = math.acos(c2)
        if elbow == "up":
            q2 = -q2
        q1 = math.atan2(wy, wx) - math.atan2(self.l2 * math.sin(q2), self.l1 + self.l2 * c2)
        return (q1, q2, phi - q1 - q2)
