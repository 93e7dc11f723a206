"""Torque saturation at the plant input and the IDOB input (Section IV: "a saturation
function utilizing these values was programmed for the plant input as well as for the
IDOB input in all control systems")."""

from __future__ import annotations

import math

from hpfc_hil.control.types import Flags3, Vec3


def saturate(tau: Vec3, limits: Vec3) -> tuple[Vec3, Flags3]:
    """Clip each τ_i to ±τ_limit,i and report which joints were clipped.

    A non-finite τ_i (NaN or ±inf, which only a bug upstream can produce) becomes 0 and
    is flagged: no non-finite value and no value beyond a limit leaves this function.
    """
    c0, c1, c2 = _clip(tau[0], limits[0]), _clip(tau[1], limits[1]), _clip(tau[2], limits[2])
    return (c0[0], c1[0], c2[0]), (c0[1], c1[1], c2[1])


def _clip(t: float, lim: float) -> tuple[float, bool]:
    """One joint: non-finite → 0, above +lim → +lim, below -lim → -lim (each flagged)."""
    if not math.isfinite(t):
        return 0.0, True
    if t > lim:
        return lim, True
    if t < -lim:
        return -lim, True
    return t, False
