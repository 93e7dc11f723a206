"""Named emulator profiles: the plant's physics, one YAML file each.

A profile is ``<name>.yaml`` in ``config/profiles/`` (the shipped ones) or in a directory
of ``$HPFC_PROFILE_PATH`` (colon-separated; searched first), or a path to a YAML file.
Its keys are the physics fields of :class:`~sim_bus.pybullet_arm.PybulletOptions`
(:class:`PlantProfile`); a key not given is that class's default. ``hpfc calibrate``
writes profiles of this form, with each fitted value's uncertainty
(docs/calibration.md).

The shipped profiles:

* ``paper-fit`` (the default): the emulator fitted to the paper's Table IV-B by
  ``hpfc calibrate config/calibration/paper_iv_b.yaml``;
* ``steel-mount``: the stress case, the paper's arm as catalogues put it (flexible
  joints, a load cell on a steel mount of 0.99 MN/m, 0.3 × J_n), which the paper's own
  measurements rule out as its hardware (docs/calibration.md);
* ``soft``: rigid joints, J_n, 1 kN/m with 50 N s/m: a cheap
  quiet plant for tests and tools.

This module does not import PyBullet until :func:`plant_options` is called, so that the
CLI can list and check profile names at parse time.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hpfc_base.paths import default_config_dir
from hpfc_base.schema import NO_VALUE, ConfigError, build, choice, load_yaml, number, text, vector

if TYPE_CHECKING:
    from sim_bus.pybullet_arm import PybulletOptions

#: the profile ``hpfc reproduce``, ``hpfc sim``, ``hpfc daemon --sim`` and the sweeps use
#: unless told otherwise
DEFAULT_PROFILE = "paper-fit"

#: the directories named profiles are looked up in, before the config dir's ``profiles/``
PROFILE_PATH_ENV = "HPFC_PROFILE_PATH"


@dataclass(frozen=True)
class PlantProfile:
    """A profile file: the physics of the emulated arm, mount and load cell (every key
    optional; a key not given is :class:`~sim_bus.pybullet_arm.PybulletOptions`'
    default). Units and meaning as in that class."""

    description: str = text(default="", doc="one line: what this plant is")
    joints: str = choice("rigid", "flexible", default="rigid", doc="harmonic drives: rigid or two-mass")
    inertia_scale: float = number(gt=0.01, le=10.0, default=1.0, doc="arm inertia / J_n at q0_ref")
    viscous: tuple[float, ...] = vector(3, ge=0.0, le=100.0, default=(0.5, 0.4, 0.2), doc="[N m s/rad]")
    coulomb: tuple[float, ...] = vector(3, ge=0.0, le=100.0, default=(0.3, 0.25, 0.15), doc="[N m]")
    gear_stiffness: tuple[float, ...] = vector(
        3, gt=0.0, le=1e8, default=(1.4e4, 1.1e4, 0.6e4), doc="flexspline K [N m/rad] (flexible)"
    )
    gear_damping_ratio: float = number(ge=0.0, le=2.0, default=0.05, doc="ζ of each joint's mode (flexible)")
    contact_stiffness: float = number(gt=0.0, le=1e9, default=1e3, doc="load cell + mount [N/m]")
    contact_damping: float = number(ge=0.0, le=1e5, default=50.0, doc="[N s/m]")
    mount_x: float = number(gt=0.3, lt=0.6, default=0.50, doc="face of the mount [m]")
    force_noise: float = number(ge=0.0, le=10.0, default=0.01, doc="load-cell noise σ [N]")
    force_resolution: float = number(ge=0.0, le=10.0, default=0.0, doc="load-cell resolution [N]; 0: none")
    steps_per_period: int = number(ge=0, le=1000, default=0, doc="physics steps per highest resonance period")
    #: σ of each fitted value (``hpfc calibrate``; keys as the fields, ``coulomb.2`` for a joint)
    uncertainty: Mapping[str, float] = field(default_factory=lambda: types.MappingProxyType({}))

    def physics(self) -> dict[str, Any]:
        """The :class:`~sim_bus.pybullet_arm.PybulletOptions` fields this profile sets."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name not in ("description", "uncertainty")
        }


#: the fields a profile (and a scenario's or a fit's override) may set
PHYSICS_FIELDS = tuple(
    f.name for f in dataclasses.fields(PlantProfile) if f.name not in ("description", "uncertainty")
)


def profile_dirs() -> list[Path]:
    """Where named profiles are looked up, in order: ``$HPFC_PROFILE_PATH``'s directories,
    then the config dir's ``profiles/``."""
    extra = [Path(p) for p in os.environ.get(PROFILE_PATH_ENV, "").split(os.pathsep) if p]
    return [*extra, default_config_dir() / "profiles"]


def profile_names() -> list[str]:
    """Every profile name found, sorted."""
    names = {p.stem for d in profile_dirs() if d.is_dir() for p in d.glob("*.yaml")}
    return sorted(names)


def profile_path(name_or_path: str | Path) -> Path:
    """The file of a profile name, or the path itself when it ends in ``.yaml``/``.yml``.
    ConfigError naming the accepted names for a name that is not found."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        return p
    for d in profile_dirs():
        f = d / f"{p.name}.yaml"
        if f.is_file():
            return f
    raise ConfigError(
        "plant profile",
        str(name_or_path),
        f"one of {', '.join(profile_names()) or 'none found'} (in {', '.join(map(str, profile_dirs()))}) "
        "or a path to a .yaml file",
        "is not a profile",
    )


def load_profile(name_or_path: str | Path) -> PlantProfile:
    """The profile of a name or a path (ConfigError: not found, or a bad value)."""
    return load_yaml(profile_path(name_or_path), PlantProfile)


def profile_from_mapping(data: Mapping[str, Any]) -> PlantProfile:
    """A profile from its keys (ConfigError for an unknown key or a bad value)."""
    return build(PlantProfile, dict(data))


def check_profile(name_or_path: str) -> str:
    """``name_or_path`` if it loads; ConfigError otherwise."""
    load_profile(name_or_path)
    return name_or_path


def profile_argument(text: str) -> str:
    """argparse ``type=`` of ``--profile``: :func:`check_profile`, its ConfigError as the
    argument's error (the message names the profiles there are)."""
    try:
        return check_profile(text)
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def plant_options(profile: str | Path | PlantProfile, **overrides: Any) -> PybulletOptions:
    """The profile's options with ``overrides`` (any
    :class:`~sim_bus.pybullet_arm.PybulletOptions` field) on top. ValueError (a
    ConfigError) for a profile that is not found or does not load."""
    from sim_bus.pybullet_arm import PybulletOptions  # noqa: PLC0415 - PyBullet at call time

    prof = profile if isinstance(profile, PlantProfile) else load_profile(profile)
    return dataclasses.replace(PybulletOptions(**prof.physics()), **overrides)


def with_values(prof: PlantProfile, values: Mapping[str, float]) -> PlantProfile:
    """``prof`` with ``values`` set: a field name (``contact_stiffness``) or one joint of a
    per-joint field (``coulomb.2``, joints from 1). ConfigError for another name."""
    fields: dict[str, Any] = {}
    for name, v in values.items():
        base, _, joint = name.partition(".")
        if base not in PHYSICS_FIELDS:
            raise ConfigError(
                name, v, f"one of {', '.join(PHYSICS_FIELDS)} (per joint: coulomb.1 …)", "is unknown"
            )
        current = fields.get(base, getattr(prof, base))
        if joint:
            if not isinstance(current, tuple) or joint not in ("1", "2", "3"):
                raise ConfigError(
                    name, v, f"{base} per joint .1, .2 or .3 (a 3-vector field)", "is not a joint"
                )
            vec = list(current)
            vec[int(joint) - 1] = v
            fields[base] = tuple(vec)
        elif isinstance(current, tuple):
            raise ConfigError(name, v, f"{base}.1, {base}.2 or {base}.3: one joint of it", "is a vector")
        else:
            fields[base] = v
    try:
        return dataclasses.replace(prof, **fields)
    except (TypeError, ValueError) as e:  # pragma: no cover - replace re-checks nothing
        raise ConfigError("profile", NO_VALUE, "the profile's fields", str(e)) from None


def describe(opts: Any, profile: str = "") -> str:
    """One line for figure titles and tables: profile, joints, contact (or no mount),
    inertia."""
    head = f"{profile}: " if profile else ""
    contact = (
        f"contact {opts.contact_stiffness:.3g} N/m, c = {opts.contact_damping:.3g} N s/m"
        if opts.mount_x is not None
        else "no mount"
    )
    return f"{head}{opts.joints} joints, {contact}, inertia {opts.inertia_scale:.3g} × J_n"
