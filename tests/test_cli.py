"""The ``hpfc`` command line: the demo and its error handling."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hpfc_hil.cli import EXIT_CONFIG, main
from hpfc_hil.config import default_config_dir


def test_demo_prints_json_figures(capsys):
    rc = main(["demo", "--fx", "2", "--position-seconds", "3", "--force-seconds", "3", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["controller"] == "proposed"
    assert out["mean_force_last_1s_N"] == pytest.approx(2.0, abs=0.01)
    assert out["peak_tau_over_limit"] <= 1.0


def test_demo_over_the_bus(capsys):
    rc = main(["demo", "--bus", "--position-seconds", "3", "--force-seconds", "1", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["x_end_of_position_phase"] == pytest.approx(0.45, abs=1e-3)
    assert out["cycles_with_missing_tpdo"] == 0
    # four TPDOs per cycle, and each of the 4 nodes' heartbeat every 100 cycles
    assert out["frames_received"] == 4 * 4000 + 4 * 40


@pytest.mark.parametrize(
    "args, needle",
    [
        (["demo", "--fx", "-1"], "--fx = '-1'; accepted: a number in (0, 50]"),
        (["demo", "--fx", "nan"], "accepted: a number in (0, 50]"),
        (["demo", "--controller", "pid"], "invalid choice: 'pid'"),
        (["frobnicate"], "invalid choice: 'frobnicate'"),
    ],
)
def test_bad_arguments_exit_2_with_a_clear_message(capsys, args, needle):
    with pytest.raises(SystemExit) as ei:
        main(args)
    assert ei.value.code == 2
    assert needle in capsys.readouterr().err


def test_bad_config_exits_3_naming_the_key(tmp_path: Path, capsys):
    src = default_config_dir()
    (tmp_path / "robot.yaml").write_text((src / "robot.yaml").read_text().replace("0.001", "-0.001", 1))
    (tmp_path / "controller.yaml").write_text((src / "controller.yaml").read_text())
    rc = main(["--config-dir", str(tmp_path), "demo"])
    assert rc == EXIT_CONFIG
    assert "robot.yaml: sample_time = -0.001 is out of range; accepted: a finite number > 0" in (
        capsys.readouterr().err
    )


def test_console_script_is_installed():
    script = Path(sys.executable).parent / "hpfc"
    r = subprocess.run([str(script), "demo", "--help"], capture_output=True, text=True, check=False)
    assert r.returncode == 0 and "nominal plant" in r.stdout
