"""Every verb meets the errors a user causes with one message and its documented exit
code, never a traceback: a missing interface, an empty bus, a refused device, an output
that cannot be written, a bad flag, a bad config dir. Each case runs ``hpfc`` as a process
of its own (tests/processes.py: its group is killed at the end, passed or failed)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from eds_edit import eds_with, eds_without

from hpfc_base.paths import default_config_dir
from hpfc_hil import errors

#: (argv, exit code, a phrase the message must hold)
CASES = {
    "daemon, no such CAN interface": (
        ["daemon", "--interface", "socketcan", "--channel", "nosuch0", "--seconds", "1"],
        errors.EXIT_BUS,
        "cannot open the bus (socketcan nosuch0)",
    ),
    "daemon, nobody on the bus": (
        ["daemon", "--channel", "hpfc-nobody", "--seconds", "1"],
        errors.EXIT_BUS,
        "node 1: object 0x1000:00: no SDO response",
    ),
    "sim, no such CAN interface": (
        ["sim", "--interface", "socketcan", "--channel", "nosuch0"],
        errors.EXIT_BUS,
        "cannot open the bus (socketcan nosuch0)",
    ),
    "bus scan, no such CAN interface": (
        ["bus", "scan", "--interface", "socketcan", "--channel", "nosuch0"],
        errors.EXIT_BUS,
        "cannot open the bus (socketcan nosuch0)",
    ),
    "bus scan, an empty bus": (
        ["bus", "scan", "--timeout", "0.3"],
        errors.EXIT_BUS,
        "no node answered within 0.3 s",
    ),
    "bus info, no such CAN interface": (
        ["bus", "info", "1", "--interface", "socketcan", "--channel", "nosuch0"],
        errors.EXIT_BUS,
        "cannot open the bus (socketcan nosuch0)",
    ),
    "bus dbc, an output that cannot be written": (
        ["bus", "dbc", "-o", "/proc/no/such.dbc"],
        errors.EXIT_CONFIG,
        "cannot write /proc/no/such.dbc",
    ),
    "config schema, an output that cannot be written": (
        ["config", "schema", "--out", "/proc/no/such"],
        errors.EXIT_CONFIG,
        "/proc/no/such",
    ),
    "demo, an out-of-range flag": (
        ["demo", "--fx", "100"],
        errors.EXIT_USAGE,
        "accepted: a number in (0, 50]",
    ),
    "demo, an unknown flag": (["demo", "--bogus"], errors.EXIT_USAGE, "unrecognized arguments: --bogus"),
    "reproduce, no such scenario": (["reproduce", "nosuch"], errors.EXIT_CONFIG, "nosuch"),
    "a config dir that is not there": (
        ["demo", "--config-dir", "/nonexistent/config"],
        errors.EXIT_CONFIG,
        "/nonexistent/config",
    ),
    "status, no daemon": (  # on the default channel: the socket in the test's runtime directory
        ["status", "--timeout", "0.5"],
        errors.EXIT_NO_DAEMON,
        "no daemon",
    ),
    "dashboard live, an .rrd that cannot be written": (
        ["dashboard", "--save", "/etc/hostname/x.rrd"],
        errors.EXIT_CONFIG,
        "--save /etc/hostname/x.rrd: cannot write it (/etc/hostname is not a directory)",
    ),
    "dashboard, a port out of range": (
        ["dashboard", "--serve-web", "--web-port", "0"],
        errors.EXIT_USAGE,
        "--web-port = 0; accepted: 1-65535",
    ),
}


def _env(tmp_path: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("HPFC_")}
    env["HPFC_RUNTIME_DIR"] = str(tmp_path / "run")
    return env


def _run(procs, tmp_path: Path, argv: list[str], timeout: float = 120.0) -> tuple[int, str]:
    p = procs.hpfc(*argv, env=_env(tmp_path), cwd=tmp_path)
    rc = p.wait(timeout)
    return rc, p.stderr_text


@pytest.mark.parametrize("case", list(CASES))
def test_an_expected_error_is_one_message_and_its_exit_code(case, procs, tmp_path):
    argv, code, phrase = CASES[case]
    rc, err = _run(procs, tmp_path, argv)
    assert "Traceback" not in err, err
    assert rc == code, f"exit {rc}, expected {code}:\n{err}"
    assert phrase in err, err


def test_a_drive_without_cst_is_refused_by_the_daemon_naming_node_and_object(procs, tmp_path):
    """A config dir whose drive EDS lacks CST in 0x6502: `hpfc daemon --sim` builds its
    emulated drives from that EDS, bring-up refuses node 1 by its object, exit 5, and no
    drive was enabled (bring-up checks every drive before it enables any)."""
    conf = tmp_path / "config"
    shutil.copytree(default_config_dir(), conf)
    eds = conf / "eds" / "hds_servo_144.eds"
    eds.write_text(
        eds_with(eds, {("6502", "DefaultValue"): "0x00000080"})
    )  # cyclic synchronous position only
    rc, err = _run(procs, tmp_path, ["daemon", "--sim", "--config-dir", str(conf), "--seconds", "5"])
    assert "Traceback" not in err, err
    assert rc == errors.EXIT_BUS, err
    assert "node 1: supported drive modes 0x6502: 0x00000080 has no bit 9" in err
    assert (
        "drive states at shutdown: 1: switch on disabled, 2: switch on disabled, 3: switch on disabled" in err
    )


@pytest.mark.parametrize(
    "verb", [["sim"], ["daemon", "--sim", "--seconds", "5"]], ids=["sim", "daemon --sim"]
)
def test_an_eds_the_emulator_cannot_serve_is_a_config_error(verb, procs, tmp_path):
    """A drive EDS without 0x6077 (torque actual, which the emulated drive's TPDO carries):
    exit 3 naming the file and the object, no traceback, no bus left open."""
    conf = tmp_path / "config"
    shutil.copytree(default_config_dir(), conf)
    eds = conf / "eds" / "hds_servo_144.eds"
    eds.write_text(eds_without(eds.read_text(), 0x6077))
    rc, err = _run(procs, tmp_path, [*verb, "--config-dir", str(conf)])
    assert "Traceback" not in err and "not properly shut down" not in err, err
    assert rc == errors.EXIT_CONFIG, err
    assert "hds_servo_144.eds" in err and "lacks 0x6077:00" in err


def test_an_mcap_that_cannot_be_written_is_a_config_error(procs, tmp_path):
    """`hpfc dashboard --from RUN.bin --mcap X` where X's directory cannot be made."""
    from hpfc_hil.service.telemetry import TelemetrySample, encode  # noqa: PLC0415

    zero = (0.0, 0.0, 0.0)
    sample = TelemetrySample(
        1, 0.001, "idle", (False,) * 3, zero, zero, zero, zero, zero, zero, 0.0, 0.0, zero, 0.0, 0.0
    )
    raw = tmp_path / "run.bin"
    raw.write_bytes(encode(sample) * 3)
    rc, err = _run(procs, tmp_path, ["dashboard", "--from", str(raw), "--mcap", "/proc/no/x.mcap"])
    assert "Traceback" not in err, err
    assert rc == errors.EXIT_CONFIG, err
    # root passes the check before the write (it may write /proc's entries), so the write
    # itself fails; a user is stopped by the check: either is one line and exit 3
    assert (
        "hpfc dashboard: cannot write /proc/no/x.mcap: No such file or directory" in err
        if os.geteuid() == 0
        else "hpfc dashboard: --mcap /proc/no/x.mcap: cannot write it (/proc is not writable)" in err
    ), err
    rc, err = _run(
        procs, tmp_path, ["dashboard", "--from", str(raw), "--mcap", str(tmp_path / "new" / "x.mcap")]
    )
    assert rc == errors.EXIT_OK and (tmp_path / "new" / "x.mcap").stat().st_size > 0, err


def test_demo_bus_on_a_config_dir_without_bus_yaml_is_a_config_error(procs, tmp_path):
    """An older config dir (robot.yaml and controller.yaml, no bus.yaml): exit 3 naming it."""
    conf = tmp_path / "config"
    shutil.copytree(default_config_dir(), conf)
    (conf / "bus.yaml").unlink()
    rc, err = _run(procs, tmp_path, ["demo", "--bus", "--force-seconds", "0.5", "--config-dir", str(conf)])
    assert "Traceback" not in err, err
    assert rc == errors.EXIT_CONFIG, err
    assert "bus.yaml" in err and "config error" in err


def test_a_bad_progress_setting_is_a_warning(procs, tmp_path):
    env = {**_env(tmp_path), "HPFC_PROGRESS": "loud"}
    p = procs.hpfc("demo", "--force-seconds", "0.5", env=env, cwd=tmp_path)
    rc = p.wait(120)
    assert rc == errors.EXIT_OK and "Traceback" not in p.stderr_text
    assert "HPFC_PROGRESS = 'loud'; accepted: auto, bar, lines, off" in p.stderr_text
