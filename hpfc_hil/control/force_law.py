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

* :class:`AdaptiveForceGain`: the project's reading of "K_f ... designed as an adaptive
  gain considering contact velocity" (docs/method.md, "The adaptive force gain"). With
  the joint loops as q̈ = k_p (q^ref - q) - k_d q̇ (the PFC, eq. 33) and a contact of
  stiffness K_e, the force loop in x is

      T_f s³ + (1 + T_f k_d) s² + k_d s + G = 0,   G = k_p K_e / K_f       (model)

  (T_f the load-cell low-pass). K_f is the largest of
  - 10 F_x^ref (the paper's rule),
  - k_p |F_x^ref| / (k_d v_a): in free space x̃ = F_x^ref/K_f drives the tip at
    k_p x̃ / k_d, so this caps the speed at which the tip meets the contact at v_a,
  - k_p K̂_e / G*(ζ): in contact, the gain that keeps the model's oscillatory pair at a
    damping ratio ζ or more (:func:`loop_gain_for_damping`), from an online estimate
    K̂_e of the contact stiffness: the slope of F on x̂ over the samples in contact,
  bounded by ``gain_max`` and changed at a bounded rate (fast up, slow down), so that
  x^ref never jumps.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np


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


def damping_of_loop(loop_gain: float, kd: float, t_f: float) -> float:
    """The damping ratio of the least damped complex pair of the force-loop model
    T_f s³ + (1 + T_f k_d) s² + k_d s + G (1.0 if it has no complex pair; ≤ 0 if
    unstable)."""
    roots = np.roots((t_f, 1.0 + t_f * kd, kd, loop_gain)) if t_f > 0 else np.roots((1.0, kd, loop_gain))
    if any(r.real >= 0 for r in roots):
        return min([-r.real / abs(r) for r in roots if abs(r) > 0] or [0.0])
    zetas = [-r.real / abs(r) for r in roots if abs(r.imag) > 1e-9 * max(1.0, abs(r))]
    return min(zetas) if zetas else 1.0


def loop_gain_for_damping(kd: float, t_f: float, zeta: float) -> float:
    """G* = the largest G = k_p K_e / K_f at which the model's oscillatory pair still has
    damping ratio ≥ ``zeta`` (bisection; the damping falls as G grows)."""
    if not (kd > 0 and t_f >= 0 and 0 < zeta < 1):
        raise ValueError(
            f"k_d = {kd!r}, T_f = {t_f!r}, zeta = {zeta!r}; accepted: k_d > 0, T_f >= 0, 0 < zeta < 1"
        )
    lo, hi = 0.0, 1.0
    while damping_of_loop(hi, kd, t_f) >= zeta:
        lo, hi = hi, 2.0 * hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if damping_of_loop(mid, kd, t_f) >= zeta:
            lo = mid
        else:
            hi = mid
    return lo


@dataclass(frozen=True)
class AdaptiveGainParams:
    """The adaptive law's parameters (controller.yaml ``force``)."""

    gain_per_newton: float  #: the paper's K_f = this · F_x^ref [1/m]
    gain_floor: float  #: K_f never below [N/m]
    damping_ratio: float  #: ζ the force loop keeps in contact
    gain_max: float  #: K_f never above [N/m]
    contact_fraction: float  #: a sample is in contact when F ≥ this · |F_x^ref|
    #: the K̂_e fit is believed once x̂ spreads this much (σ); the secant's smallest Δx̂ [m]
    min_deflection: float
    rise_time_constant: float  #: K_f rises at most by e per this time [s]
    fall_time_constant: float  #: K_f falls at most by e per this time [s]
    estimate_time_constant: float = 0.2  #: forgetting of the K̂_e fit [s]
    #: v_a: the fastest the tip may meet a contact [m/s]; the controller sets it when force
    #: control starts (:meth:`AdaptiveForceGain.set_approach_speed`, from
    #: :mod:`hpfc_hil.control.approach`)
    approach_speed: float = 0.002

    @classmethod
    def of(cls, settings: object, **overrides: float) -> AdaptiveGainParams:
        """The parameters from an object with attributes of the same names (controller.yaml's
        ``force`` section, :class:`hpfc_hil.config.controller.ForceConfig`), ``overrides``
        on top."""
        values = {
            f.name: getattr(settings, f.name) for f in dataclasses.fields(cls) if hasattr(settings, f.name)
        }
        return cls(**{**values, **overrides})


class AdaptiveForceGain:
    """K_f per cycle from F_x^ref, the load-cell force and x̂ (see the module text).

    The stiffness estimate K̂_e: the slope of the force on x̂ over the samples in contact
    (F ≥ contact_fraction · |F_x^ref|), a least-squares line with exponential forgetting
    (``estimate_time_constant``), from the raw force and x̂ as they are measured in the
    same cycle (a low-pass on one and not the other, or a lag on both that started at
    different times, biases the slope). The slope is believed once the samples' spread
    in x̂ (σ) reaches ``min_deflection``; before that, the secant from the touch point to
    the largest force so far, over max(Δx̂, min_deflection), stands in (a bound: it cannot
    see a deflection smaller than the resolution). Out of contact the estimate is held;
    :meth:`reset` forgets it (the controller resets the law when force control ends)."""

    __slots__ = (
        "_fall",
        "_forget",
        "_g_of_kd",
        "_g_star",
        "_kd",
        "_kp",
        "_rise",
        "_sums",
        "_t_f",
        "approach_speed",
        "believed",
        "dx_max",
        "f_max",
        "f_touch",
        "k_e_hat",
        "k_f",
        "p",
        "x_touch",
    )

    def __init__(self, params: AdaptiveGainParams, kp: float, kd: float, t_f: float, Ts: float):
        self.p = params
        self._t_f = t_f
        self._g_of_kd: dict[float, float] = {}
        self.retune(kp, kd)
        self._rise = math.exp(Ts / params.rise_time_constant)
        self._fall = math.exp(-Ts / params.fall_time_constant)
        self._forget = math.exp(-Ts / params.estimate_time_constant)
        self.approach_speed = params.approach_speed
        self.reset()

    def set_approach_speed(self, v: float) -> None:
        """v_a from now on (> 0) [m/s]."""
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"approach speed = {v!r}; accepted: a finite number > 0 [m/s]")
        self.approach_speed = float(v)

    def prepare(self, kd: float) -> float:
        """G* for a joint loop with this k_d, computed once and kept (call it where
        computing is allowed: :meth:`retune` then only looks it up)."""
        g = self._g_of_kd.get(kd)
        if g is None:
            g = self._g_of_kd[kd] = loop_gain_for_damping(kd, self._t_f, self.p.damping_ratio)
        return g

    def retune(self, kp: float, kd: float) -> None:
        """Design on another joint loop (a new T_ref); the state (K_f, K̂_e) is kept."""
        self._kp, self._kd = kp, kd
        self._g_star = self.prepare(kd)

    def reset(self) -> None:
        self.k_f = 0.0  #: 0: not yet started (the first update starts at the free-space gain)
        self.k_e_hat = 0.0
        self.x_touch = math.nan  #: x̂ at the first sample in contact (the origin of Δx̂)
        self.f_touch = 0.0  #: the force then
        self.believed = False  #: the slope has been believed once
        self.f_max = 0.0  #: the largest force in contact so far
        self.dx_max = 0.0  #: Δx̂ at that force
        #: weighted sums of 1, Δx̂, F, Δx̂², Δx̂ F over the samples in contact
        self._sums = [0.0, 0.0, 0.0, 0.0, 0.0]

    def _estimate(self, force: float, x_hat: float) -> None:
        p = self.p
        if math.isnan(self.x_touch):
            self.x_touch, self.f_touch = x_hat, force
        dx = x_hat - self.x_touch
        if force > self.f_max:
            self.f_max, self.dx_max = force, dx
        lam = self._forget
        s = self._sums
        s[0] = lam * s[0] + 1.0
        s[1] = lam * s[1] + dx
        s[2] = lam * s[2] + force
        s[3] = lam * s[3] + dx * dx
        s[4] = lam * s[4] + dx * force
        w = s[0]
        mx = s[1] / w
        var = s[3] / w - mx * mx
        if var >= p.min_deflection * p.min_deflection:
            slope = (s[4] / w - mx * s[2] / w) / var
            if slope > 0.0:
                self.believed = True
                self.k_e_hat = slope
        elif not self.believed:
            # not yet believed: the secant to the largest force, Δx̂ at least the resolution
            secant = (self.f_max - self.f_touch) / max(self.dx_max, p.min_deflection)
            self.k_e_hat = max(self.k_e_hat, secant)

    @property
    def joint_loop(self) -> tuple[float, float]:
        """(k_p, k_d) of the joint loop the law is designed on."""
        return self._kp, self._kd

    @property
    def loop_gain_limit(self) -> float:
        """G* of the law's damping ratio [1/s²]."""
        return self._g_star

    def free_space_gain(self, fx_ref: float) -> float:
        """max(10 |F_x^ref|, k_p |F_x^ref| / (k_d v_a), floor)."""
        p, f = self.p, abs(fx_ref)
        return max(p.gain_per_newton * f, self._kp * f / (self._kd * self.approach_speed), p.gain_floor)

    def contact_gain(self, k_e: float) -> float:
        """k_p K_e / G*: the smallest K_f that keeps the damping ratio at K_e."""
        return self._kp * k_e / self._g_star

    def target(self, fx_ref: float) -> float:
        """The gain the law is heading for: bounded between the free-space gain and
        gain_max."""
        free = self.free_space_gain(fx_ref)
        return min(max(free, self.contact_gain(self.k_e_hat)), max(self.p.gain_max, free))

    def update(
        self, fx_ref: float, f_filt: float, x_hat: float, force: float | None = None, fit: bool = True
    ) -> float:
        """K_f for this cycle. ``force``: the load cell's reading this cycle (default:
        ``f_filt``, for a caller that has only one force); ``fit``: False for a sample
        of an impact (the contact reflex's brake), whose force against x̂ measures the
        rotors' momentum, the gears' windup and the observer's lag, not the contact: it
        enters neither the slope nor the secant."""
        f = f_filt if force is None else force
        if fit and f >= self.p.contact_fraction * abs(fx_ref):
            self._estimate(f, x_hat)
        target = self.target(fx_ref)
        k = self.k_f
        if k <= 0.0:
            self.k_f = target
        else:
            self.k_f = min(max(target, k * self._fall), k * self._rise)
        return self.k_f
