"""What a new user meets at the command line: help that names every argument, global flags
after the verb, --version, a closed pipe, counts printed as counts, saturation marks only
where a torque is at its limit, and messages that list what is accepted."""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys

import pytest
from bus_helpers import buses, supervised_lockstep

from hpfc_hil import errors
from hpfc_hil.cli import build_parser, main
from hpfc_hil.cli import demo as cli_demo
from hpfc_hil.loop.supervisor import Mode, Request, Supervisor
from hpfc_hil.paper import q0_reference
from hpfc_hil.service.telemetry import SAMPLE, TelemetryQueue, decode


def _help(capsys, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(argv)
    assert e.value.code == 0
    return capsys.readouterr().out


def test_global_flags_are_accepted_before_and_after_the_verb(tmp_path):
    before = build_parser().parse_args(["--config-dir", str(tmp_path), "-v", "demo"])
    after = build_parser().parse_args(["demo", "--config-dir", str(tmp_path), "-v"])
    neither = build_parser().parse_args(["demo"])
    assert before.config_dir == after.config_dir == tmp_path
    assert before.verbose and after.verbose
    assert neither.config_dir is None and not neither.verbose
    # a flag given before the verb is not reset by the verb's parser
    assert build_parser().parse_args(["-v", "status"]).verbose


def test_every_option_and_positional_has_help(capsys):
    parser = build_parser()

    def walk(p: argparse.ArgumentParser, name: str) -> set[str]:
        seen = {name}
        for action in p._actions:
            assert action.help, (
                f"{name}: {action.option_strings or action.metavar or action.dest} has no help"
            )
            if isinstance(action, argparse._SubParsersAction):
                for verb, sub in action.choices.items():
                    seen |= walk(sub, f"{name} {verb}")
        return seen

    seen = walk(parser, "hpfc")
    assert {"hpfc demo", "hpfc daemon", "hpfc bus scan", "hpfc bus dbc", "hpfc config schema"} <= seen
    assert parser.description and not parser.description.startswith("The ``hpfc``")


def test_positionals_are_named_in_the_usage(capsys):
    ref = _help(capsys, ["ref", "--help"])
    assert "X|Q1 Y|Q2 PHI|Q3" in ref and "V V V" not in ref
    tref = _help(capsys, ["tref", "--help"])
    assert "T1 T2 T3" in tref and "T T T" not in tref
    assert build_parser().parse_args(["ref", "0.45", "-0.01", "0"]).values == [0.45, -0.01, 0.0]


def test_version(capsys):
    out = _help(capsys, ["--version"])
    assert out.startswith("hpfc-hil ")


@pytest.mark.parametrize(
    "argv",
    [["demo", "--json", "--force-seconds", "1"], ["bus", "dbc"]],
    ids=["demo --json", "bus dbc"],
)
def test_a_closed_stdout_ends_the_command_quietly(argv):
    """`hpfc demo --json | head -c0`: the reader is gone before the output is written.
    Buffered stdout, as in a terminal's pipe (no PYTHONUNBUFFERED): the output is flushed
    inside the command, where the closed pipe is met, not at the interpreter's exit."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    p = subprocess.Popen(
        [sys.executable, "-m", "hpfc_hil.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
        env=env,
    )
    try:
        p.stdout.close()  # type: ignore[union-attr]
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)
    assert p.returncode == 0, err.decode()
    assert b"Traceback" not in err and b"BrokenPipe" not in err and b"Exception ignored" not in err


def test_demo_bus_takes_the_bus_config_of_config_dir(tmp_path, capsys):
    """`hpfc demo --bus --config-dir DIR` runs the bus of DIR/bus.yaml: the third drive
    renumbered 5 there sends its TPDO1 at 0x185, not at 0x183."""
    import shutil  # noqa: PLC0415

    from hpfc_base.paths import default_config_dir  # noqa: PLC0415

    conf = tmp_path / "config"
    shutil.copytree(default_config_dir(), conf)
    text = (conf / "bus.yaml").read_text()
    assert "  - node_id: 3\n" in text
    (conf / "bus.yaml").write_text(text.replace("  - node_id: 3\n", "  - node_id: 5\n"))
    log = tmp_path / "run.log"
    argv = ["demo", "--bus", "--json", "--no-progress", "--force-seconds", "0.5", "--record", str(log)]
    assert main([*argv, "--config-dir", str(conf)]) == errors.EXIT_OK
    figures = json.loads(capsys.readouterr().out)
    assert figures["frames_received"] > 0 and figures["cycles_with_missing_tpdo"] == 0
    assert isinstance(figures["frames_sent"], int)
    ids = {line.split()[2].split("#")[0] for line in log.read_text().splitlines()}
    assert "185" in ids and "183" not in ids  # drive 3 renumbered 5: its TPDO1 at 0x180 + 5


def test_counts_print_as_whole_numbers():
    assert cli_demo.figure_text("frames_received", 32320.0).strip() == "32320"
    assert cli_demo.figure_text("cycles_with_missing_tpdo", 0.0).strip() == "0"
    assert cli_demo.figure_text("time_to_contact_ms", 15820.0).strip() == "15820.0000"


def test_only_lists_the_run_labels(capsys):
    assert main(["reproduce", "iv_b", "--only", "foo"]) == errors.EXIT_USAGE
    err = capsys.readouterr().err
    assert "--only foo" in err and "accepted: adaptive-2N, adaptive-5N, drac-2N, drac-5N, hpfc-2N" in err


def test_a_non_finite_value_is_named(robot):
    sup = Supervisor(robot, q0_reference(robot, "down"))
    v = sup.submit(Request("force_on", (math.inf,)))
    assert v.error == "force_on: fx = inf is not finite; accepted: finite numbers"
    v = sup.submit(Request("workspace", (0.4, math.nan, 0.0)))
    assert v.error == "workspace: y = nan is not finite; accepted: finite numbers"


def test_no_saturation_is_reported_while_the_torque_is_off(robot, ctrl_cfg):
    """Telemetry marks a joint at its limit only in the modes whose torque is the
    controller's; a big joint move saturates (so the mark can show), a stop cuts it."""
    with buses(2) as (mbus, ebus):
        loop, sup, _ = supervised_lockstep(
            robot, ctrl_cfg, mbus, ebus, telemetry=TelemetryQueue(capacity=5000)
        )
        q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
        assert sup.submit(Request("joint", (q0[0] + 1.0, q0[1] - 1.0, q0[2]))).ok
        loop.run(600)
        assert sup.submit(Request("stop")).ok
        loop.run(300)
        samples: list[bytes] = []
        loop.telemetry.drain(samples.append, limit=10_000)
    decoded = [decode(b) for b in samples]
    assert len(samples[0]) == SAMPLE.size and len(decoded) == 900
    moving = [s for s in decoded if s.mode == Mode.POSITION.value]
    stopped = [s for s in decoded if s.mode == Mode.STOPPED.value]
    assert any(any(s.saturated) for s in moving), "the move never saturated: the test cannot fail"
    assert stopped and not any(any(s.saturated) for s in stopped)
    assert all(t == 0.0 for s in stopped for t in s.tau)
