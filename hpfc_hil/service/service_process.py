"""The daemon's service process: Zenoh, command parsing and validation, status and
telemetry publishing — everything but the loop (docs/architecture.md, "The two
processes"). Started by the loop's process (:mod:`hpfc_hil.service.service_spawner`) as
``python -m hpfc_hil.service.service_process`` with its spec as JSON on stdin.

What it does, in order:

1. attach to the loop process's segments (telemetry ring, status block, mailbox);
2. open the Zenoh session (the port is bound here: a port that is taken ends this
   process with exit code 6 before the loop process touches a drive);
3. write ``ready`` on stdout — the loop process waits for it (bounded) before bring-up;
4. once the loop has written its first status, declare the command queryables
   (:class:`~hpfc_hil.service.zenoh_io.CommandServer` with a :class:`MailboxTarget`),
   publish the status at 10 Hz and every telemetry sample the loop wrote;
5. watch the loop's process: when it ends (its pid is no longer this process's parent,
   or its segments are gone), log it, publish a last status saying so, and exit 8.
   systemd sees the main process gone (or its watchdog silent) and acts.

SIGTERM / SIGINT: close the session, exit 0.

Exit codes (hpfc_hil.errors.EXIT_TABLE): 0, 3, 6, 8. What each means, there: 3 the
spec or the segments are not what was expected, 8 the loop's process ended.
"""

from __future__ import annotations

import contextlib
import os

# first, before the imports below take their time: only the loop thread is real-time,
# whatever policy this process was started with (the loop process's thread that started it);
# sched_other.become_sched_other() does the same, but a call here would not be an import
with contextlib.suppress(OSError, AttributeError):
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))

import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from hpfc_hil.errors import EXIT_CONFIG, EXIT_LOOP_GONE, EXIT_OK, EXIT_ZENOH
from hpfc_hil.loop.requests import BY_COMMAND, RequestKind
from hpfc_hil.service import access, commands, endpoints
from hpfc_hil.service.loop_channels import ChannelNames
from hpfc_hil.service.shm_mailbox import MailboxClient
from hpfc_hil.service.shm_ring import ShmLayoutError, ShmRing
from hpfc_hil.service.status_block import STALE_AFTER, StatusReader

log = logging.getLogger("hpfc_hil.service.service_process")  # __main__ when run with -m

EXIT_SPEC = EXIT_CONFIG  #: the spec on stdin is not one
#: s the loop has to take a request (it looks every ms; a loaded VM stalls it for seconds);
#: a request it takes later is answered "expired" and not applied
VERDICT_TIMEOUT = 4.0
GRACE = 0.5  #: s more to collect a verdict posted right at the deadline
RECOVERY_TIMEOUT = 30.0  #: s a fault_reset may wait (a bus recovery: bring-up again)
STOP_CONFIRM = 0.05  #: s a stop's reply waits for the loop to report it has seen it


def _err(msg: str) -> dict[str, Any]:
    return {"ok": False, "error": msg}


class MailboxTarget:
    """Commands for the loop in the other process: parsed and checked here (everything
    that needs no loop state), then through the mailbox; a stop through the control word,
    never behind a request that waits for its verdict."""

    def __init__(
        self,
        mailbox: MailboxClient,
        status: StatusReader,
        telemetry: ShmRing,
        controller: str,
        has_pfc: bool,
        service_info: dict[str, Any] | None = None,
    ):
        self.mailbox, self.reader, self.telemetry = mailbox, status, telemetry
        self.controller, self.has_pfc = controller, has_pfc
        self.published = 0  #: telemetry samples this process put on Zenoh
        self.service_info = service_info or {}
        self.loop_gone = ""  #: why the loop is gone, once it is
        self._request_lock = threading.Lock()
        self._stop_lock = threading.Lock()

    def status(self) -> dict[str, Any]:
        st = self.reader.read()
        if st is None:
            st = {"mode": "starting", "fault": "", "causes": [], "fault_kinds": [], "cycles": 0}
        st["telemetry"] = {
            "queued": st.pop("_telemetry_written", 0),
            "published": self.published,
            "dropped": self.telemetry.dropped,
        }
        st["loop_pid"] = st.pop("_loop_pid", 0)
        st["stops_seen"] = st.pop("_stops_seen", 0)
        st["stale"] = st.get("status_age_s", 0.0) > STALE_AFTER
        st["service"] = dict(self.service_info, pid=os.getpid())
        if self.loop_gone:
            st["loop_alive"] = False
            st["error"] = self.loop_gone
        return st

    def stop_count(self) -> int:
        """The stops this service has sent (the control word's count): taken when a
        command arrives, so that a stop sent after it cancels it wherever it waits."""
        return self.mailbox.stops_sent

    def handle(self, name: str, payload: bytes | str | None, stops: int | None = None) -> dict[str, Any]:
        if stops is not None and stops < self.mailbox.stops_sent and name not in commands.NEVER_CANCELLED:
            return commands.cancelled(name)
        return commands.guarded(name, lambda: self._handle(name, payload, stops))

    def _handle(self, name: str, payload: bytes | str | None, stops: int | None) -> dict[str, Any]:
        try:
            d = commands.parse(name, payload)
            if name == commands.STATUS:
                return {"ok": True, **self.status()}
            kind: RequestKind = BY_COMMAND[name].kind  # parse took a command of the table
            if kind == RequestKind.TREF:
                values = commands.t_ref_of(self.controller, self.has_pfc, d)
            else:
                values = commands.request_of(name, d).values
        except ValueError as e:
            return _err(str(e))
        if self.loop_gone:
            return _err(f"{name}: {self.loop_gone}")
        if kind == RequestKind.STOP:
            return self._stop()
        timeout = RECOVERY_TIMEOUT if kind == RequestKind.FAULT_RESET else VERDICT_TIMEOUT + GRACE
        with self._request_lock:
            return self._request(name, kind, values, timeout, stops)

    def _stop(self) -> dict[str, Any]:
        """The control word, then a short bounded wait for the loop to report the stop seen
        (it acts at its next cycle boundary whether or not anyone waits)."""
        before = self.reader.read()
        cycle = before["cycles"] if before else 0  # the count when it was sent (as in-process)
        with self._stop_lock:
            self.mailbox.stop()
            want = self.mailbox.stops_sent
        end = time.monotonic() + STOP_CONFIRM
        while True:
            st = self.reader.read()
            if st is not None and st["_stops_seen"] >= want:
                # seen at the boundary of cycle seen_in_cycle, applied by it
                return {"ok": True, "cycle": cycle, "confirmed": True, "seen_in_cycle": st["cycles"]}
            if time.monotonic() >= end:
                return {
                    "ok": True,
                    "cycle": cycle,
                    "confirmed": False,
                    "note": f"the loop has not reported it within {STOP_CONFIRM * 1e3:g} ms (stalled, or "
                    "bringing the bus up); it acts on it at its next cycle boundary: look at status",
                }
            time.sleep(0.0005)

    def _request(
        self, name: str, kind: RequestKind, values: tuple[float, ...], timeout: float, stops: int | None
    ) -> dict[str, Any]:
        mb = self.mailbox
        if stops is not None and stops < mb.stops_sent:  # a stop overtook it while it waited for the lock
            return commands.cancelled(name)
        seq = mb.submit(kind, values, timeout=VERDICT_TIMEOUT, stops=stops)
        if seq is None:
            return _err(f"{name}: the loop has {mb.requests.capacity} requests waiting; try again")
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for v in mb.collect():
                if v.seq == seq:
                    if not v.ok:
                        return _err(v.message)
                    return {"ok": True} if kind == RequestKind.TREF else {"ok": True, "cycle": v.cycle}
                log.warning("verdict for request %d came after it timed out: %s", v.seq, v.message or "ok")
            if self.loop_gone:
                return _err(f"{name}: {self.loop_gone}")
            time.sleep(0.0005)
        if kind == RequestKind.FAULT_RESET:
            return _err(f"{name}: the bus recovery gave no verdict within {timeout:g} s; look at status")
        return _err(f"{name}: the loop did not take it within {VERDICT_TIMEOUT:g} s (stalled?); not applied")


class _TelemetryPump:
    """Every sample the loop wrote, onto Zenoh, oldest first (a thread)."""

    def __init__(self, target: MailboxTarget, publish):
        self.target, self.publish = target, publish
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, name="telemetry", daemon=True)

    def start(self) -> _TelemetryPump:
        self._t.start()
        return self

    def _run(self) -> None:
        ring = self.target.telemetry
        while not self._stop.is_set():
            batch = ring.drain(1000)
            for rec in batch:
                self.publish(rec)
            self.target.published += len(batch)
            if not batch:
                self._stop.wait(0.002)

    def stop(self) -> None:
        self._stop.set()
        self._t.join(timeout=5)


def _loop_gone(parent: int, mailbox: MailboxClient) -> str:
    if os.getppid() != parent:
        return f"the loop process (pid {parent}) has ended; its drives stop on their RPDO/heartbeat watchdogs"
    if mailbox.stale():
        return f"the loop process (pid {parent}) made its channels again or removed them"
    return ""


def serve(spec: dict[str, Any], ready) -> int:
    """Steps 1–5 of the module docstring; ``ready()`` is called once the session is open."""
    import zenoh  # noqa: PLC0415

    from hpfc_hil.service.zenoh_io import (  # noqa: PLC0415
        RX_MAX_MESSAGE,
        CommandServer,
        error_text,
        session_config,
    )

    try:
        names = ChannelNames.from_dict(spec["names"])
        parent = int(spec["loop_pid"])
        mailbox = MailboxClient.attach(names.mailbox)
        reader = StatusReader(names.status)
        ring = ShmRing.attach(names.telemetry, start="newest")
    except (KeyError, TypeError, ValueError, FileNotFoundError, ShmLayoutError) as e:
        log.error("service process: the spec or the loop's segments are not usable: %s", e)
        return EXIT_SPEC
    target = MailboxTarget(
        mailbox,
        reader,
        ring,
        spec.get("controller", "?"),
        bool(spec.get("has_pfc")),
        {"generation": spec.get("generation", 0)},
    )
    listen = list(spec["listen"])
    roles = None
    try:
        cfg = session_config(listen=listen, path=spec.get("zenoh_config"))
        cfg.insert_json5("transport/link/rx/max_message_size", str(RX_MAX_MESSAGE))
        if spec.get("auth_dir"):
            roles = access.load_roles(Path(spec["auth_dir"]))
            access.apply_server(cfg, Path(spec["auth_dir"]), roles)
    except access.AccessError as e:
        log.error("service process: auth_dir: %s", e)
        return EXIT_SPEC
    except Exception as e:  # zenoh.ZError: the file is not a Zenoh config
        log.error("zenoh: the config is refused: %s; no drive was touched", error_text(e))
        return EXIT_ZENOH
    # every start checks again what the daemon checked at its own: a restart reads the
    # Zenoh config and auth_dir anew, and an edit since must not open an unchecked endpoint
    problem = endpoints.exposure_problem(listen, cfg)
    if problem:
        log.error("service process: config: zenoh: %s; not started", problem)
        return EXIT_SPEC
    umask = os.umask(endpoints.session_umask(listen))  # the socket is never born wider than 0660/0600
    try:
        session = zenoh.open(cfg)
    except Exception as e:  # zenoh.ZError: port taken, endpoint refused, bad config file
        log.error(
            "zenoh: the session cannot open on %s: %s; no drive was touched", ", ".join(listen), error_text(e)
        )
        return EXIT_ZENOH
    finally:
        os.umask(umask)
    try:
        for endpoint in listen:
            endpoints.restrict_socket(endpoint)  # 0660 in a directory its group may enter, else 0600
    except endpoints.EndpointError as e:
        log.error("zenoh: %s; no drive was touched", e)
        session.close()
        return EXIT_ZENOH
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    server = pump = None
    try:
        ready()
        while not stop.is_set() and reader.block.writes == 0:  # the loop has not run a cycle yet
            if _loop_gone(parent, mailbox):
                break
            stop.wait(0.01)
        why = ""
        if not stop.is_set():
            server = CommandServer(session, target, access.queryable_keys(roles), roles).start()
            pump = _TelemetryPump(target, server.publish_telemetry).start()
            log.info("service process %d: serving hpfc/cmd/* on %s", os.getpid(), ", ".join(listen))
        while not stop.is_set():
            why = _loop_gone(parent, mailbox)
            if why:
                break
            stop.wait(0.1)
        if why:
            target.loop_gone = why
            log.error("service process: %s; exiting", why)
            with contextlib.suppress(Exception):
                session.put("hpfc/status", json.dumps(target.status()))
            return EXIT_LOOP_GONE
        return EXIT_OK
    finally:
        if pump is not None:
            pump.stop()
        if server is not None:
            server.close()
        session.close()
        for seg in (mailbox, reader, ring):
            with contextlib.suppress(Exception):
                seg.close()


def main() -> int:
    try:
        spec = json.loads(sys.stdin.read())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        print(f"hpfc service process: the spec on stdin is not JSON: {e}", file=sys.stderr)
        return EXIT_SPEC
    logging.basicConfig(
        level=int(spec.get("log_level", logging.INFO)),
        format="%(levelname)s %(name)s[service %(process)d]: %(message)s",
    )
    out = sys.stdout

    def ready() -> None:
        out.write("ready\n")
        out.flush()
        devnull = os.open(os.devnull, os.O_WRONLY)  # nothing else goes to the loop's pipe
        os.dup2(devnull, 1)
        os.close(devnull)

    return serve(spec, ready)


if __name__ == "__main__":
    sys.exit(main())
