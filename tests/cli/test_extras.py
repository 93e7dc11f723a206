"""The controller PC installs the core only (pyproject.toml ``dependencies``); the
emulator, the figures and the dashboard are extras. The daemon's and the clients' imports
must stay inside the core, and a command whose extra is missing says which to install."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from hpfc_hil.cli import EXTRA_MODULES, build_parser, extras_needed, main
from hpfc_hil.errors import EXIT_CONFIG

ROOT = Path(__file__).resolve().parents[2]


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_the_core_leaves_the_emulator_the_figures_and_the_dashboard_to_extras():
    project = _pyproject()["project"]
    core = " ".join(project["dependencies"])
    extras = project["optional-dependencies"]
    for extra, pkg in (("emulator", "pybullet"), ("plots", "matplotlib"), ("dashboard", "rerun-sdk")):
        assert pkg not in core
        assert any(d.startswith(pkg) for d in extras[extra])
    for extra, pkg in (("calibrate", "optuna"), ("cluster", "distributed")):
        assert pkg not in core
        assert any(d.startswith(pkg) for d in extras[extra])
    assert extras["all"] == ["hpfc-hil[emulator,plots,dashboard,calibrate,cluster]"]
    assert "hpfc-hil[all]" in extras["dev"]  # `make install` / CI install everything


def test_the_daemon_and_the_clients_import_nothing_of_the_extras():
    """In a fresh interpreter: everything `hpfc daemon` on a real bus and the client
    commands import, then no extra's module may be loaded."""
    code = (
        "import sys\n"
        "import hpfc_hil.cli, hpfc_hil.loop.control_loop, hpfc_hil.service.daemon\n"
        "import hpfc_hil.service.zenoh_io\n"
        "import hpfc_hil.service.commands\n"
        "import hpfc_hil.loop.lockstep, drivers.arm_io, drivers.bring_up, drivers.direct_bus\n"
        "import hpfc_hil.service.shm_mailbox\n"
        f"loaded = sorted(m for m in {sorted(m for ms in EXTRA_MODULES.values() for m in ms)!r} "
        "if m in sys.modules)\n"
        "print(loaded)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize(
    ("argv", "needed"),
    [
        (["sim"], ("emulator",)),
        (["demo", "--bus"], ("emulator",)),
        (["demo"], ()),
        (["daemon", "--sim"], ("emulator",)),
        (["daemon"], ()),
        (["reproduce"], ("emulator", "plots")),
        (["reproduce", "--cluster", "tcp://127.0.0.1:8786"], ("emulator", "plots", "cluster")),
        (["calibrate", "paper_iv_b"], ("emulator", "plots", "calibrate")),
        (["identify", "--sim"], ("emulator",)),
        (["identify"], ()),
        (["dashboard"], ("dashboard",)),
        (["status"], ()),
    ],
)
def test_each_command_names_the_extras_it_needs(argv, needed):
    assert extras_needed(build_parser().parse_args(argv)) == needed


def test_a_missing_extra_is_named_with_the_install_command(monkeypatch, capsys):
    import importlib.util  # noqa: PLC0415

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "pybullet" else real(n, *a))
    assert main(["reproduce", "--only", "none"]) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert (
        "hpfc reproduce: needs the extra emulator (pybullet is not installed); "
        "accepted: pip install 'hpfc-hil[emulator]' (or [all])"
    ) in err


def test_a_dashboard_install_without_mcap_is_named_not_a_traceback(monkeypatch, capsys):
    """An environment installed before mcap joined the dashboard extra has rerun only."""
    import importlib.util  # noqa: PLC0415

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "mcap" else real(n, *a))
    assert main(["dashboard", "--save", "x.rrd"]) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert (
        "hpfc dashboard: needs the extra dashboard (mcap is not installed); "
        "accepted: pip install 'hpfc-hil[dashboard]' (or [all])"
    ) in err
