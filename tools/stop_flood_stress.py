"""Stress the stop-amid-flood case many times: a real ``hpfc daemon --sim`` on its Unix
socket in a temporary runtime directory, several clients flooding it with motion
requests over real Zenoh sessions, a stop in the middle; when a reply is late, the
stacks of every thread of both daemon processes are dumped (py-spy, else gdb).

What one run does (``--runs`` of them, within ``--seconds`` in all):

1. start ``python -m hpfc_hil.cli daemon --sim`` in a process group of its own, with
   ``HPFC_RUNTIME_DIR`` a fresh temporary directory (so it listens on
   ``unixsock-stream/<dir>/zenoh.sock``; no TCP, nothing off this host), and wait for
   ``idle`` (a fault of the loaded machine is reset, as the suite's test does);
2. ``position``, then ``--clients`` threads on ``--sessions`` Zenoh sessions send
   ``--requests`` ``ref_joint`` between them, each waiting for its reply (``--window 1``,
   what ``test_stop_over_zenoh_amid_10000_requests`` does) or keeping ``--window`` queries
   in flight; a telemetry subscriber keeps (cycle, mode) as the test does;
3. after ``--stop-after`` requests, a ``stop`` from a session of its own (optionally after
   SIGSTOPping the loop's process for ``--pause-loop`` s, a VM pause);
4. a watcher thread looks every 50 ms at the oldest query in flight: past ``--late`` s
   (and again past ``--stall`` s) it dumps every thread of the service process and of the
   loop's process (``py-spy dump``: Python frames with locals, ``--native`` for Rust and
   C frames too; the loop's process with ``--nonblocking`` so the dump does not stall
   it), each thread's kernel state and system call from /proc, and how long a
   ``status`` (answered in Zenoh's callback, not by the worker) takes meanwhile;
5. SIGTERM to the daemon, SIGKILL to its group after 30 s.

Per run it records replies per second, the longest gap between two replies (any
client), the slowest reply, late replies (> ``--late``), queries with no reply within
``--client-timeout`` (what makes the suite's test fail), the most queries in flight at
once (an upper bound on the command worker's queue depth: the queue itself is not
visible from outside the process), the stop's latency and its STOPPED cycle, motion
requests accepted after the stop, the daemon log's tell-tale lines, and whether the
stall reproduced (a query in flight longer than ``--stall`` s, or one with no reply).
A table at the end; ``--json`` writes every figure.

``--busy K`` starts K ``sh -c 'while :; do :; done'`` (each in a group of its own) for
the whole session. Every process group this tool starts is killed at the end, on
Ctrl-C and on SIGTERM. ``--source DIR`` runs the daemon and the clients from another
checkout (e.g. ``git archive`` of a commit), to compare before and after a change.

    .venv/bin/python tools/stop_flood_stress.py --runs 10 --busy 2 --seconds 1800
    .venv/bin/python tools/stop_flood_stress.py --runs 3 --window 32 --pause-loop 2.5

Exit code: 0 no stall, 1 a stall reproduced in some run, 2 bad arguments, 3 no run could
be made (the daemon did not start, a tool is missing).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
START_TIMEOUT = 120.0  #: [s] the daemon in idle (PyBullet's import on a loaded 2-core machine)
TERM_TIMEOUT = 30.0  #: [s] from SIGTERM to SIGKILL of the daemon's group
DUMP_TIMEOUT = 20.0  #: [s] one py-spy / gdb run
STOPPED_TIMEOUT = 30.0  #: [s] STOPPED in telemetry after the flood
#: daemon log lines worth counting (what each one means is in the report's table)
TELLTALES = {
    "late_verdicts": "came after it timed out",
    "not_taken": "did not take it within",
    "busy_worker": "commands are waiting",
    "busy_ring": "requests waiting; try again",
    "loop_stalls": "deadlines missed before cycle",
    "reply_not_sent": "not sent",
    "tracebacks": "Traceback",
    #: Zenoh's own log (only where Zenoh logging is on in the service process): a reply or
    #: final that could not be queued for 5 s (congestion control "block") closes the link
    "transport_closed": "Closing transport",
}
#: x86-64 system call numbers seen in blocked threads
SYSCALLS = {
    0: "read",
    1: "write",
    7: "poll",
    20: "writev",
    23: "select",
    35: "nanosleep",
    44: "sendto",
    45: "recvfrom",
    46: "sendmsg",
    47: "recvmsg",
    61: "wait4",
    202: "futex",
    219: "restart_syscall",
    230: "clock_nanosleep",
    232: "epoll_wait",
    270: "pselect6",
    271: "ppoll",
    281: "epoll_pwait",
    288: "accept4",
    441: "epoll_pwait2",
}


class TerminatedError(Exception):
    """SIGTERM (Ctrl-C is KeyboardInterrupt): end the session, kill what was started."""


# --- process groups ------------------------------------------------------------------------


class Groups:
    """Every process this tool starts, each the leader of a session (and group) of its own."""

    def __init__(self) -> None:
        self._procs: list[subprocess.Popen] = []
        self._lock = threading.Lock()

    def start(self, args: list[str], **kwargs: Any) -> subprocess.Popen:
        p = subprocess.Popen(args, start_new_session=True, **kwargs)
        with self._lock:
            self._procs.append(p)
        return p

    @staticmethod
    def kill(p: subprocess.Popen, sig: int = signal.SIGKILL) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, sig)

    def stop(self, p: subprocess.Popen, timeout: float = TERM_TIMEOUT) -> int | None:
        """SIGTERM to the process, SIGKILL to its group after ``timeout``; its exit code."""
        rc = None
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGTERM)
            try:
                rc = p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                rc = None
        else:
            rc = p.returncode
        self.kill(p)  # what is left of its group (the service process, the resource tracker)
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=5)
        return rc

    def kill_all(self) -> None:
        with self._lock:
            procs = list(self._procs)
        for p in procs:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGCONT)  # a paused loop dies too
            self.kill(p)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=5)


GROUPS = Groups()


def _on_sigterm(_sig: int, _frame: Any) -> None:
    raise TerminatedError("SIGTERM")


# --- the daemon ----------------------------------------------------------------------------


class Daemon:
    """``hpfc daemon --sim`` on the Unix socket of a fresh runtime directory."""

    def __init__(self, workdir: Path, source: Path, output: str, extra: list[str]):
        self.workdir = workdir
        self.runtime = workdir / "rt"
        self.runtime.mkdir(mode=0o700)
        self.endpoint = f"unixsock-stream/{self.runtime / 'zenoh.sock'}"
        self.log_path = workdir / "daemon.log"
        env = dict(os.environ, HPFC_RUNTIME_DIR=str(self.runtime), PYTHONUNBUFFERED="1")
        env["PYTHONPATH"] = os.pathsep.join([str(source), *filter(None, [env.get("PYTHONPATH")])])
        for k in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
            env.pop(k, None)
        args = [sys.executable, "-m", "hpfc_hil.cli", "daemon", "--sim", *extra]
        self._log = self.log_path.open("w", encoding="utf-8", errors="replace")
        self._drains: list[threading.Thread] = []
        if output == "file":
            self.proc = GROUPS.start(
                args, cwd=workdir, env=env, stdin=subprocess.DEVNULL, stdout=self._log, stderr=self._log
            )
        else:  # a pipe drained by a thread of this process, as tests/processes.py does
            self.proc = GROUPS.start(
                args,
                cwd=workdir,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                errors="replace",
                bufsize=1,
            )
            self._lines_lock = threading.Lock()
            for stream in (self.proc.stdout, self.proc.stderr):
                t = threading.Thread(target=self._drain, args=(stream,), daemon=True)
                t.start()
                self._drains.append(t)
        self.service_pid = 0

    def _drain(self, stream: Any) -> None:
        with contextlib.suppress(OSError, ValueError):
            for line in stream:
                with self._lines_lock:
                    self._log.write(line)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def log_text(self) -> str:
        with contextlib.suppress(OSError, ValueError):
            self._log.flush()
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def stop(self) -> int | None:
        rc = GROUPS.stop(self.proc)
        for t in self._drains:
            t.join(timeout=5)
        with contextlib.suppress(OSError, ValueError):
            self._log.close()
        return rc


# --- what the clients saw ------------------------------------------------------------------


@dataclass
class RunResult:
    run: int
    status: str = "not run"  #: ok | STALL | late | no start | error: ...
    requests: int = 0
    replies: int = 0
    accepted: int = 0
    refused: int = 0
    no_reply: int = 0  #: queries with no reply within --client-timeout
    flood_s: float = 0.0
    replies_per_s: float = 0.0
    longest_gap_s: float = 0.0  #: between two consecutive replies, any client
    slowest_reply_s: float = 0.0
    oldest_in_flight_s: float = 0.0  #: the longest any query waited (reply or not)
    late: int = 0
    max_in_flight: int = 0
    stall: bool = False
    stop_ok: bool | None = None
    stop_latency_ms: float = 0.0
    stop_cycle: int = 0
    stopped_cycle: int | None = None
    stopped_after_cycles: int | None = None
    stop_held: bool | None = None  #: every telemetry sample from STOPPED on says stopped
    accepted_after_stop: int = 0  #: motion replies ok with a cycle after the stop's
    daemon_rc: int | None = None
    loop_pid: int = 0
    service_pid: int = 0
    final_status: dict[str, Any] = field(default_factory=dict)
    telltales: dict[str, int] = field(default_factory=dict)
    dumps: list[str] = field(default_factory=list)
    where: dict[str, str] = field(default_factory=dict)  #: top frames of the key threads at the 1st dump
    status_during_stall_ms: float | None = None
    telemetry_received: int = 0
    telemetry_max_lag: int = 0  #: cycles the flood session's telemetry was behind the loop, at most
    telemetry_lags: list[tuple[float, int]] = field(default_factory=list)
    #: [s] the slowest status over a session of its own (answered where a stop is)
    control_status_max_s: float = 0.0
    status_polls: int = 0  #: --status-every: statuses asked over the flood's session
    status_poll_max_s: float = 0.0
    errors: list[str] = field(default_factory=list)
    workdir: str = ""


class Flood:
    """The clients: ``clients`` threads over ``sessions`` sessions, ``window`` queries each."""

    def __init__(self, zenoh: Any, zio: Any, sessions: list[Any], args: argparse.Namespace, deadline: float):
        self.zenoh, self.zio, self.sessions, self.args = zenoh, zio, sessions, args
        self.deadline = deadline
        self.lock = threading.Lock()
        self.sent = 0
        self.in_flight: dict[int, float] = {}  #: query id -> when sent
        self._next_id = 0
        self.latencies: list[float] = []
        self.reply_times: list[float] = []
        self.accepted_cycles: list[int] = []
        self.refused = 0
        self.no_reply = 0
        self.errors: list[str] = []
        self.max_in_flight = 0
        self.oldest = 0.0
        self.started = self.ended = 0.0
        self.threads = [
            threading.Thread(target=self._client, args=(i,), name=f"client-{i}", daemon=True)
            for i in range(args.clients)
        ]

    def start(self) -> None:
        self.started = time.monotonic()
        for t in self.threads:
            t.start()

    def join(self, until: float) -> bool:
        for t in self.threads:
            t.join(timeout=max(0.0, until - time.monotonic()))
        self.ended = time.monotonic()
        return not any(t.is_alive() for t in self.threads)

    def _take(self) -> tuple[int, int] | None:
        with self.lock:
            if self.sent >= self.args.requests or time.monotonic() > self.deadline:
                return None
            self.sent += 1
            self._next_id += 1
            qid = self._next_id
            self.in_flight[qid] = time.monotonic()
            self.max_in_flight = max(self.max_in_flight, len(self.in_flight))
            return qid, self.sent

    def _done(self, qid: int, reply: dict[str, Any] | None, error: str = "") -> None:
        now = time.monotonic()
        with self.lock:
            t0 = self.in_flight.pop(qid, now)
            dt = now - t0
            self.oldest = max(self.oldest, dt)
            if reply is None:
                self.no_reply += 1
                if error and len(self.errors) < 20:
                    self.errors.append(error)
                return
            self.latencies.append(dt)
            self.reply_times.append(now)
            if reply.get("ok"):
                self.accepted_cycles.append(int(reply.get("cycle", 0)))
            else:
                self.refused += 1

    def oldest_in_flight(self) -> float:
        with self.lock:
            if not self.in_flight:
                return 0.0
            return time.monotonic() - min(self.in_flight.values())

    def last_reply(self) -> float:
        with self.lock:
            return self.reply_times[-1] if self.reply_times else self.started

    def _client(self, i: int) -> None:
        session = self.sessions[i % len(self.sessions)]
        key = "hpfc/cmd/ref_joint"
        pending: deque[tuple[int, Any]] = deque()
        try:
            while True:
                while len(pending) < self.args.window and (taken := self._take()) is not None:
                    qid, k = taken
                    body = json.dumps({"q": [0.9, -1.2 - 1e-5 * (k % 100), 0.9]})
                    try:
                        pending.append(
                            (qid, session.get(key, payload=body, timeout=self.args.client_timeout))
                        )
                    except Exception as e:  # the session is closing
                        self._done(qid, None, f"get: {e}")
                if not pending:
                    return
                qid, handler = pending.popleft()
                reply = None
                try:
                    for r in handler:
                        if r.ok is not None:
                            reply = json.loads(r.ok.payload.to_string())
                            break
                except Exception as e:  # a reply that is not JSON, a session closed under it
                    self._done(qid, None, f"reply: {type(e).__name__}: {e}")
                    continue
                self._done(qid, reply, "" if reply else "no reply within --client-timeout")
        finally:
            for qid, _h in pending:
                self._done(qid, None, "abandoned at the run's end")


# --- dumps ---------------------------------------------------------------------------------


def _tool(name: str) -> str | None:
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else shutil.which(name)


def _threads(pid: int) -> str:
    """Each thread's name, state, kernel wait channel and system call (from /proc)."""
    lines = [f"pid {pid}: threads (tid, comm, state, wchan, syscall)"]
    task = Path(f"/proc/{pid}/task")
    try:
        tids = sorted(int(t.name) for t in task.iterdir())
    except OSError as e:
        return f"pid {pid}: /proc unreadable ({e})"
    for tid in tids:
        d = task / str(tid)

        def read(name: str, d: Path = d) -> str:
            try:
                return (d / name).read_text(errors="replace").strip()
            except OSError:
                return "?"

        stat = read("stat")
        state = stat[stat.rfind(")") + 2 :].split(" ", 1)[0] if ")" in stat else "?"
        sc = read("syscall").split()
        if sc and sc[0].isdigit():
            nr = int(sc[0])
            call = f"{SYSCALLS.get(nr, nr)}({', '.join(sc[1:3])})"
        else:
            call = " ".join(sc) or "?"
        lines.append(f"  {tid:>7} {read('comm'):<16} {state} {read('wchan'):<24} {call}")
    return "\n".join(lines)


def _fds(pid: int) -> str:
    """Where fds 0-2 go (a full pipe on stderr blocks every logging thread)."""
    out = []
    for fd in (0, 1, 2):
        try:
            out.append(f"fd {fd} -> {os.readlink(f'/proc/{pid}/fd/{fd}')}")
        except OSError:
            out.append(f"fd {fd} -> ?")
    return ", ".join(out)


def _stacks(pid: int, native: bool, nonblocking: bool, locals_: bool) -> str:
    spy = _tool("py-spy")
    if spy:
        cmd = [spy, "dump", "--pid", str(pid)]
        if native:
            cmd.append("--native")
        if nonblocking:
            cmd.append("--nonblocking")
        if locals_:
            cmd.append("--locals")
    elif gdb := shutil.which("gdb"):
        cmd = [gdb, "-p", str(pid), "-batch", "-nx", "-ex", "thread apply all bt"]
    else:
        return "no py-spy and no gdb: no stacks (pip install py-spy into the venv)"
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=DUMP_TIMEOUT, check=False)
    except subprocess.TimeoutExpired:
        return f"$ {' '.join(cmd)}: no answer within {DUMP_TIMEOUT:g} s"
    return f"$ {' '.join(cmd)}  (exit {r.returncode})\n{r.stdout}{r.stderr}"


_THREAD = re.compile(r'^Thread (?:0x[0-9A-Fa-f]+|\d+) \((\w[\w+]*)\): "([^"]*)"')


def top_frames(spy_text: str) -> dict[str, str]:
    """The innermost Python frame of each named thread in a py-spy dump (native frames,
    lines with a shared object in parentheses, are skipped), keyed by thread name."""
    out: dict[str, str] = {}
    name = None
    for line in spy_text.splitlines():
        m = _THREAD.match(line)
        if m:
            name = m.group(2)
            out.setdefault(name, f"({m.group(1)})")
            continue
        s = line.strip()
        if name and s and out[name].startswith("(") and " (" in s and ".py:" in s:
            func, _, where = s.partition(" (")
            out[name] = f"{func} {Path(where.rstrip(')')).name} {out[name]}"
            name = None
    return out


class Watcher:
    """Looks at the oldest query in flight; dumps when it is late."""

    def __init__(self, flood: Flood, daemon: Daemon, args: argparse.Namespace, outdir: Path, run: int):
        self.flood, self.daemon, self.args, self.outdir, self.run = flood, daemon, args, outdir, run
        self.dumps: list[str] = []
        self.where: dict[str, str] = {}
        self.status_ms: float | None = None
        #: (label, session) to ask for a status during the stall: a session of its own, and
        #: the flood's (its link may be what is stuck, not the worker)
        self.probes: list[tuple[str, Any]] = []
        self.zio: Any = None
        #: the telemetry the flood's session has received, (cycle, mode); None: no subscriber
        self.samples: list[tuple[int, str]] | None = None
        self.control_status_max = 0.0  #: [s] the slowest status over the control session
        self.max_lag = 0  #: most cycles the flood's session's telemetry was behind the loop
        self.lags: list[tuple[float, int]] = []  #: (s since the flood's start, lag) every 0.5 s
        self.status_polls: list[float] = []  #: --status-every: each status's latency over the flood's session
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._run, name="watcher", daemon=True),
            threading.Thread(target=self._lag, name="lag", daemon=True),
        ]
        if args.status_every > 0:
            self._threads.append(threading.Thread(target=self._poll, name="status-poll", daemon=True))

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=DUMP_TIMEOUT * 4)

    def _lag(self) -> None:
        """How far behind the loop the telemetry reaching the flood's session is: the
        backlog on that link that every reply to it waits behind."""
        if self.samples is None or not self.probes:
            return
        control = self.probes[0][1]
        while not self._stop.wait(0.5):
            t0 = time.monotonic()
            try:
                cycles = int(self.zio.command(control, "status", timeout=5.0).get("cycles", 0))
            except Exception:  # no answer: the dumps say why
                cycles = -1
            # a status is answered in Zenoh's callback, as a stop is: its latency over a
            # healthy session is how long a stop would have waited
            self.control_status_max = max(self.control_status_max, time.monotonic() - t0)
            if cycles < 0:
                continue
            last = self.samples[-1][0] if self.samples else 0
            lag = max(0, cycles - last)
            self.lags.append((round(time.monotonic() - self.flood.started, 2), lag))
            self.max_lag = max(self.max_lag, lag)

    def _poll(self) -> None:
        """A status every --status-every s over the flood's session (a dashboard polling)."""
        session = self.probes[1][1] if len(self.probes) > 1 else None
        if session is None:
            return
        while not self._stop.wait(self.args.status_every):
            t0 = time.monotonic()
            with contextlib.suppress(Exception):
                self.zio.command(session, "status", timeout=self.args.client_timeout)
            self.status_polls.append(time.monotonic() - t0)

    def _run(self) -> None:
        thresholds = [self.args.late, self.args.stall, 2 * self.args.stall]
        level = 0
        while not self._stop.wait(0.05):  # one dump past each threshold, the first time it is passed
            age = self.flood.oldest_in_flight()
            if level < len(thresholds) and age >= thresholds[level] and len(self.dumps) < self.args.dumps:
                self.dump(f"oldest query in flight {age:.2f} s")
                level += 1

    def dump(self, why: str) -> None:
        k = len(self.dumps) + 1
        path = self.outdir / f"run{self.run:03d}-dump{k}.txt"
        t0 = time.monotonic()
        gap = t0 - self.flood.last_reply()
        parts = [
            f"run {self.run}, dump {k}: {why}; {gap:.2f} s since the last reply; "
            f"{len(self.flood.in_flight)} queries in flight, {self.flood.sent} sent",
        ]
        targets = [
            ("service process", self.daemon.service_pid, False),
            ("loop process", self.daemon.pid, True),
        ]
        for label, pid, loop in targets:
            if not pid:
                continue
            parts.append(f"\n===== {label} {pid}: {_fds(pid)}")
            parts.append(_threads(pid))
            text = _stacks(pid, self.args.native, loop or self.args.nonblocking, not loop)
            parts.append(text)
            if k == 1 and not loop:
                self.where = top_frames(text)
            parts.append(_threads(pid))  # again after the dump: who moved
        if self.probes and self.zio is not None:
            answers: dict[str, str] = {}

            def probe(label: str, session: Any) -> None:
                t1 = time.monotonic()
                try:
                    st = self.zio.command(session, "status", timeout=5.0)
                    ms = (time.monotonic() - t1) * 1e3
                    keep = ("mode", "cycles", "requests_queued", "stalls", "missed", "telemetry")
                    answers[label] = f"answered in {ms:.0f} ms: " + json.dumps({x: st.get(x) for x in keep})
                except Exception as e:  # no answer: Zenoh's callback thread or this link is stuck
                    ms = (time.monotonic() - t1) * 1e3
                    answers[label] = f"NOT answered within {ms:.0f} ms: {type(e).__name__}"
                if label == "control session" and self.status_ms is None:
                    self.status_ms = ms

            probers = [
                threading.Thread(target=probe, args=(label, s_), daemon=True) for label, s_ in self.probes
            ]
            for t in probers:
                t.start()
            for t in probers:
                t.join(timeout=10)
            parts.append("\nstatus (answered in Zenoh's callback, not by the worker):")
            parts += [f"  over the {label}: {answers.get(label, 'no result')}" for label, _ in self.probes]
        parts.append(f"\n(dump took {time.monotonic() - t0:.2f} s)")
        path.write_text("\n".join(parts) + "\n")
        self.dumps.append(str(path))
        print(f"  run {self.run}: {why}: stacks in {path}", flush=True)


# --- one run -------------------------------------------------------------------------------


def _close(session: Any) -> None:
    t = threading.Thread(target=session.close, daemon=True)
    t.start()
    t.join(timeout=10)


def _open(zenoh: Any, zio: Any, endpoint: str, until: float) -> Any:
    last: Exception | None = None
    while time.monotonic() < until:
        try:
            return zenoh.open(zio.session_config(connect=[endpoint]))
        except Exception as e:  # the socket is not there yet
            last = e
            time.sleep(0.2)
    raise RuntimeError(f"no Zenoh session on {endpoint}: {last}")


def _wait_idle(zio: Any, control: Any, daemon: Daemon, until: float) -> dict[str, Any]:
    last: Any = None
    while time.monotonic() < until:
        if daemon.proc.poll() is not None:
            raise RuntimeError(f"the daemon exited {daemon.proc.returncode} before idle")
        try:
            st = zio.command(control, "status", timeout=2.0)
        except Exception as e:  # not serving yet
            last = e
            time.sleep(0.2)
            continue
        last = st.get("mode")
        if st.get("mode") == "fault":
            with contextlib.suppress(Exception):
                zio.command(control, "fault_reset", timeout=5.0)
        if st.get("mode") == "idle":
            return st
        time.sleep(0.2)
    raise RuntimeError(f"the daemon was not idle within the time left (last: {last})")


def _stopper(
    flood: Flood, zenoh: Any, zio: Any, daemon: Daemon, args: argparse.Namespace, res: RunResult
) -> None:
    while flood.sent < args.stop_after and time.monotonic() < flood.deadline:
        if not any(t.is_alive() for t in flood.threads):
            return
        time.sleep(0.002)
    if time.monotonic() >= flood.deadline:
        return
    paused = False
    try:
        if args.pause_loop > 0:
            os.kill(daemon.pid, signal.SIGSTOP)
            paused = True
            time.sleep(args.pause_loop)
        s = zenoh.open(zio.session_config(connect=[daemon.endpoint]))
        try:
            t0 = time.monotonic()
            r = zio.command(s, "stop", timeout=args.client_timeout)
            if paused:  # the stop reached the paused loop's mailbox: wake it now
                os.kill(daemon.pid, signal.SIGCONT)
                paused = False
            res.stop_latency_ms = (time.monotonic() - t0) * 1e3
            res.stop_ok = bool(r.get("ok"))
            res.stop_cycle = int(r.get("cycle", 0))
            if not res.stop_ok:
                res.errors.append(f"stop refused: {r}")
        finally:
            _close(s)
    except Exception as e:  # no daemon answered the stop: that is a stall of its own
        res.stop_ok = False
        res.errors.append(f"stop: {type(e).__name__}: {e}")
    finally:
        if paused:
            with contextlib.suppress(ProcessLookupError):
                os.kill(daemon.pid, signal.SIGCONT)


def _spin(stop: threading.Event) -> None:
    """Pure Python work that holds the GIL but for the interpreter's forced switches: a
    client process with something else to compute (a test process is rarely idle)."""
    while not stop.is_set():
        sum(range(500))


def _count(log: str) -> dict[str, int]:
    return {k: log.count(s) for k, s in TELLTALES.items()}


def one_run(n: int, args: argparse.Namespace, outdir: Path, budget_end: float) -> RunResult:
    import zenoh  # noqa: PLC0415

    from hpfc_hil.service import zenoh_io as zio  # noqa: PLC0415
    from hpfc_hil.service.telemetry import decode  # noqa: PLC0415

    res = RunResult(n)
    workdir = Path(tempfile.mkdtemp(prefix=f"hpfc-sfs-{n:03d}-"))
    res.workdir = str(workdir)
    end = min(budget_end, time.monotonic() + args.run_timeout)
    daemon = Daemon(workdir, args.source, args.daemon_output, args.daemon_args)
    res.loop_pid = daemon.pid
    sessions: list[Any] = []
    control = None
    watcher = None
    try:
        start_by = min(end, time.monotonic() + START_TIMEOUT)
        sock = daemon.runtime / "zenoh.sock"
        while not sock.exists():
            if daemon.proc.poll() is not None or time.monotonic() > start_by:
                res.status = "no start"
                res.errors.append(f"no socket; daemon exit code {daemon.proc.poll()}")
                return res
            time.sleep(0.1)
        control = _open(zenoh, zio, daemon.endpoint, start_by)
        try:
            st = _wait_idle(zio, control, daemon, start_by)
        except RuntimeError as e:
            res.status = "no start"
            res.errors.append(str(e))
            return res
        daemon.service_pid = res.service_pid = int(st.get("service", {}).get("pid", 0))
        sessions = [zenoh.open(zio.session_config(connect=[daemon.endpoint])) for _ in range(args.sessions)]
        samples: list[tuple[int, str]] = []
        if args.telemetry:
            cost = args.telemetry_cost / 1e3

            def keep(sample: Any) -> None:
                x = decode(bytes(sample.payload.to_bytes()))
                samples.append((x.cycle, x.mode))
                if cost:  # a client process that is slow to take its samples (starved)
                    time.sleep(cost)

            if args.telemetry_session:  # a session of its own: its backlog is on another link
                sessions.append(zenoh.open(zio.session_config(connect=[daemon.endpoint])))
                sessions[-1].declare_subscriber(zio.TELEMETRY_KEY, keep)
            else:  # on the flood's session, as the suite's test has it
                sessions[0].declare_subscriber(zio.TELEMETRY_KEY, keep)
        r = zio.command(sessions[0], "position", timeout=10.0)
        if not r.get("ok"):
            res.errors.append(f"position refused: {r}")
        flood_end = end - TERM_TIMEOUT - STOPPED_TIMEOUT  # room to finish the run within its time
        flood = Flood(zenoh, zio, sessions[: args.sessions], args, flood_end)
        watcher = Watcher(flood, daemon, args, outdir, n)
        watcher.probes = [("control session", control), ("flood's session", sessions[0])]
        watcher.zio = zio
        watcher.samples = samples if args.telemetry else None
        stopper = threading.Thread(
            target=_stopper, args=(flood, zenoh, zio, daemon, args, res), name="stopper", daemon=True
        )
        spin_stop = threading.Event()
        spinners = [
            threading.Thread(target=_spin, args=(spin_stop,), name=f"spin-{i}", daemon=True)
            for i in range(args.client_spin)
        ]
        for t in spinners:
            t.start()
        flood.start()
        watcher.start()
        stopper.start()
        finished = flood.join(flood_end + args.client_timeout * (args.window + 1))
        stopper.join(timeout=args.client_timeout + args.pause_loop + 5)
        spin_stop.set()
        watcher.stop()
        if not finished:
            res.errors.append("clients still waiting at the run's end")
        # figures
        res.requests = flood.sent
        res.replies = len(flood.latencies)
        res.accepted = len(flood.accepted_cycles)
        res.refused = flood.refused
        res.no_reply = flood.no_reply + len(flood.in_flight)
        res.flood_s = (flood.reply_times[-1] if flood.reply_times else flood.ended) - flood.started
        res.replies_per_s = res.replies / res.flood_s if res.flood_s > 0 else 0.0
        times = [flood.started, *flood.reply_times]
        res.longest_gap_s = max((b - a for a, b in itertools.pairwise(times)), default=0.0)
        res.slowest_reply_s = max(flood.latencies, default=0.0)
        res.oldest_in_flight_s = max(flood.oldest, flood.oldest_in_flight())
        res.late = sum(1 for x in flood.latencies if x > args.late) + flood.no_reply
        res.max_in_flight = flood.max_in_flight
        res.errors += flood.errors[:5]
        if res.stop_ok:
            res.accepted_after_stop = sum(1 for c in flood.accepted_cycles if c > res.stop_cycle)
        if args.telemetry and res.stop_ok:
            until = time.monotonic() + STOPPED_TIMEOUT
            while time.monotonic() < until:
                stopped = next((c for c, m in list(samples) if m == "stopped" and c > res.stop_cycle), None)
                if stopped is not None:
                    res.stopped_cycle = stopped
                    res.stopped_after_cycles = stopped - res.stop_cycle
                    after = [m for c, m in list(samples) if c >= stopped]
                    res.stop_held = bool(after) and set(after) == {"stopped"}
                    break
                time.sleep(0.1)
        with contextlib.suppress(Exception):
            res.final_status = {
                k: v
                for k, v in zio.command(control, "status", timeout=5.0).items()
                if k in ("mode", "cycles", "stalls", "missed", "longest_stall_cycles", "requests_dropped")
                or k == "telemetry"
            }
        res.stall = res.oldest_in_flight_s >= args.stall or res.no_reply > 0
        res.status = "STALL" if res.stall else ("late" if res.late else "ok")
        return res
    except (KeyboardInterrupt, TerminatedError):
        res.status = "interrupted"
        raise
    except Exception as e:  # the run failed in a way of its own: report it, go on with the next
        res.status = "error"
        res.errors.append(f"{type(e).__name__}: {e}")
        return res
    finally:
        if watcher is not None:
            watcher.stop()
            res.dumps, res.where, res.status_during_stall_ms = watcher.dumps, watcher.where, watcher.status_ms
            res.telemetry_received = len(watcher.samples or [])
            res.telemetry_max_lag, res.telemetry_lags = watcher.max_lag, watcher.lags
            res.status_polls = len(watcher.status_polls)
            res.control_status_max_s = watcher.control_status_max
            res.status_poll_max_s = max(watcher.status_polls, default=0.0)
        for s in sessions:
            _close(s)
        if control is not None:
            _close(control)
        res.daemon_rc = daemon.stop()
        log = daemon.log_text()
        res.telltales = _count(log)
        kept = outdir / f"run{n:03d}-daemon.log"
        with contextlib.suppress(OSError):
            kept.write_text(log)
        if not args.keep:
            shutil.rmtree(workdir, ignore_errors=True)


# --- the session ---------------------------------------------------------------------------


def table(results: list[RunResult]) -> str:
    head = (
        f"{'run':>3} {'result':<9} {'sent':>6} {'repl':>6} {'rep/s':>6} {'gap s':>6} {'slow s':>6} "
        f"{'late':>4} {'norep':>5} {'infl':>4} {'stop ms':>7} {'stopΔ':>5} {'acc>stop':>8} "
        f"{'lateV':>5} {'lag':>5} {'dumps':>5}  worker at (1st dump)"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        where = r.where.get("commands", "")
        lines.append(
            f"{r.run:>3} {r.status:<9.9} {r.requests:>6} {r.replies:>6} {r.replies_per_s:>6.0f} "
            f"{r.longest_gap_s:>6.2f} {r.slowest_reply_s:>6.2f} {r.late:>4} {r.no_reply:>5} "
            f"{r.max_in_flight:>4} {r.stop_latency_ms:>7.0f} "
            f"{'' if r.stopped_after_cycles is None else r.stopped_after_cycles:>5} "
            f"{r.accepted_after_stop:>8} {r.telltales.get('late_verdicts', 0):>5} "
            f"{r.telemetry_max_lag:>5} {len(r.dumps):>5}  {where[:60]}"
        )
    made = [r for r in results if r.status in ("ok", "late", "STALL")]
    stalls = sum(r.stall for r in made)
    lines.append("")
    lines.append(
        f"{len(made)} runs made, stall reproduced in {stalls} ({stalls / len(made):.0%}); "
        f"late replies in {sum(1 for r in made if r.late)}"
        if made
        else "no run made"
    )
    lines.append(
        "columns: gap = longest time between two replies; slow = slowest reply; late = replies "
        "later than --late, or none; norep = no reply within --client-timeout; infl = most "
        "queries in flight (>= the worker's queue depth); stopΔ = cycles from the stop's cycle "
        "to STOPPED in telemetry; acc>stop = motion accepted in a cycle after the stop's; "
        "lateV = 'verdict came after it timed out' in the daemon log; lag = most cycles the "
        "telemetry reaching the flood's session was behind the loop (the backlog its replies wait behind)"
    )
    return "\n".join(lines)


def _positive(kind: type, low: float, high: float):
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not a{'n integer' if kind is int else ' number'}"
            ) from None
        if not low <= v <= high:
            raise argparse.ArgumentTypeError(f"{v} is out of range; accepted: {low:g} to {high:g}")
        return v

    return parse


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="\n\n".join(__doc__.split("\n\n")[1:]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--runs", type=_positive(int, 1, 10000), default=5, help="runs to make (default 5)")
    ap.add_argument(
        "--busy", type=_positive(int, 0, 16), default=0, help="busy-loop processes meanwhile (default 0)"
    )
    ap.add_argument(
        "--seconds",
        type=_positive(float, 10, 48 * 3600),
        default=900.0,
        help="wall-time budget of the whole session [s] (default 900); no run starts past it",
    )
    ap.add_argument(
        "--run-timeout",
        type=_positive(float, 30, 7200),
        default=300.0,
        help="longest one run may take [s] (default 300)",
    )
    ap.add_argument("--clients", type=_positive(int, 1, 64), default=3, help="client threads (default 3)")
    ap.add_argument(
        "--sessions", type=_positive(int, 1, 64), default=1, help="Zenoh sessions they share (default 1)"
    )
    ap.add_argument(
        "--window",
        type=_positive(int, 1, 256),
        default=1,
        help="queries each client keeps in flight (default 1: it waits for each reply)",
    )
    ap.add_argument(
        "--requests", type=_positive(int, 1, 10**7), default=10000, help="ref_joint requests in all (10000)"
    )
    ap.add_argument(
        "--stop-after",
        type=_positive(int, 0, 10**7),
        default=None,
        help="send the stop after this many requests (default: half of --requests)",
    )
    ap.add_argument(
        "--late",
        type=_positive(float, 0.05, 3600),
        default=2.0,
        help="a query in flight longer than this is late: first dump [s] (default 2)",
    )
    ap.add_argument(
        "--stall",
        type=_positive(float, 0.1, 3600),
        default=None,
        help="a query in flight longer than this is the stall: second dump [s] (default --client-timeout)",
    )
    ap.add_argument(
        "--client-timeout",
        type=_positive(float, 0.1, 600),
        default=10.0,
        help="each query's Zenoh timeout [s] (default 10, the suite's test's)",
    )
    ap.add_argument(
        "--pause-loop",
        type=_positive(float, 0, 60),
        default=0.0,
        help="SIGSTOP the loop's process this long before the stop, SIGCONT after its reply [s]",
    )
    ap.add_argument(
        "--no-telemetry",
        dest="telemetry",
        action="store_false",
        help="no telemetry subscriber in the clients' session (the test has one)",
    )
    ap.add_argument(
        "--telemetry-session",
        action="store_true",
        help="the telemetry subscriber on a session of its own, not on the flood's",
    )
    ap.add_argument(
        "--telemetry-cost",
        type=_positive(float, 0, 1000),
        default=0.0,
        help="the telemetry callback sleeps this long per sample [ms]: a client slow to read (default 0)",
    )
    ap.add_argument(
        "--client-spin",
        type=_positive(int, 0, 8),
        default=0,
        help="threads of pure Python work in the clients' process meanwhile (default 0)",
    )
    ap.add_argument(
        "--status-every",
        type=_positive(float, 0, 60),
        default=0.0,
        help="one more client asks status over the flood's session this often [s] (0: none)",
    )
    ap.add_argument(
        "--daemon-output",
        choices=("pipe", "file"),
        default="pipe",
        help="the daemon's stdout/stderr: a pipe drained by a thread here, as the suite does "
        "(default), or a file",
    )
    ap.add_argument("--dumps", type=_positive(int, 0, 100), default=3, help="most dumps per run (default 3)")
    ap.add_argument("--native", action="store_true", help="py-spy --native: Rust and C frames too")
    ap.add_argument(
        "--nonblocking", action="store_true", help="py-spy --nonblocking for the service process too"
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="directory for dumps, daemon logs and results.json (default: a new one under /tmp)",
    )
    ap.add_argument("--json", type=Path, default=None, help="also write every figure here")
    ap.add_argument("--keep", action="store_true", help="keep each run's temporary directory")
    ap.add_argument(
        "--source",
        type=Path,
        default=REPO,
        help="checkout whose hpfc_hil the daemon and the clients run (default: this one)",
    )
    ap.add_argument(
        "--daemon-arg",
        dest="daemon_args",
        action="append",
        default=[],
        metavar="ARG",
        help="one more argument for `hpfc daemon --sim` (repeatable), e.g. --daemon-arg=-v",
    )
    args = ap.parse_args(argv)
    if args.stop_after is None:
        args.stop_after = args.requests // 2
    if args.stall is None:
        args.stall = args.client_timeout
    if args.stall < args.late:
        ap.error(f"--stall {args.stall:g} is below --late {args.late:g}")
    if args.stop_after > args.requests:
        ap.error(f"--stop-after {args.stop_after} is beyond --requests {args.requests}")
    args.source = args.source.resolve()
    cli = args.source / "hpfc_hil"
    if not ((cli / "cli" / "__init__.py").is_file() or (cli / "cli.py").is_file()):  # an older tree: cli.py
        ap.error(f"--source {args.source}: no hpfc_hil/cli/__init__.py (or hpfc_hil/cli.py) there")
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        ap.error(f"--out {args.out}: not a directory")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if str(args.source) not in sys.path:
        sys.path.insert(0, str(args.source))
    signal.signal(signal.SIGTERM, _on_sigterm)
    outdir = args.out or Path(tempfile.mkdtemp(prefix="hpfc-stop-flood-"))
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"stop_flood_stress: --out {outdir}: {e.strerror or e}", file=sys.stderr)
        return 2
    if not _tool("py-spy") and not shutil.which("gdb"):
        print("stop_flood_stress: neither py-spy nor gdb: late replies get no stacks", file=sys.stderr)
    t0 = time.monotonic()
    budget_end = t0 + args.seconds
    results: list[RunResult] = []
    print(
        f"stop_flood_stress: {args.runs} runs, {args.busy} busy processes, {args.clients} clients on "
        f"{args.sessions} session(s), window {args.window}, {args.requests} requests, stop after "
        f"{args.stop_after}; source {args.source}; output in {outdir}",
        flush=True,
    )
    code = 0
    busy_pids: list[int] = []
    try:
        for _ in range(args.busy):
            busy = GROUPS.start(
                ["sh", "-c", "while :; do :; done"],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            busy_pids.append(busy.pid)
        for n in range(1, args.runs + 1):
            if budget_end - time.monotonic() < 60:
                print(f"  the budget of {args.seconds:g} s is spent: {n - 1} runs made", flush=True)
                break
            r = one_run(n, args, outdir, budget_end)
            results.append(r)
            print(
                f"  run {n}: {r.status}: {r.replies}/{r.requests} replies, {r.replies_per_s:.0f}/s, "
                f"longest gap {r.longest_gap_s:.2f} s, slowest {r.slowest_reply_s:.2f} s, "
                f"no reply {r.no_reply}, stop {r.stop_ok} in {r.stop_latency_ms:.0f} ms"
                + (f"; {'; '.join(r.errors[:3])}" if r.errors else ""),
                flush=True,
            )
    except (KeyboardInterrupt, TerminatedError) as e:
        print(f"\nstop_flood_stress: interrupted ({type(e).__name__}); killing what was started", flush=True)
        code = 130
    finally:
        GROUPS.kill_all()
    print()
    print(table(results))
    data = {
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "wall_s": time.monotonic() - t0,
        "busy_pids": busy_pids,
        "runs": [asdict(r) for r in results],
    }
    for path in filter(None, [outdir / "results.json", args.json]):
        try:
            path.write_text(json.dumps(data, indent=1))
        except OSError as e:
            print(f"stop_flood_stress: {path}: {e.strerror or e}", file=sys.stderr)
    print(f"\ndumps, daemon logs and results.json in {outdir}")
    if code:
        return code
    if not any(r.status in ("ok", "late", "STALL") for r in results):
        return 3
    return 1 if any(r.stall for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
