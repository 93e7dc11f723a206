"""Controller parameters: IDOB, PFC, IK, force law, and the two baselines' gain sets.

Defaults in ``config/controller.yaml`` are the paper's Section IV-A.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

from hpfc_base.schema import ConfigError, choice, number, vector


@dataclass(frozen=True)
class IdobConfig:
    poles: tuple[float, ...] = vector(
        9,
        lt=0.0,
        ge=-5000.0,
        doc="continuous-time poles [1/s]; joint i gets poles[3i:3i+3] (eqs. 10-11)",
    )

    def __post_init__(self) -> None:
        for j in range(3):
            trio = self.poles[3 * j : 3 * j + 3]
            if len(set(trio)) != 3:
                raise ConfigError(
                    f"poles[{3 * j}:{3 * j + 3}]",
                    list(trio),
                    "three distinct negative poles per joint",
                    "repeats a pole",
                )


#: the accepted T_ref per joint [s], in controller.yaml and for ``hpfc tref`` alike
T_REF_MIN, T_REF_MAX = 0.01, 60.0


@dataclass(frozen=True)
class PfcConfig:
    coincidence_points: int = number(ge=1, le=3, doc="n in eq. (29); one base function each")
    t_ref: tuple[float, ...] = vector(3, ge=T_REF_MIN, le=T_REF_MAX, doc="target response time [s] (28)")


@dataclass(frozen=True)
class IkConfig:
    weights: tuple[float, ...] = vector(3, gt=0.0, le=1e6, doc="W_e = diag(w1, w2, w3) (20)")
    damping_bias: float = number(ge=0.0, le=1.0, doc="λ in eq. (21)")
    increment_limit: float = number(
        gt=0.0, le=100.0, doc="anchor 'reference': max set-point speed, |q̃| <= this · T_s [rad/s]"
    )
    anchor: str = choice("estimate", "reference", doc="q(k) of eq. (16): q̂(k) or q^ref(k-1)")
    offset_limit: float = number(gt=0.0, le=10.0, doc="anchor 'estimate': max |q̃| [rad]")
    singular_bias: float = number(ge=0.0, le=10.0, doc="gain of the '+X_e' term of eq. (19)")
    elbow: str = choice("up", "down", doc="q0_ref branch: up = elbow on the +y side (q2 < 0)")


@dataclass(frozen=True)
class ReflexConfig:
    """The contact reflex of the adaptive law (docs/method.md, "The contact reflex")."""

    threshold_sigma: float = number(
        gt=0.0, le=100.0, default=8.0, doc="touch threshold in σ of the cell's noise"
    )
    noise_sigma: float = number(gt=0.0, le=10.0, default=0.01, doc="the cell's declared noise σ [N]")
    threshold_min: float = number(
        ge=0.0, le=10.0, default=0.1, doc="touch threshold at least [N] above the offset"
    )
    brake_rate: float = number(gt=0.0, le=2000.0, default=100.0, doc="brake q̈^ref = -b q̇ (encoders) [1/s]")
    hold_time: float = number(gt=0.0, le=10.0, default=0.5, doc="brake at full weight for [s]")
    release_time: float = number(gt=0.0, le=10.0, default=0.2, doc="brake weight 1 → 0 over [s]")
    rearm_time: float = number(gt=0.0, le=10.0, default=0.05, doc="below threshold this long: re-armed [s]")


@dataclass(frozen=True)
class ForceConfig:
    gain_per_newton: float = number(gt=0.0, le=1e6, doc="K_f = gain_per_newton · F_x^ref [1/m]")
    gain_floor: float = number(gt=0.0, le=1e6, doc="lower bound on K_f [N/m] (F_x^ref → 0)")
    lowpass_time_constant: float = number(gt=0.0, le=10.0, doc="load-cell low-pass [s]")
    max_reference: float = number(gt=0.0, le=1e4, doc="largest accepted F_x^ref [N]")
    #: the proposed method's K_f: "adaptive" (docs/method.md) or "constant" (K_f = 10 F_x^ref);
    #: DRAC always uses the constant one (the paper's gains)
    law: str = choice("adaptive", "constant", default="adaptive", doc="the proposed method's K_f law")
    max_contact_stiffness: float = number(
        gt=0.0,
        le=1e9,
        default=2.5e5,
        doc="adaptive: the stiffest contact the tip may meet, as the tip sees it [N/m]",
    )
    impact_force: float = number(
        gt=0.0,
        le=1e4,
        default=15.0,
        doc="adaptive: the raw force an impact at the approach speed may reach [N]",
    )
    impact_inertia: float = number(
        gt=0.0, le=100.0, default=1.0, doc="adaptive: the arm's inertia / J_n the impact model assumes"
    )
    reflex: ReflexConfig = dataclasses.field(default_factory=ReflexConfig)
    friction_compensation: float = number(
        ge=0.0, le=1.0, default=0.8, doc="adaptive: share of the approach's friction fed forward in contact"
    )
    friction_sign_acceleration: float = number(
        gt=0.0, le=100.0, default=0.003, doc="adaptive: the feed-forward fades below this |q̈^ref| [rad/s²]"
    )
    damping_ratio: float = number(gt=0.0, lt=1.0, default=0.7, doc="adaptive: ζ of the force loop in contact")
    gain_max: float = number(gt=0.0, le=1e9, default=1e6, doc="adaptive: upper bound on K_f [N/m]")
    contact_fraction: float = number(
        gt=0.0, lt=1.0, default=0.2, doc="adaptive: contact at F ≥ this · F_x^ref"
    )
    min_deflection: float = number(
        gt=0.0, le=0.01, default=1e-5, doc="adaptive: spread of x̂ (σ) before K̂_e is believed [m]"
    )
    rise_time_constant: float = number(gt=0.0, le=10.0, default=0.005, doc="adaptive: K_f rises ≤ e per [s]")
    estimate_time_constant: float = number(
        gt=0.0, le=100.0, default=0.2, doc="adaptive: forgetting of the K̂_e fit [s]"
    )
    fall_time_constant: float = number(gt=0.0, le=100.0, default=0.5, doc="adaptive: K_f falls ≤ e per [s]")

    def __post_init__(self) -> None:
        r = self.reflex
        touch = max(r.threshold_sigma * r.noise_sigma, r.threshold_min)
        if self.impact_force <= touch:
            raise ConfigError(
                "impact_force",
                self.impact_force,
                f"a force above the reflex's touch threshold ({touch:g} N: reflex.threshold_sigma × "
                "reflex.noise_sigma, at least reflex.threshold_min), or the law would never approach",
                "is too small",
            )


@dataclass(frozen=True)
class HpfcGains:
    """Conventional HPFC, eqs. (41)-(44)."""

    k_phx: tuple[float, ...] = vector(3, ge=0.0, le=1e6)
    k_dhx: tuple[float, ...] = vector(3, ge=0.0, le=1e6)
    k_phf: tuple[float, ...] = vector(3, ge=0.0, le=1e6)


@dataclass(frozen=True)
class DracGains:
    """DOB-based resolved acceleration control, eqs. (45)-(46)."""

    k_px: tuple[float, ...] = vector(3, ge=0.0, le=1e6)
    k_dx: tuple[float, ...] = vector(3, ge=0.0, le=1e6)


@dataclass(frozen=True)
class HpfcConfig:
    pinv_rcond: float = number(gt=0.0, lt=1.0, doc="relative cut-off of J⁺ singular values")
    gain_sets: Mapping[str, HpfcGains]  # type: ignore[misc]


@dataclass(frozen=True)
class DracConfig:
    pinv_rcond: float = number(gt=0.0, lt=1.0, doc="relative cut-off of J⁺ singular values")
    gain_sets: Mapping[str, DracGains]  # type: ignore[misc]


@dataclass(frozen=True)
class ControllerConfig:
    idob: IdobConfig
    pfc: PfcConfig
    ik: IkConfig
    force: ForceConfig
    hpfc: HpfcConfig
    drac: DracConfig

    def with_force(self, **changes: object) -> ControllerConfig:
        """This config with ``changes`` to its ``force`` section (e.g. ``law="constant"``)."""
        return dataclasses.replace(self, force=dataclasses.replace(self.force, **changes))


def critical_damping(kp: tuple[float, ...]) -> tuple[float, ...]:
    """K_d = 2·√K_p, the paper's rule for K_dhx and K_dx."""
    return tuple(2.0 * math.sqrt(k) for k in kp)
