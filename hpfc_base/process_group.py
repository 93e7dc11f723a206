"""A process started in a session (and process group) of its own, its output drained by
threads into lists of lines, every wait bounded, and its whole group killed and reaped
on the way out: what the tools that start daemons and emulators (tools/fault_campaign.py)
and the tests (tests/processes.py, which registers each one and kills what a test left)
share.

"Alive" means a process of the group that is not a zombie: on a host whose PID 1 does
not reap orphans, a killed grandchild stays a zombie in the group forever, holding
nothing but its pid. A wait that runs out raises :class:`ProcessTimeoutError`, an
AssertionError, so that a test meeting one fails with the process's log rather than
erroring, and a tool can catch it by name.
"""

from __future__ import annotations

import contextlib
import os
import shlex
import signal as _signal
import subprocess
import threading
import time
from collections.abc import Sequence
from pathlib import Path


class ProcessTimeoutError(AssertionError):
    """A bounded wait on a process ran out (the message carries its log)."""


REAP_TIMEOUT = 10.0  #: seconds kill_group waits for the killed group to be gone
DRAIN_TIMEOUT = 5.0  #: seconds to wait for the pipes' EOF once a process has exited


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
        """Its exit status within ``timeout`` seconds; :class:`ProcessTimeoutError` with the log if not."""
        try:
            rc = self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise ProcessTimeoutError(f"did not exit within {timeout:g} s:\n{self.log(tail=200)}") from None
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
            raise ProcessTimeoutError(
                f"still there {REAP_TIMEOUT:g} s after SIGKILL:\n{self.log(tail=50)}"
            ) from None
        deadline = time.monotonic() + REAP_TIMEOUT
        while group_alive(self.pgid):
            if time.monotonic() > deadline:
                raise ProcessTimeoutError(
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
