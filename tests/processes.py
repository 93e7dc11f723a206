"""Processes the tests start, each in a process group of its own, and nothing left behind.

* :func:`spawn` / :func:`hpfc` start a :class:`Proc` (``start_new_session=True``), its
  stdout and stderr drained by threads into lists of lines, and register it here;
* every wait is bounded: :meth:`Proc.wait_for_line`, :meth:`Proc.wait`,
  :func:`wait_until` (polls a predicate, fails naming what it waited for);
* :func:`cleanup` SIGKILLs the group of every process (or of the ones given) still
  alive and reaps it; the ``procs`` fixture (conftest.py) does that at each test's
  teardown, passed or failed, for what the test started, and :func:`finish_session`
  (conftest.py's ``pytest_sessionfinish``) fails the run, naming pids and commands, when
  anything started through this module is still alive after all tests.

"Alive" means a process of the group that is not a zombie: on a host whose PID 1 does
not reap orphans, a killed grandchild stays a zombie in the group forever, holding
nothing but its pid.
"""

from __future__ import annotations

import contextlib
import os
import shlex
import signal as _signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

# One registry whichever way the module is imported (``processes`` with tests/ on
# sys.path, as conftest.py and the tests do, or ``tests.processes``).
sys.modules.setdefault("processes", sys.modules[__name__])
sys.modules.setdefault("tests.processes", sys.modules[__name__])

REAP_TIMEOUT = 10.0  #: seconds kill_group waits for the killed group to be gone
DRAIN_TIMEOUT = 5.0  #: seconds to wait for the pipes' EOF once a process has exited

_lock = threading.Lock()
_registry: list[Proc] = []


def group_alive(pgid: int) -> bool:
    """Is any process of group ``pgid`` alive (zombies do not count)?"""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return bool(group_members(pgid))


def group_members(pgid: int) -> list[int]:
    """The pids of group ``pgid`` that are not zombies (from /proc; where there is no
    /proc, every pid ``killpg(pgid, 0)`` could reach: ``[pgid]`` if the group exists)."""
    proc = Path("/proc")
    if not proc.is_dir():
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return []
        return [pgid]
    out = []
    for d in proc.iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid pgrp ...; comm may hold spaces and parentheses
        fields = stat[stat.rfind(")") + 2 :].split()
        if len(fields) >= 3 and int(fields[2]) == pgid and fields[0] not in ("Z", "X"):
            out.append(int(d.name))
    return out


class Proc:
    """A process started in a session (and process group) of its own, its output captured."""

    def __init__(self, args: Sequence[str], *, cwd=None, env=None):
        self.args = [str(a) for a in args]
        self.out_lines: list[str] = []
        self.err_lines: list[str] = []
        self._cond = threading.Condition()
        self._open = 2  # streams not yet at EOF
        self._gone = False  # reaped, and its group found empty
        self.popen = subprocess.Popen(
            self.args,
            cwd=cwd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            errors="replace",
            bufsize=1,
            start_new_session=True,
        )
        self.pid = self.popen.pid
        self.pgid = self.pid  # start_new_session: the child leads its own group
        self._threads = [
            threading.Thread(target=self._drain, args=(s, lines), name=f"drain-{self.pid}-{n}", daemon=True)
            for s, lines, n in (
                (self.popen.stdout, self.out_lines, "out"),
                (self.popen.stderr, self.err_lines, "err"),
            )
        ]
        for t in self._threads:
            t.start()

    def __repr__(self) -> str:
        return f"<Proc pid {self.pid}: {self.command}>"

    @property
    def command(self) -> str:
        return shlex.join(self.args)

    def _drain(self, stream, lines: list[str]) -> None:
        try:
            for line in stream:
                with self._cond:
                    lines.append(line)
                    self._cond.notify_all()
        except (OSError, ValueError):
            pass
        finally:
            with self._cond:
                self._open -= 1
                self._cond.notify_all()

    @property
    def stdout_text(self) -> str:
        with self._cond:
            return "".join(self.out_lines)

    @property
    def stderr_text(self) -> str:
        with self._cond:
            return "".join(self.err_lines)

    def log(self, tail: int | None = None) -> str:
        """The command, its exit status and its captured output (the last ``tail`` lines
        of each stream), for a failure message."""
        with self._cond:
            err, out = list(self.err_lines), list(self.out_lines)
        if tail is not None:
            err, out = err[-tail:], out[-tail:]
        rc = self.popen.poll()
        state = "running" if rc is None else f"exited {rc}"
        head = f"$ {self.command}  (pid {self.pid}, {state})"
        return f"{head}\n--- stderr\n{''.join(err)}--- stdout\n{''.join(out)}"

    def wait_for_line(self, substring: str, timeout: float) -> bool:
        """Whether a line of stderr or stdout contains ``substring`` within ``timeout``
        seconds (False at once when the process has exited and its output is all read)."""
        deadline = time.monotonic() + timeout
        seen = {"err": 0, "out": 0}
        with self._cond:
            while True:
                for key, lines in (("err", self.err_lines), ("out", self.out_lines)):
                    if any(substring in line for line in lines[seen[key] :]):
                        return True
                    seen[key] = len(lines)
                left = deadline - time.monotonic()
                if left <= 0 or self._open == 0:
                    return False
                self._cond.wait(min(left, 0.5))

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the process (not its group); a no-op once it has been reaped."""
        self.popen.send_signal(sig)

    def wait(self, timeout: float) -> int:
        """Its exit status within ``timeout`` seconds; AssertionError with the log if not."""
        try:
            rc = self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"did not exit within {timeout:g} s:\n{self.log(tail=200)}") from None
        self._join_drains()
        return rc

    def running(self) -> bool:
        """Is the process, or any process of its group, still alive? Once the process is
        reaped and its group found empty, False for good (its pgid may be reused)."""
        if self._gone:
            return False
        if self.popen.poll() is None or group_alive(self.pgid):
            return True
        self._gone = True
        return False

    def kill_group(self) -> None:
        """SIGKILL the whole process group, then reap the process (bounded); a no-op once
        the process is reaped and nothing of its group is left."""
        if not self.running():
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.pgid, _signal.SIGKILL)
        try:
            self.popen.wait(timeout=REAP_TIMEOUT)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"still there {REAP_TIMEOUT:g} s after SIGKILL:\n{self.log(tail=50)}"
            ) from None
        deadline = time.monotonic() + REAP_TIMEOUT
        while group_alive(self.pgid):
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"process group {self.pgid} still has {group_members(self.pgid)} "
                    f"{REAP_TIMEOUT:g} s after SIGKILL: {self.command}"
                )
            time.sleep(0.02)
        self._gone = True
        self._join_drains()

    def _join_drains(self) -> None:
        deadline = time.monotonic() + DRAIN_TIMEOUT
        for t in self._threads:
            t.join(timeout=max(0.0, deadline - time.monotonic()))


def spawn(args: Sequence[str], *, cwd=None, env=None) -> Proc:
    """Start ``args`` in a process group of its own, output captured; registered here."""
    p = Proc(args, cwd=cwd, env=env)
    with _lock:
        _registry.append(p)
    return p


def hpfc(*args: str, cwd=None, env=None) -> Proc:
    """``python -m hpfc_hil.cli ARGS`` through :func:`spawn`."""
    return spawn([sys.executable, "-m", "hpfc_hil.cli", *args], cwd=cwd, env=env)


def wait_until(
    predicate: Callable[[], object], timeout: float, interval: float = 0.05, what: str = ""
) -> object:
    """Poll ``predicate`` until it returns something truthy, and return that; after
    ``timeout`` seconds raise AssertionError naming ``what`` (and the last value)."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(
                f"timed out after {timeout:g} s waiting for {what or repr(predicate)} (last value: {value!r})"
            )
        time.sleep(interval)


def alive(procs: Sequence[Proc] | None = None) -> list[Proc]:
    """Those of ``procs`` (default: all registered) with a process still alive."""
    with _lock:
        candidates = list(_registry if procs is None else procs)
    left = [p for p in candidates if p.running()]
    with _lock:
        _registry[:] = [p for p in _registry if not p._gone]
    return left


def cleanup(procs: Sequence[Proc] | None = None) -> list[Proc]:
    """SIGKILL the group of each of ``procs`` (default: all registered) still alive and
    reap it; return the ones that were alive. Finished processes leave the registry."""
    with _lock:
        candidates = list(_registry if procs is None else procs)
    left = [p for p in candidates if p.running()]
    errors = []
    for p in left:
        try:
            p.kill_group()
        except AssertionError as e:
            errors.append(str(e))
    with _lock:
        _registry[:] = [p for p in _registry if not p._gone]
    if errors:
        raise AssertionError("\n".join(errors))
    return left


class Spawner:
    """What the ``procs`` fixture yields: :func:`spawn` and :func:`hpfc` that remember
    what they started, for :meth:`close` to kill at the test's teardown."""

    def __init__(self) -> None:
        self.started: list[Proc] = []

    def spawn(self, args: Sequence[str], *, cwd=None, env=None) -> Proc:
        p = spawn(args, cwd=cwd, env=env)
        self.started.append(p)
        return p

    def hpfc(self, *args: str, cwd=None, env=None) -> Proc:
        p = hpfc(*args, cwd=cwd, env=env)
        self.started.append(p)
        return p

    def close(self) -> list[Proc]:
        """Kill (SIGKILL, the whole group) and reap what is still alive; print the tail of
        every process's output (pytest shows it with a failing test's report)."""
        for p in self.started:
            print(p.log(tail=40))
        return cleanup(self.started)


def finish_session(session) -> list[Proc]:
    """At the end of the run: kill whatever this module started that is still alive and,
    if anything was, fail the run saying which pids and commands."""
    left = alive()
    if not left:
        return []
    lines = ["processes started by the tests still alive after the last test (now killed):"]
    lines += [f"  pid {p.pid} (group members {group_members(p.pgid)}): {p.command}" for p in left]
    try:
        cleanup(left)
    except AssertionError as e:
        lines.append(f"  and some would not die: {e}")
    msg = "\n".join(lines)
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        reporter.write("\n")
        reporter.write_sep("=", "processes left behind", red=True)
        reporter.write_line(msg, red=True)
    else:
        print(msg, file=sys.stderr)
    import pytest  # noqa: PLC0415

    session.exitstatus = pytest.ExitCode.TESTS_FAILED
    return left
