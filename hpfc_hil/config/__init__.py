"""Configuration: YAML files loaded into validated frozen dataclasses."""

from __future__ import annotations

from pathlib import Path

from hpfc_base.paths import default_config_dir
from hpfc_base.robot import RobotConfig
from hpfc_base.schema import ConfigError, build, load_yaml
from hpfc_hil.config.controller import (
    ControllerConfig,
    DracGains,
    ForceConfig,
    HpfcGains,
    IdobConfig,
    IkConfig,
    PfcConfig,
    critical_damping,
)


def load_robot(path: str | Path | None = None) -> RobotConfig:
    return load_yaml(path or default_config_dir() / "robot.yaml", RobotConfig)


def load_controller(path: str | Path | None = None) -> ControllerConfig:
    return load_yaml(path or default_config_dir() / "controller.yaml", ControllerConfig)


__all__ = [
    "ConfigError",
    "ControllerConfig",
    "DracGains",
    "ForceConfig",
    "HpfcGains",
    "IdobConfig",
    "IkConfig",
    "PfcConfig",
    "RobotConfig",
    "build",
    "critical_damping",
    "default_config_dir",
    "load_controller",
    "load_robot",
    "load_yaml",
]
