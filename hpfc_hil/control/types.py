"""Records that cross the controller boundary: what goes in, what comes out.

The controller is pure: it receives a :class:`Measurement` and the current
:class:`References` each cycle and returns a :class:`Command`. It does no I/O and reads
no clock; the loop owns time.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

Vec3 = tuple[float, float, float]
Flags3 = tuple[bool, bool, bool]


class RefMode(IntEnum):
    """Which reference drives the controller this cycle."""

    JOINT = 0  #: joint-space set point q_ref (e.g. the move to q0_ref)
    WORKSPACE = 1  #: workspace pose X_ref = [x, y, φ]
    FORCE = 2  #: F_x^ref on x, y and φ held from X_ref (Section III-B)


@dataclass(frozen=True, slots=True)
class Measurement:
    """One cycle's sensor values in SI units.

    ``q``: joint angles [rad] from the encoders. ``force``: load-cell force [N] along the
    end-effector axis, positive when the tip pushes on the environment.
    """

    q: Vec3
    force: float = 0.0


@dataclass(frozen=True, slots=True)
class References:
    """The operator's references; an immutable snapshot swapped at cycle boundaries."""

    mode: RefMode = RefMode.JOINT
    q: Vec3 = (0.0, 0.0, 0.0)  #: joint set point [rad] (JOINT)
    X: Vec3 = (0.0, 0.0, 0.0)  #: workspace pose [m, m, rad] (WORKSPACE; y, φ in FORCE)
    fx: float = 0.0  #: F_x^ref [N] (FORCE)


class ControlInternals(NamedTuple):
    """What the controller computed on the way, for telemetry. Immutable; a NamedTuple
    rather than a frozen dataclass because the controller makes one every cycle (0.4 µs
    against 1.6 µs for its ten fields)."""

    q_hat: Vec3  #: IDOB joint angle estimate [rad]
    dq_hat: Vec3  #: IDOB joint velocity estimate [rad/s]
    tau_d_hat: Vec3  #: IDOB disturbance estimate τ̂_d [N m], eq. (4)
    q_ref: Vec3  #: joint-space set point s fed to the joint controller [rad]
    X_hat: Vec3  #: FK of q_hat [m, m, rad]
    X_ref: Vec3  #: workspace reference actually used (after the force law) [m, m, rad]
    force_filtered: float  #: low-passed load-cell force [N]
    ddq_ref: Vec3  #: acceleration reference q̈_ref [rad/s²] after the constraint
    tau_unconstrained: Vec3  #: J_n q̈_ref + τ̂_d before constraint / saturation [N m]
    saturated: Flags3  #: torque constraint or saturation active per joint


@dataclass(frozen=True, slots=True)
class Command:
    """Joint torques [N m], already inside ±τ_limit, and the internals that produced them."""

    tau: Vec3
    internals: ControlInternals
