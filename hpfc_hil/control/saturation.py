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
    t0, t1, t2 = tau[0], tau[1], tau[2]
    l0, l1, l2 = limits[0], limits[1], limits[2]
    finite = math.isfinite
    # per joint: non-finite → 0 (flagged); above +lim → +lim, below -lim → -lim (flagged)
    if not finite(t0):
        o0, f0 = 0.0, True
    elif t0 > l0:
        o0, f0 = l0, True
    elif t0 < -l0:
        o0, f0 = -l0, True
    else:
        o0, f0 = t0, False
    if not finite(t1):
        o1, f1 = 0.0, True
    elif t1 > l1:
        o1, f1 = l1, True
    elif t1 < -l1:
        o1, f1 = -l1, True
    else:
        o1, f1 = t1, False
    if not finite(t2):
        o2, f2 = 0.0, True
    elif t2 > l2:
        o2, f2 = l2, True
    elif t2 < -l2:
        o2, f2 = -l2, True
    else:
        o2, f2 = t2, False
    return (o0, o1, o2), (f0, f1, f2)
