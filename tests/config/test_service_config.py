"""config/service.yaml and the daemon's command-line overrides: every value range-checked,
errors naming the key, the value and the accepted range."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hpfc_hil.cli import build_parser
from hpfc_hil.cli.daemon import service_config
from hpfc_hil.config import ConfigError, default_config_dir
from hpfc_hil.config.service import ServiceConfig, load_service


def test_the_shipped_file_is_the_documented_default():
    assert load_service(default_config_dir() / "service.yaml") == ServiceConfig()


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "supervisor: {fault_reaction: brake}",
            "supervisor.fault_reaction = 'brake' is not one of the choices; "
            "accepted: one of 'zero_torque', 'quick_stop'",
        ),
        (
            "realtime: {fifo_priority: 120}",
            "realtime.fifo_priority = 120 is out of range; accepted: an integer >= 0 and <= 99",
        ),
        ("realtime: {cpus: [-1]}", "realtime.cpus[0] = -1 is out of range"),
        ("realtime: {read_timeout_us: 2000}", "realtime.read_timeout_us = 2000 is out of range"),
        (
            "supervisor: {max_force_reference: 40.0}",
            "supervisor.max_force_reference = 40.0 would fault the loop "
            "on its own reference; accepted: a force below collision_force (30 N)",
        ),
        (
            "supervisor: {quick_stop_damping: [1, 2]}",
            "supervisor.quick_stop_damping = [1, 2] has the wrong length (2)",
        ),
        (
            "zenoh_listen: ['127.0.0.1:7447']",
            "zenoh_listen[0] = '127.0.0.1:7447' is not of the form PROTOCOL/ADDRESS",
        ),
        ("controler: hpfc", "controler = 'hpfc' is an unknown key"),
    ],
)
def test_bad_values_are_named_with_their_range(tmp_path, text, message):
    p = tmp_path / "service.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_service(p)
    assert message in str(e.value)


def test_flags_override_the_file_and_are_checked_the_same_way(tmp_path):
    p = tmp_path / "service.yaml"
    p.write_text("controller: hpfc\nsupervisor: {overrun_limit: 7}\n")
    args = build_parser().parse_args(["daemon", "--config", str(p), "--fault-reaction", "quick_stop"])
    svc = service_config(args)
    assert svc.controller == "hpfc" and svc.supervisor.overrun_limit == 7
    assert svc.supervisor.fault_reaction == "quick_stop"
    args = build_parser().parse_args(["daemon", "--config", str(p), "--sim"])
    assert service_config(args).supervisor.overrun_limit == 1000  # --sim loosens it
    args = build_parser().parse_args(["daemon", "--config", str(p), "--fifo-priority", "120"])
    with pytest.raises(ConfigError, match=r"realtime.fifo_priority = 120 is out of range"):
        service_config(args)


def _daemon_with(service_file) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hpfc_hil.cli", "daemon", "--config", str(service_file)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_the_daemon_refuses_a_bad_file_with_exit_code_3(tmp_path):
    p = tmp_path / "service.yaml"
    p.write_text("supervisor: {collision_force: -1}\n")
    r = _daemon_with(p)
    assert r.returncode == 3
    want = "supervisor.collision_force = -1 is out of range; accepted: a finite number > 0 and <= 1000"
    assert want in r.stderr


def test_the_daemon_refuses_a_missing_zenoh_config_before_touching_the_bus(tmp_path):
    p = tmp_path / "service.yaml"
    p.write_text("zenoh_config: nowhere.json5\n")
    r = _daemon_with(p)
    assert r.returncode == 3
    assert (
        f"zenoh_config = 'nowhere.json5' is not there; accepted: a Zenoh config file in {tmp_path}"
        in r.stderr
    )


def test_the_daemon_refuses_a_service_file_that_is_not_utf8(tmp_path):
    p = tmp_path / "service.yaml"
    p.write_bytes(b"controller: hpfc\n# gr\xfc\xdfe\n")
    r = _daemon_with(p)
    assert r.returncode == 3 and "Traceback" not in r.stderr
    want = f"config error: {p} is not UTF-8 at byte 21 (line 2: 0xfc); accepted: a readable UTF-8 YAML file"
    assert want in r.stderr


@pytest.mark.parametrize(
    "make, problem",
    [
        (lambda p: p.mkdir(), "is a directory"),
        (lambda p: None, "cannot be read (No such file or directory)"),
        (lambda p: p.write_text("supervisor: {overrun_limit: 5\n"), "is not YAML (expected ',' or '}'"),
    ],
    ids=["directory", "missing", "not-yaml"],
)
def test_the_daemon_refuses_a_service_file_it_cannot_read(tmp_path, make, problem):
    p = tmp_path / "service.yaml"
    make(p)
    r = _daemon_with(p)
    assert r.returncode == 3 and "Traceback" not in r.stderr
    assert f"config error: {p} {problem}" in r.stderr


def test_the_daemon_refuses_a_zenoh_config_that_is_not_utf8(tmp_path):
    (tmp_path / "service.yaml").write_text("zenoh_config: z.json5\n")
    (tmp_path / "z.json5").write_bytes(b'{ mode: "peer" } // \xa9 2024\n')
    r = _daemon_with(tmp_path / "service.yaml")
    assert r.returncode == 3 and "Traceback" not in r.stderr
    assert f"{tmp_path / 'z.json5'} is not UTF-8 at byte 20 (line 1: 0xa9)" in r.stderr
