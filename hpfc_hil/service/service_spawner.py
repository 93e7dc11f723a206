"""The loop process's side of the service process: start it, wait until it is ready,
start it again when it dies, stop it at the end.

* :meth:`ServiceProcess.start` starts ``python -m hpfc_hil.service.service_process``
  (``subprocess``: vfork + exec, so the loop process's locked, large memory is never
  copied on write), writes the spec to its stdin and waits (bounded) for ``ready``; an
  exit before that raises :class:`ServiceStartError` with the exit code (6: the Zenoh
  session cannot open), so the daemon fails before bring-up.
* :meth:`ServiceProcess.watch` starts a monitor thread — made before the loop thread asks
  for SCHED_FIFO, so it and what it starts run at SCHED_OTHER — that waits for the
  process and, if it ended while the daemon runs, logs it and starts a new one (1 s, then
  up to 10 s between attempts). The loop does not notice: it keeps its mode, its
  segments and its cycle count; the new process attaches to the same segments.
* :meth:`ServiceProcess.close`: SIGTERM, then SIGKILL after ``timeout``. A service
  process that exits 0 was asked to stop (SIGTERM; systemd sends it to the whole unit
  when it stops the daemon) and is not started again.

The service process gets neither ``NOTIFY_SOCKET`` nor the watchdog variables: only the
loop's process speaks to systemd.
"""

from __future__ import annotations

import json
import logging
import os
import selectors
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


class ServiceProcess:
    def __init__(self, spec: dict[str, Any], ready_timeout: float = 60.0):
        self.spec = dict(spec, loop_pid=os.getpid())
        self.ready_timeout = ready_timeout
        self.proc: subprocess.Popen | None = None
        self.generation = 0  #: how many times it was started
        self.restarts = 0
        self._closing = threading.Event()
        self._lock = threading.Lock()  # start() and close() on different threads
        self._monitor: threading.Thread | None = None

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def start(self) -> ServiceProcess:
        """Start it and wait for ``ready``; ServiceStartError if it ends or times out first."""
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
        deadline = time.monotonic() + self.ready_timeout
        with selectors.DefaultSelector() as sel:
            sel.register(proc.stdout, selectors.EVENT_READ)
            while b"\n" not in line:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    self._kill(proc)
                    msg = f"the service process did not get ready in {self.ready_timeout:g} s"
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
        backoff = 1.0
        while not self._closing.is_set():
            proc = self.proc
            if proc is None:
                return
            code = proc.wait()
            if self._closing.is_set():
                return
            if code == 0:  # it was asked to stop (SIGTERM: systemd stops the whole unit)
                log.info("service process %d stopped (exit code 0); not started again", proc.pid)
                return
            log.error(
                "service process %d ended (exit code %s): commands and telemetry are down; "
                "the loop keeps its mode; starting a new one in %g s",
                proc.pid,
                code,
                backoff,
            )
            while not self._closing.wait(backoff):
                try:
                    self.start()
                    self.restarts += 1
                    backoff = 1.0
                    break
                except (ServiceStartError, OSError) as e:
                    backoff = min(10.0, backoff * 2)
                    log.error("service process not started again: %s; next try in %g s", e, backoff)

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
        """No more restarts from now on (the daemon is stopping)."""
        self._closing.set()

    def close(self, timeout: float = 3.0) -> None:
        self._closing.set()
        with self._lock:  # a start() under way has finished making its process
            proc = self.proc
        if proc is not None:
            self._kill(proc, timeout)
        if self._monitor is not None:
            self._monitor.join(timeout=timeout + 1)
