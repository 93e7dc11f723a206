"""Shared memory that only its owner removes (hpfc_hil/service/ownership.py), even
from a daemon in another PID namespace.

* The owner lock: :func:`segment_prefix` leaves ``<prefix>.lock`` in place, held by the
  caller (another process cannot take it), and no temporary file behind; ``release``
  removes it.
* :func:`remove_stale_segments` removes a group of segments (and its lock file) only once
  it can take the group's owner lock itself, so not while the owner lives — also when it
  runs in another PID namespace (``unshare -p -f --mount-proc``), where the owner's pid
  cannot be seen — and does once the owner is SIGKILLed; segments without a lock file
  (an older layout) and other files are left alone.
* Real daemons: one in another PID namespace leaves a live daemon's segments alone (that
  daemon's service process can still be started again on them); the segments of a
  SIGKILLed daemon are removed by the next one.

Every process is killed with its group when the test ends (the ``procs`` fixture); every
wait is bounded; verdicts are on files, log lines and states."""

from __future__ import annotations

import fcntl
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh
from command_channel import runtime_dir_env
from processes import wait_until

from hpfc_hil.service.ownership import SHM_DIR, remove_stale_segments, segment_prefix
from hpfc_hil.service.zenoh_io import NoDaemonError, command, session_config

START = 90  #: seconds a daemon may take to load PyBullet and bring the bus up on a loaded machine
KINDS = ("telemetry", "status", "req", "verdict", "control")

#: a process that takes a segment prefix in ``argv[1]``, makes its five segment files and
#: holds the owner lock until it is killed
OWNER = """
import sys, time
from pathlib import Path
from hpfc_hil.service.ownership import segment_prefix
d = Path(sys.argv[1])
prefix, lock = segment_prefix(d)
for kind in ("telemetry", "status", "req", "verdict", "control"):
    (d / f"{prefix}-{kind}").write_bytes(b"")
print("owner", prefix, flush=True)
time.sleep(600)
"""

#: remove_stale_segments(argv[1]) in this process; prints whether kill(argv[2], 0) sees
#: the owner's pid here and what was removed
SWEEP = """
import os, sys
from pathlib import Path
from hpfc_hil.service.ownership import remove_stale_segments
try:
    os.kill(int(sys.argv[2]), 0)
    seen = "visible"
except ProcessLookupError:
    seen = "invisible"
print(seen, sorted(remove_stale_segments(Path(sys.argv[1]))), flush=True)
"""


def _owner(procs, directory: Path):
    p = procs.spawn([sys.executable, "-c", OWNER, str(directory)], cwd=Path.cwd())
    assert p.wait_for_line("owner ", 60), p.log()
    prefix = next(line.split()[1] for line in p.out_lines if line.startswith("owner "))
    return p, prefix


def _files(directory: Path, prefix: str) -> list[str]:
    return sorted(n for n in os.listdir(directory) if n.startswith(prefix + "-") or n == f"{prefix}.lock")


def _in_pid_namespace(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["unshare", "-p", "-f", "--mount-proc", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


@pytest.fixture(scope="module")
def pid_namespaces() -> None:
    probe = _in_pid_namespace("true")
    if probe.returncode != 0:
        pytest.skip(f"unshare -p -f --mount-proc failed (not root?): {probe.stderr.strip()}")


def test_the_owner_lock_is_in_place_held_and_removed_on_release(tmp_path):
    prefix, lock = segment_prefix(tmp_path)
    assert prefix.startswith(f"hpfc-{os.getpid()}-")
    assert os.listdir(tmp_path) == [f"{prefix}.lock"]  # no temporary name left
    assert (lock.path.stat().st_mode & 0o777) == 0o644  # others may open it to test it
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            "import fcntl, os, sys\nfd = os.open(sys.argv[1], os.O_RDONLY)\n"
            "try:\n    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)\n    print('free')\n"
            "except BlockingIOError:\n    print('held')\n",
            str(lock.path),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert r.stdout.strip() == "held"
    other, other_lock = segment_prefix(tmp_path)  # a second one never gets the same prefix
    assert other != prefix
    lock.release()
    other_lock.release()
    assert os.listdir(tmp_path) == []


def test_a_live_owners_segments_stay_and_a_killed_owners_go(procs, tmp_path):
    owner, prefix = _owner(procs, tmp_path)
    theirs = _files(tmp_path, prefix)
    assert theirs == sorted([f"{prefix}.lock"] + [f"{prefix}-{k}" for k in KINDS])
    # an older layout's segments (no lock file), a dead pid's among them, and other files
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait(timeout=30)
    old = [tmp_path / f"hpfc-{dead.pid}-12-{k}" for k in KINDS]
    other = [tmp_path / "x", tmp_path / f"hpfc-{dead.pid}-12-x", tmp_path / "hpfc-1-2.lockx"]
    for p in old + other:
        p.write_bytes(b"")
    assert remove_stale_segments(tmp_path) == []
    assert _files(tmp_path, prefix) == theirs
    owner.kill_group()  # SIGKILL: the owner removes nothing, the kernel drops its lock
    assert _files(tmp_path, prefix) == theirs
    assert sorted(remove_stale_segments(tmp_path)) == theirs
    assert _files(tmp_path, prefix) == []
    assert all(p.exists() for p in old + other)  # never judged by a pid


def test_a_sweep_in_another_pid_namespace_leaves_a_live_owners_segments(procs, tmp_path, pid_namespaces):
    owner, prefix = _owner(procs, tmp_path)
    theirs = _files(tmp_path, prefix)
    r = _in_pid_namespace(sys.executable, "-c", SWEEP, str(tmp_path), str(owner.pid))
    assert r.returncode == 0, r.stderr
    # the owner's pid is not to be seen there (kill(pid, 0) would call it dead)
    assert r.stdout.split()[0] == "invisible" and "[]" in r.stdout, r.stdout
    assert _files(tmp_path, prefix) == theirs
    owner.kill_group()
    r = _in_pid_namespace(sys.executable, "-c", SWEEP, str(tmp_path), str(owner.pid))
    assert r.returncode == 0, r.stderr
    assert _files(tmp_path, prefix) == []
    assert all(name in r.stdout for name in theirs), r.stdout


def test_a_leftover_temporary_lock_file_is_removed_when_unlocked_and_old(tmp_path):
    stale = tmp_path / ".hpfc-owner-abc123.tmp"
    stale.write_bytes(b"")
    os.utime(stale, (1.0, 1.0))  # made long ago by a daemon killed while it made its lock
    fresh = tmp_path / ".hpfc-owner-def456.tmp"
    fresh.write_bytes(b"")  # being made right now (by the look of it)
    held = tmp_path / ".hpfc-owner-ghi789.tmp"
    held.write_bytes(b"")
    os.utime(held, (1.0, 1.0))
    fd = os.open(held, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        assert remove_stale_segments(tmp_path) == [stale.name]
    finally:
        os.close(fd)
    assert fresh.exists() and held.exists() and not stale.exists()


# --- real daemons -------------------------------------------------------------------------


def _status(client) -> dict | None:
    try:
        return command(client, "status", timeout=2.0)
    except NoDaemonError:
        return None


def _daemon_files(pid: int) -> list[str]:
    """The segments and owner lock of the daemon whose loop's process is ``pid``."""
    return sorted(n for n in os.listdir(SHM_DIR) if n.startswith(f"hpfc-{pid}-"))


def _start(procs, cwd: Path, runtime: Path, *prefix: str, args: tuple[str, ...] = ()):
    return procs.spawn(
        [*prefix, sys.executable, "-m", "hpfc_hil.cli", "daemon", "--sim", *args],
        cwd=cwd,
        env=runtime_dir_env(runtime),
    )


def _wait_idle(client, d) -> dict:
    return wait_until(  # type: ignore[return-value]
        lambda: (s := _status(client)) is not None and s["mode"] == "idle" and s,
        START,
        interval=0.3,
        what=f"the daemon in idle\n{d.log(tail=30)}",
    )


def test_a_daemon_in_another_pid_namespace_leaves_a_live_daemons_segments(
    procs, tmp_path, runtime_dirs, pid_namespaces
):
    run_a = runtime_dirs("a")
    a = _start(procs, Path.cwd(), run_a)
    client = zenoh.open(session_config(connect=[f"unixsock-stream/{run_a}/zenoh.sock"]))
    try:
        before = _wait_idle(client, a)
        mine = _daemon_files(a.pid)
        assert len(mine) == 6 and sum(n.endswith(".lock") for n in mine) == 1, mine
        b = _start(
            procs,
            Path.cwd(),
            runtime_dirs("b"),
            "unshare",
            "-p",
            "-f",
            "--mount-proc",
            args=("--seconds", "1"),
        )
        assert b.wait(START) == 0, b.log(tail=30)
        assert "daemon ready" in b.stderr_text, b.log(tail=30)  # it got as far as its own loop
        assert _daemon_files(a.pid) == mine
        # A's service process can still be started again: it attaches to the same segments
        old_service = before["service"]["pid"]
        os.kill(old_service, signal.SIGKILL)
        after = wait_until(
            lambda: (s := _status(client)) is not None and s["service"]["pid"] != old_service and s,
            60,
            interval=0.3,
            what=f"a new service process of daemon A to answer\n{a.log(tail=20)}",
        )
        assert after["loop_pid"] == a.pid and after["cycles"] > before["cycles"]
        assert after["mode"] == "idle" and after["fault"] == "", after
    finally:
        client.close()


def test_the_segments_of_a_sigkilled_daemon_are_removed_by_the_next_one(procs, tmp_path, runtime_dirs):
    run_a = runtime_dirs("a")
    a = _start(procs, Path.cwd(), run_a)
    client = zenoh.open(session_config(connect=[f"unixsock-stream/{run_a}/zenoh.sock"]))
    try:
        _wait_idle(client, a)
    finally:
        client.close()
    left = _daemon_files(a.pid)
    assert len(left) == 6, left
    a.kill_group()  # the loop's process, its service process and its resource tracker
    assert _daemon_files(a.pid) == left  # nobody removed them
    b = _start(procs, Path.cwd(), runtime_dirs("b"), args=("--seconds", "1"))
    assert b.wait(START) == 0, b.log(tail=30)
    assert _daemon_files(a.pid) == []
    prefix = left[0].rsplit("-", 1)[0].removesuffix(".lock")
    # A's five, and those of any other daemon that ended without cleaning up on this machine
    removed = re.search(r"removed (\d+) shared-memory segments of ended daemons", b.stderr_text)
    assert removed and int(removed.group(1)) >= 5, b.log(tail=30)
    assert prefix in b.stderr_text, b.log(tail=30)
