"""tools/stop_flood_stress.py: its help, its refusal of bad input (one line, exit 2, no
traceback), the py-spy parsing its table relies on, and one tiny run against a real
``hpfc daemon --sim`` on a Unix socket (a few seconds on an idle machine) that leaves no
process behind."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parents[2] / "tools" / "stop_flood_stress.py"
sys.path.insert(0, str(TOOL.parent))
import stop_flood_stress as sfs  # noqa: E402


def _run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=timeout, check=False
    )


def test_help_says_what_it_does():
    r = _run("--help", timeout=60)
    assert r.returncode == 0, r.stderr
    assert "stop" in r.stdout and "--busy" in r.stdout and "py-spy" in r.stdout


@pytest.mark.parametrize(
    "args",
    [
        ["--runs", "x"],
        ["--runs", "0"],
        ["--busy", "-1"],
        ["--late", "5", "--stall", "1"],
        ["--requests", "10", "--stop-after", "11"],
        ["--source", "/nonexistent"],
    ],
)
def test_bad_input_is_one_message_and_exit_2(args):
    r = _run(*args, timeout=60)
    assert r.returncode == 2, r
    assert "Traceback" not in r.stderr and "error:" in r.stderr, r.stderr


PYSPY = """Process 1: python -m hpfc_hil.service.service_process
Python v3.11.7

Thread 10 (idle): "MainThread"
    Condition.wait (threading.py:331)
Thread 11 (idle): "Thread-1 (pyo3-closure)"
    Thread.run (threading.py:982)
Thread 12 (idle): "commands"
    0x7fd03e4a3f16 (libc.so.6)
    CommandServer._reply (hpfc_hil/service/zenoh_io.py:163)
        Arguments:
            query: <builtins.Query at 0x1>
    CommandServer._work_loop (hpfc_hil/service/zenoh_io.py:119)
"""


def test_top_frames_takes_each_threads_innermost_python_frame():
    top = sfs.top_frames(PYSPY)
    assert top["commands"] == "CommandServer._reply zenoh_io.py:163 (idle)"
    assert top["MainThread"].startswith("Condition.wait threading.py:331")
    assert "Thread-1 (pyo3-closure)" in top


def test_threads_of_this_process_are_listed():
    text = sfs._threads(os.getpid())
    assert f"pid {os.getpid()}: threads" in text and len(text.splitlines()) >= 2


def test_table_without_runs_says_so():
    assert "no run made" in sfs.table([])


def test_one_tiny_run_leaves_nothing_behind(tmp_path):
    out = tmp_path / "out"
    r = _run(
        "--runs", "1", "--busy", "1", "--requests", "60", "--clients", "2",
        "--run-timeout", "90", "--seconds", "100", "--out", str(out),
        timeout=150,
    )  # fmt: skip
    assert "Traceback" not in r.stdout + r.stderr, r.stdout + r.stderr
    data = json.loads((out / "results.json").read_text())
    (run,) = data["runs"]
    if run["status"] == "no start":  # a machine too loaded to start PyBullet in time
        pytest.skip(f"the daemon did not start: {run['errors']}")
    assert r.returncode in (0, 1), r.stdout + r.stderr
    assert run["requests"] == 60 and run["replies"] + run["no_reply"] == 60, run
    assert run["stop_ok"] is True, run
    assert run["daemon_rc"] == 0, run
    assert (out / "run001-daemon.log").is_file()
    for pid in [run["loop_pid"], run["service_pid"], *data["busy_pids"]]:
        assert _gone(pid), f"pid {pid} still alive"


def _gone(pid: int) -> bool:
    """No such process, or a zombie (an orphan that this host's PID 1 does not reap)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat[stat.rfind(")") + 2 :].split()[0] in ("Z", "X")
