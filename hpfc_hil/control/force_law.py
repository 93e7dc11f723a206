"""Force sensing and the implicit force law, eqs. (13)-(15) — the "reference generator"
block of Fig. 2 (F_x^ref → x^ref).

* :class:`ForceLowPass`: first-order low-pass on the load cell, time constant 0.05 s
  (Section IV), discretised exactly for a sample-and-hold input:
  F_f(k) = a F_f(k-1) + (1 - a) F(k), a = exp(-T_s / T_f).
* :func:`force_gain`: K_f = 10 · F_x^ref (Section IV-A, "adaptive gain considering contact
  velocity"), with a floor so that K_f never reaches 0.
* :func:`implicit_x_reference`: x^ref = x̂ + (F_x^ref - F_x) / K_f (eqs. 13-15), with F_x
  the low-passed force and x̂ the FK of the IDOB angle estimates.

In free motion (F_x = 0) the offset is x̃ = F_x^ref / K_f = 1/10 m whatever F_x^ref is:
this is why the time to contact barely depends on F_x^ref in the paper.
"""

from __future__ import annotations

import math


class ForceLowPass:
    """First-order low-pass F_f(k) = a F_f(k-1) + (1 - a) F(k)."""

    __slots__ = ("a", "b", "value")

    def __init__(self, time_constant: float, Ts: float):
        if not (time_constant > 0 and Ts > 0):
            raise ValueError(f"time_constant = {time_constant!r}, T_s = {Ts!r}; accepted: both > 0")
        self.a = math.exp(-Ts / time_constant)
        self.b = 1.0 - self.a
        self.value = 0.0

    def reset(self, value: float = 0.0) -> None:
        self.value = float(value)

    def update(self, force: float) -> float:
        self.value = self.a * self.value + self.b * force
        return self.value


def force_gain(fx_ref: float, gain_per_newton: float, gain_floor: float) -> float:
    """K_f = gain_per_newton · |F_x^ref|, never below ``gain_floor`` [N/m]."""
    return max(gain_per_newton * abs(fx_ref), gain_floor)


def implicit_x_reference(x_hat: float, fx_ref: float, fx: float, k_f: float) -> float:
    """Eqs. (13)-(15): x^ref = x̂ + x̃, x̃ = (F_x^ref - F_x) / K_f."""
    return x_hat + (fx_ref - fx) / k_f
