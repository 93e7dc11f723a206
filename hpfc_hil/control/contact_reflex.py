"""The contact reflex: the impact phase of the force law, driven by the raw load-cell
reading (docs/method.md, "The contact reflex").

The implicit force law (13)-(15) sees the contact through the 50 ms low-pass: by the time
F_f has risen, a tip that met a stiff contact at speed has already driven its rotors into
the gear springs and the cell. The reflex watches the *raw* reading instead, the way an
industrial guarded move does and as impact control for manipulators prescribes (Volpe &
Khosla 1993: detect the impact, dissipate the approach's momentum with a high joint
damping, then hand over to the force regulator):

* ARMED: force control has started out of contact. Each cycle the raw force is compared
  with the touch threshold F_th = F_0 + max(n_σ σ_decl, n_σ σ̂, F_min): F_0 and σ̂ the
  mean and standard deviation of the readings since force on (the cell's offset and its
  noise as measured), σ_decl the cell's declared noise (a floor on σ̂ until enough
  samples are in), F_min a floor in newtons (a quantised cell can read 0 for ever).
* BRAKING: the first reading above F_th — the cycle it arrives in, not later — switches
  the brake on: q̈^ref −= b q̇̂ on every joint (b = ``brake_rate``), on top of the law's
  own q̈^ref, so that the torque the drives have stops the approach in
  m_r v / F_b (the tip's effective mass over its braking force, ~2 ms at 10 mm/s); the
  brake stays at full weight for ``hold_time``. The force law's contact-stiffness fit
  takes no sample in this phase (the impact's force against x̂ measures the rotors'
  momentum and the observer's lag, not the contact), so the hold cannot wait for it.
* RELEASING: the brake's weight falls linearly from 1 to 0 over ``release_time``: the
  law's own q̈^ref is continuous through the handover and the brake's share goes to 0
  without a step (bumpless).
* TRACKING: the force law alone. If the reading stays below F_th for ``rearm_time``
  (the contact is gone), the reflex re-arms; ending force control re-arms it too.

The reflex only adds a damping term to q̈^ref: the PFC's torque constraint, the
saturation and the supervisor's limits apply to the sum as to any torque. The class is
pure (no clock: time is counted in cycles of T_s).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import IntEnum


class ReflexPhase(IntEnum):
    """Where the reflex is (telemetry and tests read it)."""

    ARMED = 0  #: out of contact, watching the raw force
    BRAKING = 1  #: touch detected: the brake at full weight
    RELEASING = 2  #: the brake ramped out, the law taking over
    TRACKING = 3  #: the force law alone


@dataclass(frozen=True)
class ReflexParams:
    """The reflex's parameters (controller.yaml ``force.reflex``)."""

    threshold_sigma: float  #: n_σ: the touch threshold in σ of the cell's noise
    noise_sigma: float  #: σ_decl: the cell's declared noise [N]
    threshold_min: float  #: F_min: the threshold is never below this above the offset [N]
    brake_rate: float  #: b: the brake's q̈^ref = -b q̇, q̇ from the encoders [1/s]
    hold_time: float  #: the brake at full weight this long [s]
    release_time: float  #: the brake's weight ramps from 1 to 0 over this [s]
    rearm_time: float  #: below the threshold this long in TRACKING: the contact is gone [s]

    @property
    def declared_threshold(self) -> float:
        """F_th before any reading: the offset taken as 0 (a tared cell) and σ as declared,
        max(n_σ σ_decl, F_min) [N] (what the impact model and the config's check use)."""
        return max(self.threshold_sigma * self.noise_sigma, self.threshold_min)

    @classmethod
    def of(cls, settings: object) -> ReflexParams:
        """From an object with attributes of the same names (controller.yaml's
        ``force.reflex``, :class:`hpfc_hil.config.controller.ReflexConfig`)."""
        return cls(**{f.name: float(getattr(settings, f.name)) for f in dataclasses.fields(cls)})


#: readings since force on before σ̂ counts beside σ_decl
NOISE_SAMPLES_MIN = 50

# the phases as module names: an Enum member looked up on its class costs ~0.1 µs a time
# in the 1 kHz path
_ARMED, _BRAKING, _RELEASING, _TRACKING = (
    ReflexPhase.ARMED,
    ReflexPhase.BRAKING,
    ReflexPhase.RELEASING,
    ReflexPhase.TRACKING,
)


class ContactReflex:
    """The reflex's state machine (see the module text). Per cycle: :meth:`update` with
    the raw force gives the brake's weight w ∈ [0, 1]."""

    __slots__ = (
        "_below",
        "_cycles",
        "_hold",
        "_m2",
        "_mean",
        "_n",
        "_rearm",
        "_release",
        "_released_at",
        "fired_at",
        "p",
        "phase",
        "threshold",
        "weight",
    )

    def __init__(self, params: ReflexParams, Ts: float):
        if not Ts > 0:
            raise ValueError(f"T_s = {Ts!r}; accepted: > 0")
        self.p = params
        self._hold = max(1, round(params.hold_time / Ts))
        self._release = max(1, round(params.release_time / Ts))
        self._rearm = max(1, round(params.rearm_time / Ts))
        self.reset()

    def reset(self) -> None:
        """Re-arm: the next force control starts in ARMED (or TRACKING, if it starts in
        contact) and measures the cell's offset and noise again."""
        self.phase = ReflexPhase.ARMED
        self.weight = 0.0
        self.threshold = math.inf  #: F_th [N]; inf until the first reading
        self.fired_at = -1  #: the cycle of force control the reflex fired in (-1: not yet)
        self._cycles = 0  # cycles of force control so far
        self._n = 0  # readings in the offset / noise statistics
        self._mean = 0.0
        self._m2 = 0.0
        self._below = 0  # TRACKING: consecutive readings below the threshold
        self._released_at = 0  # RELEASING: the cycle it began in

    def update(self, force: float) -> float:
        """The brake's weight this cycle, from this cycle's raw reading ``force`` [N]."""
        k = self._cycles
        self._cycles = k + 1
        phase = self.phase
        if phase is _TRACKING:
            if force > self.threshold:
                self._below = 0
            else:
                self._below += 1
                if self._below >= self._rearm:
                    self.phase, self._below = _ARMED, 0
            return 0.0
        if phase is _ARMED:
            if k == 0:
                # the first reading: the offset prior is 0 (a tared cell); a start in
                # contact (above the declared threshold already) is no impact to brake
                self.threshold = self.p.declared_threshold
                if force > self.threshold:
                    self.phase, self.weight = _TRACKING, 0.0
                    return 0.0
            if force > self.threshold:
                self.phase, self.weight, self.fired_at = _BRAKING, 1.0, k
                return 1.0
            # Welford's running mean and variance of the readings out of contact, and the
            # threshold from them, written out (the 1 kHz path)
            n = self._n + 1
            d = force - self._mean
            mean = self._mean + d / n
            m2 = self._m2 + d * (force - mean)
            self._n, self._mean, self._m2 = n, mean, m2
            p = self.p
            sigma = p.noise_sigma
            if n >= NOISE_SAMPLES_MIN:
                var = m2 / (n - 1)
                if var > sigma * sigma:
                    sigma = math.sqrt(var)
            band = p.threshold_sigma * sigma
            self.threshold = mean + (band if band > p.threshold_min else p.threshold_min)
            return 0.0
        if phase is _BRAKING:
            if k - self.fired_at >= self._hold:
                self.phase, self._released_at = _RELEASING, k
            return 1.0 if self.phase is _BRAKING else self._release_weight(k)
        return self._release_weight(k)  # RELEASING

    def _release_weight(self, k: int) -> float:
        done = k - self._released_at + 1
        if done >= self._release:
            self.phase, self.weight, self._below = _TRACKING, 0.0, 0
            return 0.0
        self.weight = 1.0 - done / self._release
        return self.weight
