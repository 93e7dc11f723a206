"""What the tools that run hpfc as processes share:

* :func:`reexec_in_netns` — for the tools that need a private network namespace with
  ``lo`` alone (the bus on ``udp_multicast``; Chromium and the web viewer reaching for
  outside hosts): run the script again inside ``unshare -n`` with loopback up and
  multicast routed on it;
* :data:`PY` and :func:`cli` — the ``hpfc`` command line, one client command as JSON;
* :class:`Child` — a process whose output lines are read as they come, to wait for the
  line that says it is ready (bounded) instead of sleeping."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from drivers.bus_open import NETNS_SETUP


def _quote(a: str) -> str:
    return "'" + a.replace("'", "'\\''") + "'"


def reexec_in_netns(script: str, name: str) -> int:
    """Run ``script`` with this process's arguments in a fresh namespace; its exit code."""
    if os.geteuid() != 0 or not shutil.which("unshare"):
        print(
            f"{name}: needs a private network namespace with lo alone; run as root, or inside `unshare -n`",
            file=sys.stderr,
        )
        return 2
    inner = " ".join([sys.executable, _quote(str(Path(script).resolve())), *map(_quote, sys.argv[1:])])
    return subprocess.call(["unshare", "-n", "sh", "-c", f"{NETNS_SETUP} && exec {inner}"])


PY = [sys.executable, "-m", "hpfc_hil.cli"]


def cli(endpoint: str, *args: str) -> tuple[int, dict]:
    """``hpfc ARGS --connect ENDPOINT --json``: its exit code and its JSON reply;
    RuntimeError naming the command if it hangs or answers something that is not JSON."""
    cmd = [*PY, *args, "--connect", endpoint, "--json"]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=30, check=False)
        out = r.stdout.strip().splitlines()
        return r.returncode, json.loads(out[-1]) if out else {}
    except subprocess.TimeoutExpired:
        raise RuntimeError(f"`hpfc {' '.join(args)}` did not end within 30 s") from None
    except json.JSONDecodeError as e:
        raise RuntimeError(f"`hpfc {' '.join(args)}` printed no JSON reply ({e})") from None


class Child:
    """A process whose stdout and stderr lines are read on threads as they come (so
    neither pipe fills), for :meth:`wait_for_line`; :meth:`stop` ends it."""

    def __init__(self, name: str, args: list[str], cwd: str | Path | None = None):
        self.name, self.args = name, args
        self.signalled = False
        # a group of its own: what it starts (the dashboard's rerun server) ends with it
        self.popen = subprocess.Popen(
            args,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=cwd,
            bufsize=1,
            start_new_session=True,
        )
        self.lines: dict[str, list[str]] = {"stdout": [], "stderr": []}
        self._cond = threading.Condition()
        self._threads = [
            threading.Thread(target=self._drain, args=(getattr(self.popen, name), name), daemon=True)
            for name in ("stdout", "stderr")
        ]
        for t in self._threads:
            t.start()

    def _drain(self, stream, name: str) -> None:
        for line in stream:
            with self._cond:
                self.lines[name].append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def wait_for_line(self, substring: str, timeout: float, stream: str = "stderr") -> str:
        """The first line of ``stream`` holding ``substring``; RuntimeError naming it if
        the process ends first or ``timeout`` s pass."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.lines[stream]:
                    if substring in line:
                        return line
                left = deadline - time.monotonic()
                if self.popen.poll() is not None and all(not t.is_alive() for t in self._threads):
                    raise RuntimeError(
                        f"{self.name} ended ({self.popen.returncode}) before saying {substring!r}:\n"
                        + self.tail()
                    )
                if left <= 0:
                    raise RuntimeError(
                        f"{self.name} did not say {substring!r} within {timeout:g} s:\n" + self.tail()
                    )
                self._cond.wait(min(left, 1.0))

    def _kill_group(self) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.popen.pid, signal.SIGKILL)

    def tail(self, n: int = 15) -> str:
        return "\n".join(self.lines["stderr"][-n:])

    def send(self, sig: int = signal.SIGTERM) -> None:
        """``sig`` to the process, not waiting; a later :meth:`stop` waits for its end."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            self.signalled = True

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30.0) -> int:
        """``sig`` (unless :meth:`send` sent one) and SIGCONT (a stopped process acts on
        it), then SIGKILL to its whole group if it has not ended after ``timeout`` s; its
        exit code. Whatever is left of its group is killed too."""
        if self.popen.poll() is None:
            if not self.signalled:
                self.popen.send_signal(sig)
            self.popen.send_signal(signal.SIGCONT)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self._kill_group()
                self.popen.wait()
        self._kill_group()
        for t in self._threads:
            t.join(timeout=5)
        return self.popen.returncode
