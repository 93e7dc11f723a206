from __future__ import annotations

import os

import pytest
from hypothesis import settings

from hpfc_hil.config import ControllerConfig, RobotConfig, load_controller, load_robot


@pytest.fixture(scope="session")
def robot() -> RobotConfig:
    return load_robot()


@pytest.fixture(scope="session")
def ctrl_cfg() -> ControllerConfig:
    return load_controller()


# CI runs the property tests with a fixed derandomised search, so that a run is
# reproducible; locally each run explores new examples.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
