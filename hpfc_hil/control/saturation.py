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
    out = [0.0, 0.0, 0.0]
    flags = [False, False, False]
    for i in range(3):
        t = tau[i]
        lim = limits[i]
        if not math.isfinite(t):
            flags[i] = True
        elif t > lim:
            out[i], flags[i] = lim, True
        elif t < -lim:
            out[i], flags[i] = -lim, True
        else:
            out[i] = t
    return (out[0], out[1], out[2]), (flags[0], flags[1], flags[2])
