"""Robot description: geometry, masses, nominal inertia, limits, sample time.

Numbers are the paper's Section IV (l = 0.20 m, m = 0.22 / 0.77 kg,
J_n = diag(2.6683, 1.6772, 0.8155) kg·m², τ_limit = 20.736 / 20.736 / 12.672 N·m,
T_s = 1 ms).
"""

from __future__ import annotations

from dataclasses import dataclass

from hpfc_base.schema import ConfigError, number, vector


@dataclass(frozen=True)
class LinkConfig:
    lengths: tuple[float, ...] = vector(3, gt=0.0, le=5.0, doc="L1, L2, L3 [m]")
    masses: tuple[float, ...] = vector(3, gt=0.0, le=100.0, doc="link masses m1, m3, m5 [kg]")
    motor_masses: tuple[float, ...] = vector(
        2, ge=0.0, le=100.0, doc="motor masses m2, m4 at joints 2 and 3 [kg]"
    )


@dataclass(frozen=True)
class JointLimitConfig:
    lower: tuple[float, ...] = vector(3, ge=-6.3, le=6.3, doc="lower joint limits [rad]")
    upper: tuple[float, ...] = vector(3, ge=-6.3, le=6.3, doc="upper joint limits [rad]")

    def __post_init__(self) -> None:
        for i, (lo, hi) in enumerate(zip(self.lower, self.upper, strict=True)):
            if not lo < hi:
                raise ConfigError(
                    f"upper[{i}]", hi, f"a value > lower[{i}] = {lo:g}", "is not above the lower limit"
                )


@dataclass(frozen=True)
class WorkspaceLimitConfig:
    x: tuple[float, ...] = vector(2, ge=-10.0, le=10.0, doc="[min, max] tip x [m]")
    y: tuple[float, ...] = vector(2, ge=-10.0, le=10.0, doc="[min, max] tip y [m]")
    phi: tuple[float, ...] = vector(2, ge=-6.3, le=6.3, doc="[min, max] attitude [rad]")

    def __post_init__(self) -> None:
        for name in ("x", "y", "phi"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ConfigError(
                    f"{name}[1]", hi, f"a value > {name}[0] = {lo:g}", "is not above the minimum"
                )


@dataclass(frozen=True)
class RobotConfig:
    sample_time: float = number(gt=0.0, le=0.1, doc="controller period T_s [s]")
    links: LinkConfig
    nominal_inertia: tuple[float, ...] = vector(3, gt=0.0, le=1e3, doc="diag(J_n) [kg m^2]")
    torque_limits: tuple[float, ...] = vector(3, gt=0.0, le=1e4, doc="τ_limit per joint [N m]")
    joint_limits: JointLimitConfig
    workspace_limits: WorkspaceLimitConfig
