"""Experiment scenario files (``config/scenarios/iv_*.yaml``): what to run, for how long,
against which plant.

```yaml
name: iv_b
description: ...
timing: {duration: 100.0, force_from: 30.0, window: [50.0, 100.0]}
short:  {duration: 8.0, force_from: 4.0, window: [6.0, 8.0]}   # the test-suite variant
plant:  {profile: soft, mount_x: 0.50}   # sim_bus/plant_profiles.py; any value overrides it
runs:
  - {label: proposed-2N, controller: proposed, fx: 2.0, gain_set: 2N}
  - {label: proposed-5N, controller: proposed, fx: 5.0, gain_set: 5N,
     torque_limits: [4.0, 4.0, 2.0]}          # lowered so that 5 N saturates (say why)
  - {label: ..., t_ref: [1.0, 1.0, 0.7]}       # IV-D
  - {label: ..., force_law: adaptive}          # the proposed method's K_f (controller.yaml's if not given)
pushes: [...]                                 # IV-C, as in sim_bus/scenario.py
```
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hpfc_base.schema import (
    NO_VALUE,
    ConfigError,
    choice,
    field_bounds,
    load_yaml,
    number,
    text,
    vector,
)
from hpfc_hil.config import default_config_dir
from hpfc_hil.config.controller import PfcConfig
from sim_bus.plant_profiles import DEFAULT_PROFILE, describe, load_profile, plant_options
from sim_bus.pybullet_arm import PybulletOptions
from sim_bus.scenario import PushCfg

#: a run's T_ref is checked against exactly controller.yaml's range for pfc.t_ref
_T_REF = field_bounds(PfcConfig, "t_ref")


@dataclass(frozen=True)
class TimingCfg:
    duration: float = number(gt=0.0, le=3600.0, doc="[s]")
    force_from: float = number(ge=0.0, le=3600.0, doc="force control starts [s]")
    window: tuple[float, ...] = vector(2, ge=0.0, le=3600.0, doc="mean force error window [s]")

    def __post_init__(self) -> None:
        if not self.force_from < self.duration:
            raise ConfigError(
                "force_from", self.force_from, f"a time < duration = {self.duration:g}", "is too late"
            )
        if not self.window[0] < self.window[1]:
            raise ConfigError(
                "window[1]", self.window[1], f"a time > window[0] = {self.window[0]:g}", "is not after it"
            )


#: a PlantCfg number left at this is the profile's value
FROM_PROFILE = math.nan


@dataclass(frozen=True)
class PlantCfg:
    """The emulated plant: a profile (:mod:`sim_bus.plant_profiles`: a name or a path) and
    what this scenario changes in it; a value not given is the profile's."""

    profile: str = text(default=DEFAULT_PROFILE, doc="emulator profile: a name or a .yaml path")
    mount_x: float = number(gt=0.3, lt=0.6, default=FROM_PROFILE, doc="face of the mount [m]")
    joints: str = choice("profile", "rigid", "flexible", default="profile", doc="harmonic drives")
    contact_stiffness: float = number(gt=0.0, le=1e9, default=FROM_PROFILE, doc="[N/m]")
    contact_damping: float = number(ge=0.0, le=1e5, default=FROM_PROFILE, doc="[N s/m]")
    inertia_scale: float = number(gt=0.01, le=10.0, default=FROM_PROFILE, doc="arm inertia / J_n at q0_ref")
    force_noise: float = number(ge=0.0, le=10.0, default=FROM_PROFILE, doc="load-cell noise [N]")
    force_resolution: float = number(ge=0.0, le=10.0, default=FROM_PROFILE, doc="load-cell resolution [N]")
    viscous: tuple[float, ...] = vector(None, min_length=0, ge=0.0, le=100.0, default=(), doc="[N m s/rad]")
    coulomb: tuple[float, ...] = vector(None, min_length=0, ge=0.0, le=100.0, default=(), doc="[N m]")

    def __post_init__(self) -> None:
        load_profile(self.profile)  # ConfigError naming the profiles there
        for name in ("viscous", "coulomb"):
            if getattr(self, name) and len(getattr(self, name)) != 3:
                raise ConfigError(name, list(getattr(self, name)), "3 values or none", "has the wrong length")

    def overrides(self) -> dict[str, Any]:
        """The physics this scenario sets over its profile."""
        mine: dict[str, Any] = {
            k: getattr(self, k)
            for k in (
                "mount_x",
                "contact_stiffness",
                "contact_damping",
                "inertia_scale",
                "force_noise",
                "force_resolution",
            )
            if not math.isnan(getattr(self, k))
        }
        mine.update({k: getattr(self, k) for k in ("viscous", "coulomb") if getattr(self, k)})
        if self.joints != "profile":
            mine["joints"] = self.joints
        return mine

    def options(self, mount: bool = True, **fields: Any) -> PybulletOptions:
        """The plant options: the profile, then this scenario's values, then ``fields``
        (pose, mount time, pushes: what the run decides); ``mount``: False for no mount."""
        mine = self.overrides()
        if not mount:
            mine["mount_x"] = None
        return plant_options(self.profile, **{**mine, **fields})

    def describe(self, mount: bool = True) -> str:
        """One line naming the contact model (``mount``: False for a scenario without
        one), for titles and tables."""
        return describe(self.options(mount=mount), self.profile)


@dataclass(frozen=True)
class RunCfg:
    label: str = text()
    controller: str = choice("proposed", "hpfc", "drac")
    fx: float = number(gt=0.0, le=50.0, doc="F_x^ref [N]")
    gain_set: str = choice("2N", "5N", default="2N")
    t_ref: tuple[float, ...] = vector(
        3, ge=_T_REF.ge, gt=_T_REF.gt, le=_T_REF.le, lt=_T_REF.lt, default=(1.0, 1.0, 1.0)
    )
    torque_limits: tuple[float, ...] = vector(None, min_length=0, ge=0.01, le=1e4, default=())
    paper: str = text(default="", doc="key of the paper's numbers to compare with")
    #: the proposed method's K_f for this run (controller.yaml's force.law unless given)
    force_law: str = choice("config", "adaptive", "constant", default="config")
    #: the contact class this run declares: force.max_contact_stiffness for the adaptive
    #: law's approach speed [N/m] (0: controller.yaml's)
    max_contact_stiffness: float = number(ge=0.0, le=1e9, default=0.0)
    #: the arm's inertia / J_n this run declares for the impact model (0: controller.yaml's)
    impact_inertia: float = number(ge=0.0, le=100.0, default=0.0)
    #: external forces on this run (IV-C); times count from the start of the second phase
    pushes: tuple[PushCfg, ...] = vector(None, min_length=0, default=())


@dataclass(frozen=True)
class ExperimentCfg:
    name: str = text()
    timing: TimingCfg
    short: TimingCfg
    runs: tuple[RunCfg, ...] = vector(None, min_length=1)
    description: str = text(default="")
    plant: PlantCfg = PlantCfg()
    #: after the joint move: force control (IV-B, IV-D) or a workspace hold of X0_ref (IV-C)
    second_phase: str = choice("force", "workspace", default="force")
    #: external forces on every run; times count from the start of the second phase
    pushes: tuple[PushCfg, ...] = vector(None, min_length=0, default=())

    def __post_init__(self) -> None:
        labels = [r.label for r in self.runs]
        if len(set(labels)) != len(labels):
            raise ConfigError("runs", labels, "distinct labels", "repeats a label")
        for i, r in enumerate(self.runs):
            if r.torque_limits and len(r.torque_limits) != 3:
                raise ConfigError(
                    f"runs[{i}].torque_limits",
                    list(r.torque_limits),
                    "3 limits or none",
                    "has the wrong length",
                )


def scenario_dir() -> Path:
    """``scenarios/`` in the config dir."""
    return default_config_dir() / "scenarios"


def load_experiment(name_or_path: str | Path) -> ExperimentCfg:
    """``iv_b`` (a file in config/scenarios/) or a path to a YAML file.

    Raises :class:`ConfigError` for a name with no file (listing the names there), and
    as :func:`~hpfc_base.schema.load_yaml` for a file that cannot be read, is not
    UTF-8 or YAML, or has a bad value.
    """
    p = Path(name_or_path)
    if not p.suffix:
        d = scenario_dir()
        p = d / f"{p.name}.yaml"
        if not p.exists():
            names = ", ".join(sorted(f.stem for f in d.glob("*.yaml"))) or "none there"
            raise ConfigError(
                f"scenario {str(name_or_path)!r}",
                NO_VALUE,
                f"a scenario name in {d} ({names}) or a path to a YAML file",
                "is not there",
            )
    return load_yaml(p, ExperimentCfg)
