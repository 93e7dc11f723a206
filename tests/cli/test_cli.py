"""The ``hpfc`` command line: the demo, and bad input to every command: each gives its
documented exit code and one message naming the value and the accepted range, never a
traceback."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hpfc_base.schema import endpoint_problem, field_bounds
from hpfc_hil.cli import build_parser, main
from hpfc_hil.cli.args import TIMEOUT_MAX
from hpfc_hil.config import default_config_dir
from hpfc_hil.config.controller import PfcConfig
from hpfc_hil.errors import (
    EXIT_BUS,
    EXIT_CONFIG,
    EXIT_INTERNAL,
    EXIT_NO_DAEMON,
    EXIT_OK,
    EXIT_TABLE,
    EXIT_USAGE,
    EXIT_ZENOH,
    exit_codes_of,
    exit_table_markdown,
)


def test_demo_prints_json_figures(capsys):
    # the shipped derived approach, about 10 mm/s: the wall 3 cm away is met after about 3.3 s
    rc = main(["demo", "--fx", "2", "--position-seconds", "3", "--force-seconds", "25", "--json"])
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
        (["demo", "--fx", "-1"], "--fx = '-1' is out of range; accepted: a number in (0, 50]"),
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


# --- bad input to the client commands and the daemon: exit codes, messages, no traceback ---

#: every verb that takes --connect and --timeout, with the arguments it needs
CLIENT_VERBS = [
    ["status"],
    ["position"],
    ["stop"],
    ["fault-reset"],
    ["ref", "0.45", "0", "0"],
    ["force", "off"],
    ["tref", "1", "1", "1"],
    ["watch"],
]


def _usage_error(capsys, argv: list[str]) -> str:
    """Run ``hpfc argv`` in-process; it must exit 2 (argparse) without a traceback."""
    with pytest.raises(SystemExit) as ei:
        main(argv)
    err = capsys.readouterr().err
    assert ei.value.code == EXIT_USAGE, err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("verb", CLIENT_VERBS, ids=lambda v: v[0])
@pytest.mark.parametrize(
    "value, problem",
    [
        ("-1", "is out of range"),
        ("0", "is out of range"),
        ("3600.0001", "is out of range"),
        ("nan", "is not finite"),
        ("inf", "is not finite"),
        ("-inf", "is not finite"),
        ("soon", "is not a number"),
    ],
)
def test_bad_timeout_is_a_usage_error_naming_the_range(capsys, verb, value, problem):
    # --timeout=VALUE: argparse reads a lone "-inf" as an option, not as a value
    err = _usage_error(capsys, [*verb, f"--timeout={value}"])
    assert f"--timeout = '{value}' {problem}; accepted: a number in (0, 3600] s" in err


@pytest.mark.parametrize("value", ["3600", "1e-6", "0.5"])
def test_timeout_on_and_inside_the_bounds_is_accepted(value):
    assert build_parser().parse_args(["status", "--timeout", value]).timeout == float(value)
    assert TIMEOUT_MAX == 3600.0


@pytest.mark.parametrize("verb", [*CLIENT_VERBS, ["dashboard", "--save", "x.rrd"]], ids=lambda v: v[0])
@pytest.mark.parametrize(
    "value, problem",
    [
        ("garbage", "is not of the form PROTOCOL/ADDRESS"),
        ("127.0.0.1:7447", "is not of the form PROTOCOL/ADDRESS"),
        ("tcp/127.0.0.1", "has no HOST:PORT address"),
        ("tcp/", "has no HOST:PORT address"),
        ("tcp/127.0.0.1:0", "has a port out of range (0)"),
        ("tcp/127.0.0.1:65536", "has a port out of range (65536)"),
        ("http/127.0.0.1:80", "has an unknown protocol ('http')"),
        ("unixsock-stream/", "has no socket path"),
    ],
)
def test_bad_connect_is_a_usage_error_naming_the_accepted_form(capsys, verb, value, problem):
    err = _usage_error(capsys, [*verb, "--connect", value])
    accepted = "accepted: local (the daemon's Unix socket), or a Zenoh endpoint tcp/HOST:PORT"
    assert f"--connect = '{value}' {problem}; {accepted}" in err
    assert "unixsock-stream/PATH" in err and "PORT 1-65535" in err


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/127.0.0.1:7447",
        "tcp/127.0.0.1:1",
        "tcp/127.0.0.1:65535",
        "tcp/localhost:7447",
        "tcp/[::1]:7447",
        "tls/daemon.example.org:7447",
        "quic/10.0.0.2:7447",
        "udp/10.0.0.2:7447",
        "unixsock-stream/run/hpfc.sock",
        "tcp/127.0.0.1:7447?iface=lo",
    ],
)
def test_good_endpoints_are_accepted(endpoint):
    assert endpoint_problem(endpoint) is None
    assert build_parser().parse_args(["status", "--connect", endpoint]).connect == endpoint
    assert build_parser().parse_args(["dashboard", "--connect", endpoint]).connect == endpoint


def test_tref_range_is_the_configs(capsys):
    b = field_bounds(PfcConfig, "t_ref")
    assert (b.ge, b.le) == (0.01, 60.0)
    assert build_parser().parse_args(["tref", "0.01", "60", "1"]).values == [0.01, 60.0, 1.0]
    for bad, problem in (
        ("0.00999", "is out of range"),
        ("60.0001", "is out of range"),
        ("nan", "is not finite"),
    ):
        err = _usage_error(capsys, ["tref", "1", bad, "1"])
        assert f"T_ref = '{bad}' {problem}; accepted: a number in [0.01, 60] s" in err


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["ref", "0.45", "nan", "0"], "ref value = 'nan' is not finite; accepted: a finite number"),
        (["ref", "--joint", "inf", "0", "0"], "ref value = 'inf' is not finite"),
        (["force", "on", "--fx", "inf"], "--fx = 'inf' is not finite; accepted: a finite number"),
        (
            ["watch", "--seconds", "-1"],
            "--seconds = '-1' is out of range; accepted: a number in (0, 1e+07] s",
        ),
        (["watch", "--seconds", "nan"], "--seconds = 'nan' is not finite"),
    ],
)
def test_other_client_values_are_checked(capsys, argv, needle):
    assert needle in _usage_error(capsys, argv)


def test_a_zenoh_session_that_cannot_open_exits_4(capsys, monkeypatch, tmp_path):
    import zenoh  # noqa: PLC0415

    def refuse(_cfg):
        raise zenoh.ZError("no route at /somewhere/src/lib.rs:12.")

    monkeypatch.setattr(zenoh, "open", refuse)
    endpoint = f"unixsock-stream/{tmp_path / 'rt' / 'zenoh.sock'}"
    assert main(["status", "--connect", endpoint]) == EXIT_NO_DAEMON
    err = capsys.readouterr().err
    assert f"hpfc status: no Zenoh session to reach the daemon at {endpoint} could be opened: no route" in err
    assert "lib.rs" not in err and "Traceback" not in err
    assert main(["dashboard", "--save", "x.rrd", "--connect", endpoint]) == EXIT_NO_DAEMON
    assert "hpfc dashboard: no Zenoh session" in capsys.readouterr().err


def _config_dir(tmp_path: Path, **files: bytes) -> Path:
    """A copy of the shipped config dir with ``files`` (name with ``_`` for ``.``) replaced."""
    shutil.copytree(default_config_dir(), tmp_path / "cfg")
    d = tmp_path / "cfg"
    for name, data in files.items():
        (d / name.replace("_yaml", ".yaml").replace("_json5", ".json5")).write_bytes(data)
    return d


def test_a_client_with_a_bad_zenoh_config_exits_3(tmp_path, capsys, monkeypatch):
    d = _config_dir(tmp_path, zenoh_json5=b'{ mode: "peer" } // caf\xe9\n')
    monkeypatch.setenv("HPFC_CONFIG_DIR", str(d))
    assert main(["status"]) == EXIT_CONFIG
    assert f"{d / 'zenoh.json5'} is not UTF-8 at byte 23 (line 1: 0xe9)" in capsys.readouterr().err
    (d / "zenoh.json5").write_text('{ mode: "peer", ')
    assert main(["status"]) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert "zenoh.json5 is refused by Zenoh (" in err and ".rs:" not in err
    (d / "zenoh.json5").unlink()
    assert main(["status"]) == EXIT_CONFIG
    assert "zenoh.json5 cannot be read (No such file or directory)" in capsys.readouterr().err
    assert main(["dashboard", "--wait", "--save", str(tmp_path / "x.rrd")]) == EXIT_CONFIG
    assert "zenoh.json5 cannot be read" in capsys.readouterr().err


NOT_UTF8 = b"# a comment\n# caf\xe9\n"  # 0xe9 (latin-1) at byte 17, line 2


@pytest.mark.parametrize(
    "name, argv",
    [
        ("robot.yaml", ["demo"]),
        ("controller.yaml", ["demo"]),
        ("bus.yaml", ["reproduce", "--only", "none"]),
        ("bus.yaml", ["sim"]),
        ("service.yaml", ["daemon", "--sim", "--seconds", "1"]),
    ],
)
def test_a_config_file_that_is_not_utf8_exits_3_naming_the_file_and_byte(tmp_path, capsys, name, argv):
    d = _config_dir(tmp_path)
    (d / name).write_bytes(NOT_UTF8)
    assert main(["--config-dir", str(d), *argv]) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert f"hpfc: config error: {d / name} is not UTF-8 at byte 17 (line 2: 0xe9)" in err
    assert "accepted: a readable UTF-8 YAML file" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "make, problem",
    [
        (lambda p: None, "cannot be read (No such file or directory); accepted: a readable UTF-8 YAML file"),
        (lambda p: p.mkdir(), "is a directory; accepted: a readable UTF-8 YAML file"),
        (
            lambda p: p.write_text("drives: [1, 2\n"),
            "is not YAML (expected ',' or ']', but got '<stream end>'",
        ),
        (lambda p: p.write_text("# nothing\n"), "is empty; accepted: a YAML mapping with keys interface"),
    ],
    ids=["missing", "directory", "not-yaml", "empty"],
)
@pytest.mark.parametrize("name", ["robot.yaml", "controller.yaml", "bus.yaml"])
def test_a_config_file_missing_a_directory_or_not_yaml_exits_3(tmp_path, capsys, name, make, problem):
    d = _config_dir(tmp_path)
    (d / name).unlink()
    make(d / name)
    argv = ["reproduce", "--only", "none"]
    assert main(["--config-dir", str(d), *argv]) == EXIT_CONFIG
    err = capsys.readouterr().err
    if name != "bus.yaml":
        problem = problem.split("; accepted: a YAML mapping with keys")[0]
    assert f"hpfc: config error: {d / name} {problem}" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "argv",
    [["sim", "--scenario"], ["reproduce", "--only", "none"]],
    ids=["sim", "reproduce"],
)
def test_a_scenario_file_that_is_not_utf8_exits_3(tmp_path, capsys, argv):
    p = tmp_path / "scenario.yaml"
    p.write_bytes(NOT_UTF8)
    full = [*argv, str(p)] if argv[0] == "sim" else [argv[0], str(p), *argv[1:]]
    assert main(full) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert f"{p} is not UTF-8 at byte 17 (line 2: 0xe9)" in err and "Traceback" not in err
    p.unlink()
    p.mkdir()
    assert main(full) == EXIT_CONFIG
    assert f"{p} is a directory" in capsys.readouterr().err


def test_a_scenario_name_that_is_not_there_lists_the_names(capsys):
    assert main(["reproduce", "iv_z"]) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert "scenario 'iv_z' is not there; accepted: a scenario name in" in err and "iv_b, iv_c, iv_d" in err


def test_a_scenario_given_twice_is_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["reproduce", "iv_c", "iv_b", "iv_c", "--out", str(out)]) == EXIT_USAGE
    assert (
        "hpfc reproduce: scenario 'iv_c' given more than once (by name or by two files of that "
        "name); accepted: each scenario once"
    ) in capsys.readouterr().err
    assert not out.exists()


def test_reproduce_out_must_be_a_directory(tmp_path, capsys):
    (tmp_path / "f").write_text("")
    assert main(["reproduce", "--out", str(tmp_path / "f")]) == EXIT_USAGE
    assert "--out" in capsys.readouterr().err


@pytest.mark.parametrize(("value", "problem"), [("0", "is out of range"), ("two", "is not a whole number")])
def test_reproduce_jobs_names_the_accepted_range(capsys, value, problem):
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "--jobs", value])
    assert e.value.code == EXIT_USAGE
    assert f"--jobs = {value!r} {problem}; accepted: a whole number in [1, 64]" in capsys.readouterr().err


def test_reproduce_in_two_processes_writes_what_one_process_writes(tmp_path, procs):
    """Each run is seeded and has its own plant and bus: the worker processes change
    nothing but the time (the full reproduction took 105 s with 2, 183 s with 1 here).
    As a process of its own, as a user runs it: the workers are forked from a process
    with no other thread (a pytest process may have some)."""
    outs = {}
    for jobs in ("1", "2"):
        out = tmp_path / f"jobs{jobs}"
        argv = ["reproduce", "--short", "iv_c", "--only", "proposed-l1", "drac-l1", "--jobs", jobs]
        p = procs.hpfc(*argv, "--out", str(out))
        assert p.wait(300) == EXIT_OK, p.log()
        assert any(f"2 run(s), {jobs} at a time" in line for line in p.err_lines), p.log()
        outs[jobs] = out
    for name in ("iv_c-proposed-l1.csv", "iv_c-drac-l1.csv", "table.txt"):
        assert (outs["1"] / name).read_bytes() == (outs["2"] / name).read_bytes(), name
    one = json.loads((outs["1"] / "metrics.json").read_text())
    assert list(one) == ["iv_c/proposed-l1", "iv_c/drac-l1"]  # the order of the runs, not of finishing


def test_the_daemons_zenoh_config_must_be_utf8(tmp_path, capsys):
    d = _config_dir(tmp_path, zenoh_json5=b"{ } // \xff\n")
    assert main(["--config-dir", str(d), "daemon", "--sim", "--seconds", "1"]) == EXIT_CONFIG
    assert f"{d / 'zenoh.json5'} is not UTF-8 at byte 7 (line 1: 0xff)" in capsys.readouterr().err


@pytest.mark.parametrize("code", [EXIT_OK, EXIT_CONFIG, EXIT_BUS, EXIT_ZENOH, EXIT_INTERNAL])
def test_the_daemon_returns_run_daemons_code_unchanged(monkeypatch, code):
    import hpfc_hil.service.daemon  # noqa: PLC0415

    monkeypatch.setattr(hpfc_hil.service.daemon, "run_daemon", lambda *a: code)
    assert main(["daemon", "--sim"]) == code


def test_help_lists_every_exit_code(capsys):
    assert (EXIT_BUS, EXIT_ZENOH, EXIT_INTERNAL) == (5, 6, 7)
    with pytest.raises(SystemExit) as ei:
        main(["--help"])
    assert ei.value.code == 0
    out = capsys.readouterr().out
    assert [e.code for e in EXIT_TABLE] == list(range(12))
    for e in EXIT_TABLE:
        assert f"  {e.code.value:<2d}  {e.meaning.split()[0]}" in out
    assert "not UTF-8" in out and "drives disabled and read back" in out


def test_docs_cli_shows_the_exit_table_as_it_is():
    text = (Path(__file__).resolve().parents[2] / "docs" / "cli.md").read_text(encoding="utf-8")
    assert exit_table_markdown() in text, (
        "docs/cli.md's exit-code table differs from hpfc_hil.errors.EXIT_TABLE"
    )


@pytest.mark.parametrize(
    "module, who",
    [("hpfc_hil.service.daemon", "daemon"), ("hpfc_hil.service.service_process", "service process")],
)
def test_the_daemons_and_the_service_process_docstrings_name_their_codes_from_the_table(module, who):
    import importlib  # noqa: PLC0415
    import re  # noqa: PLC0415

    doc = importlib.import_module(module).__doc__
    m = re.search(r"Exit codes \(hpfc_hil\.errors\.EXIT_TABLE\): ([0-9, ]+)\.", doc)
    assert m, f"{module}'s docstring does not list its exit codes"
    assert tuple(int(c) for c in m.group(1).split(", ")) == exit_codes_of(who)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (
            ["status", "--timeout", "-1"],
            "--timeout = '-1' is out of range; accepted: a number in (0, 3600] s",
        ),
        (["watch", "--connect", "garbage"], "--connect = 'garbage' is not of the form PROTOCOL/ADDRESS"),
    ],
)
def test_as_a_process_a_bad_flag_exits_2_without_a_traceback(argv, needle):
    script = Path(sys.executable).parent / "hpfc"
    r = subprocess.run([str(script), *argv], capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == EXIT_USAGE and needle in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "argv, command, payload",
    [
        (["status"], "status", None),
        (["watch"], "status", None),
        (["position"], "position", None),
        (["stop"], "stop", None),
        (["resume"], "resume", None),
        (["fault-reset"], "fault_reset", None),
        (["ref", "0.45", "0", "0.1"], "ref", {"x": 0.45, "y": 0.0, "phi": 0.1}),
        (["ref", "--joint", "0.1", "0.2", "0.3"], "ref_joint", {"q": [0.1, 0.2, 0.3]}),
        (["force", "on", "--fx", "2"], "force_on", {"fx": 2.0}),
        (["force", "off"], "force_off", None),
        (["tref", "1", "0.5", "0.5"], "tref", {"t_ref": [1.0, 0.5, 0.5]}),
    ],
)
def test_each_client_verb_sends_the_command_and_payload_of_its_request(argv, command, payload):
    from hpfc_hil.cli.client import request_of  # noqa: PLC0415

    assert request_of(build_parser().parse_args(argv)) == (command, payload)


def test_the_client_verbs_are_those_of_the_request_table():
    from hpfc_hil.cli.client import CLIENT_VERBS  # noqa: PLC0415
    from hpfc_hil.loop.requests import SPECS  # noqa: PLC0415

    sent = {s.verb.split()[0] for s in SPECS if s.command is not None}
    assert sent | {"status", "watch"} == set(CLIENT_VERBS)
    assert all(s.verb is not None for s in SPECS)
