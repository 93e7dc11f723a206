from __future__ import annotations

import os

import processes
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


@pytest.fixture
def procs():
    """Start processes with ``procs.hpfc(...)`` / ``procs.spawn([...])`` (tests/processes.py);
    at teardown, passed or failed, the group of each one still alive is SIGKILLed and
    reaped. A test that wants a clean shutdown (SIGTERM, exit status) does it itself."""
    spawner = processes.Spawner()
    try:
        yield spawner
    finally:
        spawner.close()


def pytest_sessionfinish(session, exitstatus):
    """Fail the run if anything started through tests/processes.py is still alive."""
    processes.finish_session(session)


#: skip reasons that mean "this machine lacks what CI must have": under CI=true such a
#: skip fails the test (a developer's machine may still skip); vcan0 is not among them —
#: the CI kernel has no vcan module
CI_REQUIRED = ("private network namespace", "systemd-analyze", "Chromium")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Under CI=true, a test that skips for want of the namespace, systemd-analyze or
    Chromium fails the run with the reason, instead of passing silently."""
    outcome = yield
    rep = outcome.get_result()
    if not os.environ.get("CI") or not rep.skipped or rep.when not in ("setup", "call"):
        return
    reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
    if any(k in reason for k in CI_REQUIRED):
        rep.outcome = "failed"
        rep.longrepr = f"CI=true: this test must run in CI but would skip: {reason}"
