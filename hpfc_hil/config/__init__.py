"""Configuration: YAML files loaded into validated frozen dataclasses."""

from __future__ import annotations

import os
from pathlib import Path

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
from hpfc_hil.config.robot import RobotConfig
from hpfc_hil.config.schema import ConfigError, build, load_yaml

#: ``config/`` at the top of the source checkout (the project installs editable).
_REPO_CONFIG = Path(__file__).resolve().parents[2] / "config"


def default_config_dir() -> Path:
    """``$HPFC_CONFIG_DIR`` if set, else the checkout's ``config/``."""
    env = os.environ.get("HPFC_CONFIG_DIR")
    return Path(env) if env else _REPO_CONFIG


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
