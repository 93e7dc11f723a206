"""The loop process's side of the service process: start it, wait until it is ready,
start it again when it dies, stop it at the end.

* :meth:`ServiceProcess.start` starts ``python -m hpfc_hil.service.service_process``
  (``subprocess``: vfork + exec, so the loop process's locked, large memory is never
  copied on write), writes the spec to its stdin and waits (bounded) for ``ready``; an
  exit before that raises :class:`ServiceStartError` with the exit code (6: the Zenoh
  session cannot open), so the daemon fails before bring-up.
* :meth:`ServiceProcess.watch` starts a monitor thread — made before the loop thread asks
  for SCHED_FIFO, so it and what it starts run at SCHED_OTHER — that waits for the
  process and, whenever it ends while the daemon is not closing — for any reason: a
  crash, SIGKILL, or a SIGTERM sent to it alone (exit 0) — logs it and starts a new one,
  after ``restart_backoff`` seconds, doubled after each failed start up to
  :data:`MAX_BACKOFF`. The loop keeps its mode, its segments and its cycle count; the new
  process attaches to the same segments.
* After ``restart_tries`` failures in a row, :attr:`ServiceProcess.lost` says why
  (``""`` while the command path is up; a ``str``, read by the loop thread between
  cycles, which makes it a fault cause: the loop goes to a stop by itself). A failure is
  a start that did not get ready, or a process that ended within :data:`STABLE_AFTER` of
  its start (a crash loop: each one gets ready, then dies). The monitor logs "command
  path lost: …" once, keeps trying every :data:`MAX_BACKOFF` seconds at most, and clears
  :attr:`~ServiceProcess.lost` once a service process has run for :data:`STABLE_AFTER`.
* Only the daemon's shutdown ends the service process: :meth:`ServiceProcess.begin_close`
  (the loop's SIGTERM handler: systemd sends SIGTERM to the whole unit, so the service
  process may be ending already) stops the restarts; :meth:`ServiceProcess.close` also
  SIGTERMs, then SIGKILLs after ``timeout``, whichever process was started last — a
  restart that raced with the shutdown leaves nothing behind.

The service process gets neither ``NOTIFY_SOCKET`` nor the watchdog variables: only the
loop's process speaks to systemd.
"""

from __future__ import annotations

import json
import logging
import os
import selectors
import signal
import subprocess
import sys
import threading
import time
from typing import Any

from hpfc_hil.service.sched_other import become_sched_other

log = logging.getLogger(__name__)


class ServiceStartError(RuntimeError):
    def __init__(self, message: str, code: int | None):
        super().__init__(message)
        self.code = code


_NO_INHERIT = ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID", "LISTEN_FDS", "LISTEN_PID")


MAX_BACKOFF = 10.0  #: the longest wait between two starts of the service process [s]
#: the command path is lost once no service process has been ready this long [s]
LOST_AFTER = 15.0
#: the longest a restarted service process may take to get ready [s] (the first start
#: waits ``ready_timeout``: the daemon is not running yet)
RESTART_READY_TIMEOUT = 15.0
#: a service process that ran this long was a good start; one that ended sooner is
#: counted as a failure, as a start that never got ready is [s]
STABLE_AFTER = 5.0


def _how(code: int | None) -> str:
    """How a process ended, from its exit status: ``(exit code -9) by SIGKILL``."""
    if code is None:
        return "(exit code unknown)"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"(exit code {code}) by {name}"
    return f"(exit code {code})"


class ServiceProcess:
    def __init__(
        self,
        spec: dict[str, Any],
        ready_timeout: float = 60.0,
        restart_tries: int = 5,
        restart_backoff: float = 1.0,
    ):
        self.spec = dict(spec, loop_pid=os.getpid())
        self.ready_timeout = ready_timeout
        self.restart_tries = restart_tries  #: failed starts in a row before the path is lost
        self.restart_backoff = restart_backoff  #: first wait before a restart [s]
        self.proc: subprocess.Popen | None = None
        self.generation = 0  #: how many times it was started
        self.restarts = 0
        #: why the command path is down after ``restart_tries`` failed starts ("" while up)
        self._lost = ""
        self._down_since: float | None = None  #: when the last one ended (monotonic), until one starts
        self._closing = threading.Event()
        self._lock = threading.Lock()  # start() and close() on different threads
        self._monitor: threading.Thread | None = None

    @property
    def lost(self) -> str:
        """Why the command path is down ("" while it is up): after :attr:`restart_tries`
        failures in a row, or once no service process has been ready for
        :data:`LOST_AFTER` seconds (back-offs and starts that hang add up). Read by the loop
        thread between cycles."""
        if self._lost:
            return self._lost
        down = self._down_since
        if down is not None and time.monotonic() - down > LOST_AFTER:
            return f"no service process has been ready for more than {LOST_AFTER:g} s"
        return ""

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def start(self, ready_timeout: float | None = None) -> ServiceProcess:
        """Start it and wait for ``ready`` (at most ``ready_timeout``, default the
        instance's); ServiceStartError if it ends or times out first."""
        wait = self.ready_timeout if ready_timeout is None else ready_timeout
        env = {k: v for k, v in os.environ.items() if k not in _NO_INHERIT}
        with self._lock:
            if self._closing.is_set():
                raise ServiceStartError("the daemon is stopping", None)
            self.generation += 1
            proc = subprocess.Popen(
                [sys.executable, "-m", "hpfc_hil.service.service_process"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                env=env,
            )
            self.proc = proc
        assert proc.stdin is not None and proc.stdout is not None
        try:
            proc.stdin.write(json.dumps(dict(self.spec, generation=self.generation)).encode())
            proc.stdin.close()
        except BrokenPipeError:
            pass
        line = b""
        deadline = time.monotonic() + wait
        with selectors.DefaultSelector() as sel:
            sel.register(proc.stdout, selectors.EVENT_READ)
            while b"\n" not in line:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    self._kill(proc)
                    msg = f"the service process did not get ready in {wait:g} s"
                    raise ServiceStartError(msg, None)
                chunk = os.read(proc.stdout.fileno(), 64)
                if not chunk:  # it ended before ready
                    try:
                        code = proc.wait(timeout=5)
                    except subprocess.TimeoutExpired:  # closed its stdout, still running
                        self._kill(proc)
                        code = None
                    msg = f"the service process ended with exit code {code} before it was ready"
                    raise ServiceStartError(msg, code)
                line += chunk
        proc.stdout.close()
        if line.split(b"\n", 1)[0] != b"ready":
            self._kill(proc)
            raise ServiceStartError(f"the service process said {line[:80]!r} instead of ready", None)
        log.info("service process %d started (generation %d)", proc.pid, self.generation)
        return self

    def watch(self) -> ServiceProcess:
        self._monitor = threading.Thread(target=self._watch, name="service-monitor", daemon=True)
        self._monitor.start()
        return self

    def _watch(self) -> None:
        become_sched_other()  # and so what it starts
        early = 0  #: service processes in a row that ended within STABLE_AFTER of their start
        while not self._closing.is_set():
            proc = self.proc
            if proc is None:
                return
            try:
                code = proc.wait(timeout=STABLE_AFTER)
                early += 1
            except subprocess.TimeoutExpired:  # a good start: the command path is up
                early = 0
                self._back(proc)
                code = proc.wait()
            if self._closing.is_set():
                return
            self._down_since = time.monotonic()
            backoff = self._first_backoff(early)
            log.error(
                "service process %d ended %s while the daemon runs: commands and telemetry are "
                "down; the loop keeps its mode; starting a new one in %g s",
                proc.pid,
                _how(code),
                backoff,
            )
            self._restart(early, backoff)

    def _first_backoff(self, early: int) -> float:
        """The wait before the first restart: doubled for each process in a row that ended
        within :data:`STABLE_AFTER` of its start, after the first."""
        return min(MAX_BACKOFF, self.restart_backoff * 2 ** max(0, min(early - 1, 8)))

    def _back(self, proc: subprocess.Popen) -> None:
        if self._lost:
            log.warning(
                "command path back: service process %d has run for %g s; the fault may be reset",
                proc.pid,
                STABLE_AFTER,
            )
            self._lost = ""

    def _lose(self, failed: int, last: str) -> None:
        if self._lost:
            return
        self._lost = f"the service process could not be started again ({failed} tries in a row; last: {last})"
        log.error(
            "command path lost: %s; the loop goes to a stop by itself (its fault reaction); still "
            "trying, every %g s at most",
            self._lost,
            MAX_BACKOFF,
        )

    def _restart(self, early: int, backoff: float) -> None:
        """Start a new service process, with back-off, until one starts or the daemon
        closes; :attr:`lost` after :attr:`restart_tries` failures in a row (``early``: the
        processes in a row that ended within :data:`STABLE_AFTER` of their start, each
        counted as a failure). A start that gets ready does not clear :attr:`lost`: the
        monitor does once the process has run for :data:`STABLE_AFTER`. ``backoff``: the
        first wait [s]."""
        failed = early
        if failed >= self.restart_tries:
            self._lose(failed, f"each one ended within {STABLE_AFTER:g} s of its start")
        while not self._closing.wait(backoff):
            try:
                self.start(ready_timeout=min(self.ready_timeout, RESTART_READY_TIMEOUT))
            except (ServiceStartError, OSError) as e:
                failed += 1
                backoff = min(MAX_BACKOFF, backoff * 2)
                if self._closing.is_set():
                    return
                if failed >= self.restart_tries:
                    self._lose(failed, str(e))
                else:
                    log.error(
                        "service process not started again (try %d): %s; next try in %g s", failed, e, backoff
                    )
                continue
            self.restarts += 1
            self._down_since = None
            return

    @staticmethod
    def _kill(proc: subprocess.Popen, timeout: float = 3.0) -> None:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=timeout)

    def begin_close(self) -> None:
        """No more restarts from now on (the daemon is stopping). Safe in a signal handler."""
        self._closing.set()

    def close(self, timeout: float = 3.0) -> None:
        """End the service process: no more restarts, then SIGTERM (SIGKILL after
        ``timeout``) to the one started last. A start() racing with this either sees
        the daemon closing before it makes a process, or has made it (under the same
        lock) and it is the one killed here."""
        self._closing.set()
        with self._lock:  # a start() under way has finished making its process
            proc = self.proc
        if proc is not None:
            self._kill(proc, timeout)
        if self._monitor is not None:
            self._monitor.join(timeout=timeout + 1)
