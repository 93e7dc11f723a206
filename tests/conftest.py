from __future__ import annotations

import pytest

from hpfc_hil.config import ControllerConfig, RobotConfig, load_controller, load_robot


@pytest.fixture(scope="session")
def robot() -> RobotConfig:
    return load_robot()


@pytest.fixture(scope="session")
def ctrl_cfg() -> ControllerConfig:
    return load_controller()
