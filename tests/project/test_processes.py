"""tests/processes.py itself: process groups killed whole, bounded waits, and a run that
leaves a process behind fails."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import processes
import pytest
from processes import group_alive, spawn, wait_until

TESTS = Path(__file__).resolve().parents[1]


def _gone(pgid: int) -> bool:
    """Nothing of the group is left, zombies aside (this host's PID 1 may not reap
    orphans: a killed grandchild can stay a zombie in the group)."""
    return not group_alive(pgid)


def test_cleanup_kills_the_group_and_reaps_it():
    p = spawn(["sleep", "30"])
    assert p.running() and os.getpgid(p.pid) == p.pid  # a group of its own
    assert processes.cleanup([p]) == [p]
    assert p.popen.returncode == -signal.SIGKILL
    with pytest.raises(ProcessLookupError):  # the leader was the whole group, and is reaped
        os.killpg(p.pgid, 0)
    assert processes.cleanup([p]) == []  # nothing left to do
    assert p not in processes.alive()


def test_a_child_of_the_child_dies_with_the_group():
    p = spawn(["sh", "-c", "sleep 30 & echo child $!; wait"])
    assert p.wait_for_line("child ", 30), p.log()
    child = int(p.stdout_text.split()[1])
    assert os.getpgid(child) == p.pgid
    p.kill_group()
    assert _gone(p.pgid)
    state = Path(f"/proc/{child}/stat")
    assert not state.exists() or state.read_text().rsplit(")", 1)[1].split()[0] == "Z"  # dead


def test_waits_are_bounded_and_say_what_they_waited_for():
    p = spawn(
        [sys.executable, "-c", "import sys, time; print('up', file=sys.stderr, flush=True); time.sleep(30)"]
    )
    try:
        assert p.wait_for_line("up", 30) and "up" in p.stderr_text
        assert not p.wait_for_line("never", 0.2)
        with pytest.raises(AssertionError, match=r"did not exit within 0\.2 s"):
            p.wait(0.2)
        with pytest.raises(AssertionError, match=r"timed out after 0\.2 s waiting for the moon"):
            wait_until(lambda: 0, 0.2, what="the moon")
        assert wait_until(lambda: "x", 0.2) == "x"
        p.signal(signal.SIGTERM)
        assert p.wait(30) == -signal.SIGTERM
    finally:
        p.kill_group()
    q = spawn([sys.executable, "-c", "print('bye')"])
    assert q.wait(30) == 0 and q.out_lines == ["bye\n"]
    assert not q.wait_for_line("never", 30)  # at once: it has exited, its output is all read


def test_the_procs_fixture_kills_what_the_test_left(procs):
    p = procs.spawn(["sh", "-c", "sleep 30 & wait"])
    assert p.running()
    procs.close()  # what the fixture's teardown does
    assert _gone(p.pgid) and p.popen.returncode == -signal.SIGKILL


def _run_inner(tmp_path: Path, body: str) -> subprocess.CompletedProcess:
    """pytest on one test file, with this suite's conftest.py as a plugin."""
    (tmp_path / "test_inner.py").write_text(textwrap.dedent(body))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-p",
            "conftest",
            "-p",
            "no:cacheprovider",
            "-s",
            "-q",
            "test_inner.py",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def _pgid(out: str) -> int:
    return int(out.split("PGID ", 1)[1].split(maxsplit=1)[0])


def test_a_run_that_leaves_a_process_alive_fails_and_the_process_is_killed(tmp_path):
    r = _run_inner(
        tmp_path,
        """
        from processes import spawn

        def test_leaks_a_process():
            p = spawn(["sh", "-c", "sleep 60 & wait"])
            print("PGID", p.pgid)
        """,
    )
    pgid = _pgid(r.stdout)
    try:
        assert r.returncode == pytest.ExitCode.TESTS_FAILED, r.stdout + r.stderr
        assert "1 passed" in r.stdout  # the test passed; the run did not
        assert "still alive after the last test" in r.stdout and f"pid {pgid} " in r.stdout, r.stdout
        assert "sleep 60 & wait" in r.stdout
        assert _gone(pgid)
    finally:
        if group_alive(pgid):
            os.killpg(pgid, signal.SIGKILL)


def test_a_run_whose_tests_use_the_fixture_leaves_nothing_and_passes(tmp_path):
    r = _run_inner(
        tmp_path,
        """
        def test_starts_and_leaves_it_to_the_fixture(procs):
            p = procs.spawn(["sh", "-c", "sleep 60 & wait"])
            print("PGID", p.pgid)
        """,
    )
    pgid = _pgid(r.stdout)
    try:
        assert r.returncode == pytest.ExitCode.OK, r.stdout + r.stderr
        assert _gone(pgid)
    finally:
        if group_alive(pgid):
            os.killpg(pgid, signal.SIGKILL)


def test_the_fixture_kills_what_a_failed_test_started(tmp_path):
    r = _run_inner(
        tmp_path,
        """
        def test_starts_and_fails(procs):
            p = procs.spawn(["sh", "-c", "sleep 60 & wait"])
            print("PGID", p.pgid)
            assert False, "failing on purpose"
        """,
    )
    pgid = _pgid(r.stdout)
    try:
        assert r.returncode == pytest.ExitCode.TESTS_FAILED and "1 failed" in r.stdout, r.stdout + r.stderr
        assert "failing on purpose" in r.stdout
        assert "still alive after the last test" not in r.stdout  # the teardown killed it
        assert _gone(pgid)
    finally:
        if group_alive(pgid):
            os.killpg(pgid, signal.SIGKILL)
