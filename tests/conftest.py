from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import processes
import pytest
from hypothesis import settings

from hpfc_hil.config import ControllerConfig, RobotConfig, default_config_dir, load_controller, load_robot


@pytest.fixture(scope="session")
def robot() -> RobotConfig:
    return load_robot()


@pytest.fixture(scope="session")
def ctrl_cfg() -> ControllerConfig:
    return load_controller()


#: The tests against the soft contacts (1 kN/m, 50 N s/m: the nominal plant, the
#: emulator's ``soft`` profile and PyBullet's default options) run the shipped config: its
#: derived approach speed (force.max_contact_stiffness, docs/method.md "The approach
#: speed") is about 10 mm/s, which meets a soft wall with no contact loss.


@pytest.fixture(scope="session")
def soft_cfg(ctrl_cfg) -> ControllerConfig:
    """The controller config of the soft-contact tests (the shipped one)."""
    return ctrl_cfg


@pytest.fixture
def soft_config_dir(tmp_path) -> Path:
    """A copy of the shipped config directory, for ``hpfc --config-dir`` in another
    process (a test may edit its copy)."""
    d = tmp_path / "config-soft-contact"
    shutil.copytree(default_config_dir(), d)
    return d


# CI runs the property tests with a fixed derandomised search, so that a run is
# reproducible; locally each run explores new examples. Neither has a per-example
# deadline: a verdict must not depend on the machine's load (a VM here stalls for 1 s
# now and then; one such stall failed a mailbox property with "DeadlineExceeded").
settings.register_profile("ci", derandomize=True, print_blob=True, deadline=None)
settings.register_profile("local", deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "local")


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


@pytest.fixture
def runtime_dirs():
    """``runtime_dirs(tag)``: a short runtime directory for a daemon (a Unix socket path has
    at most 107 bytes, so not under pytest's tmp_path), removed after the test."""
    made: list[Path] = []

    def make(tag: str) -> Path:
        d = Path(tempfile.mkdtemp(prefix=f"hpfc-{tag}-", dir="/tmp"))
        made.append(d)
        return d

    yield make
    for d in made:
        shutil.rmtree(d, ignore_errors=True)
