"""Processes the tests start, each in a process group of its own, and nothing left behind.

* :func:`spawn` / :func:`hpfc` start a :class:`~hpfc_base.process_group.Proc` (the
  package's, shared with the tools: ``start_new_session=True``, its stdout and stderr
  drained by threads into lists of lines) and register it here;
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

import sys
import threading
import time
from collections.abc import Callable, Sequence

from hpfc_base.process_group import (
    DRAIN_TIMEOUT,
    REAP_TIMEOUT,
    Proc,
    ProcessTimeoutError,
    group_alive,
    group_members,
)

__all__ = [
    "DRAIN_TIMEOUT",
    "REAP_TIMEOUT",
    "Proc",
    "ProcessTimeoutError",
    "alive",
    "cleanup",
    "finish_session",
    "group_alive",
    "group_members",
    "hpfc",
    "spawn",
    "wait_until",
]

# One registry whichever way the module is imported (``processes`` with tests/ on
# sys.path, as conftest.py and the tests do, or ``tests.processes``).
sys.modules.setdefault("processes", sys.modules[__name__])
sys.modules.setdefault("tests.processes", sys.modules[__name__])

_lock = threading.Lock()
_registry: list[Proc] = []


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
