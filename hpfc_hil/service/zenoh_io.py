"""Zenoh sessions for the daemon and its clients: loopback by default, multicast scouting
always off, explicit endpoints.

* :class:`CommandServer` — queryables ``hpfc/cmd/<name>``; each query is answered by a
  *target*: :class:`hpfc_hil.service.commands.InProcessTarget` (a loop in this process:
  tests, tools) or :class:`hpfc_hil.service.service_process.MailboxTarget` (the daemon's
  service process, through shared memory). Validation happens there; the loop is never
  made to wait: accepted requests are queued for the next cycle boundary;
* telemetry samples on ``hpfc/telemetry`` (binary, :mod:`hpfc_hil.service.telemetry`), status
  JSON on ``hpfc/status`` at 10 Hz;
* :func:`command` — the client side: zero replies is an error, never a silent success.
"""

from __future__ import annotations

import json
import logging
import queue
import re
import threading
from pathlib import Path

import zenoh

from hpfc_hil.config import default_config_dir
from hpfc_hil.service.access import command_key, parse_key

log = logging.getLogger(__name__)
audit = logging.getLogger("hpfc.audit")  #: every command and its verdict

CMD_PREFIX = "hpfc/cmd"
TELEMETRY_KEY = "hpfc/telemetry"
STATUS_KEY = "hpfc/status"
AUDIT_KEY = "hpfc/audit"  #: accepted commands, JSON {command, from, cycle}: the dashboard's text log
#: the largest message the daemon's session takes off a link [bytes] (Zenoh's
#: ``transport/link/rx/max_message_size``, default 1 GiB): a bigger one is dropped by
#: Zenoh before it is put together, so a hostile payload never costs the daemon its size
RX_MAX_MESSAGE = 65536


def error_text(e: Exception) -> str:
    """Zenoh's error text on one line, without the Rust source locations it appends."""
    return re.sub(r"\s+at \S+\.rs:\d+\.?", "", " ".join(str(e).split())).strip() or type(e).__name__


def _err(msg: str) -> dict:
    return {"ok": False, "error": msg}


class NoDaemonError(RuntimeError):
    """No daemon answered a command."""


def session_config(
    listen: list[str] | None = None, connect: list[str] | None = None, path: Path | None = None
) -> zenoh.Config:
    """``config/zenoh.json5`` (or ``path``) with the endpoints overridden; scouting off."""
    cfg = zenoh.Config.from_file(str(path or default_config_dir() / "zenoh.json5"))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if listen is not None:
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
    if connect is not None:
        cfg.insert_json5("listen/endpoints", "[]")
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg


class CommandServer:
    """``target``: ``handle(name, payload, stops) -> dict`` (never raises), ``status() ->
    dict`` and ``stop_count() -> int`` (the stops it has sent).

    Zenoh runs the callbacks of one client connection one at a time, so a request that
    waits for its verdict (up to seconds: a bus recovery) would hold every later query
    of that client behind it — a ``stop`` too. So only ``stop`` and ``status`` are
    answered in Zenoh's callback; every other command goes to a worker thread, in order,
    and is answered from there (at most :data:`PENDING` waiting: beyond, "busy").

    A stop outranks everything in flight: each command takes the target's stop count when
    its query arrives (in Zenoh's callback, before any queue here) and hands it to the
    target, which answers "cancelled" to one a stop has overtaken in this queue, and hands
    it on, so that the loop cancels it too if the stop overtakes it further down (the
    ring, the boundary)."""

    IMMEDIATE = frozenset({"stop", "status"})
    PENDING = 64

    def __init__(self, session: zenoh.Session, target, keys: list[str] | None = None, roles=None):
        """``keys``: the queryables to declare (:func:`hpfc_hil.service.access.queryable_keys`;
        default ``hpfc/cmd/*``); ``roles``: who is who, for the audit log."""
        from hpfc_hil.service.commands import MAX_PAYLOAD  # noqa: PLC0415 - server code: not for clients

        self.max_payload = MAX_PAYLOAD  #: bytes; a larger payload is refused before it is copied
        self.target = target
        self.session = session
        self.roles = roles
        self._work: queue.Queue = queue.Queue(self.PENDING)
        self._queryables = [
            session.declare_queryable(k, self._on_query) for k in (keys or [f"{CMD_PREFIX}/*"])
        ]
        # below the replies' priority (a query's: DATA), and dropped rather than waited for:
        # a client slow to read its 1 kHz telemetry fills its link's queue, and a reply
        # queued behind it would block query.reply() — in the worker, or in the one callback
        # thread that answers stop and status for every client — until Zenoh closes the
        # link after 5 s (tools/stop_flood_stress.py --telemetry-cost reproduces it)
        low = {"priority": zenoh.Priority.DATA_LOW, "congestion_control": zenoh.CongestionControl.DROP}
        self._status_pub = session.declare_publisher(STATUS_KEY, **low)
        self._telemetry_pub = session.declare_publisher(TELEMETRY_KEY, **low)
        self._audit_pub = session.declare_publisher(AUDIT_KEY, **low)
        self._stop = threading.Event()
        self._status_thread = threading.Thread(target=self._status_loop, name="status", daemon=True)
        self._worker = threading.Thread(target=self._work_loop, name="commands", daemon=True)

    def _on_query(self, query: zenoh.Query) -> None:
        """Every query gets one reply; nothing raised here reaches Zenoh's thread."""
        try:
            stops = self.target.stop_count()  # before anything else: what this command came after
            name, _user = parse_key(str(query.key_expr))
            size = len(query.payload) if query.payload is not None else 0
            if size > self.max_payload:  # refused before it is copied out of Zenoh's buffer
                reply = _err(f"{name}: the payload is {size} bytes; accepted: at most {self.max_payload}")
                self._audit(query, name, reply)
                self._reply(query, reply)
                return
            payload = query.payload.to_bytes() if query.payload is not None else None
        except Exception as e:  # reading the query failed
            log.exception("query on %s", query.key_expr)
            self._reply(
                query, {"ok": False, "error": f"internal error reading the query ({type(e).__name__})"}
            )
            return
        if name in self.IMMEDIATE:
            reply = self.target.handle(name, payload, stops)
            self._audit(query, name, reply)
            self._reply(query, reply)
            return
        try:
            self._work.put_nowait((query, name, payload, stops))
        except queue.Full:
            self._reply(
                query, {"ok": False, "error": f"{name}: {self.PENDING} commands are waiting; try again"}
            )

    def _work_loop(self) -> None:
        while not self._stop.is_set():
            try:
                query, name, payload, stops = self._work.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                reply = self.target.handle(name, payload, stops)  # cancelled there if a stop overtook it
                self._audit(query, name, reply)
                self._reply(query, reply, final=True)
            except Exception:  # a bug of ours: the worker must go on serving
                log.exception("command %s", name)
            finally:
                del query  # no reference kept until the next command

    def _audit(self, query: zenoh.Query, name: str, reply: dict) -> None:
        """One line per command that can change something (not ``status``): who (the
        client's Zenoh id where its query carries one; on the local socket every client
        is of the daemon's user or its group), what, and the verdict."""
        if name == "status":
            return
        _name, user = parse_key(str(query.key_expr))
        if user is not None:  # the ACL let only this user use keys ending in its name
            role = self.roles.role_of(user) if self.roles is not None else None
            who = f"{user} ({role or 'no role'})"
        else:
            who = "a client"
        try:
            info = query.source_info
            if info is not None and info.source_id is not None:
                who += f", zid {info.source_id.zid}"
        except Exception:  # this Zenoh gives no source
            pass
        verdict = (
            (f"accepted (cycle {reply['cycle']})" if reply.get("ok") and "cycle" in reply else "accepted")
            if reply.get("ok")
            else f"refused: {reply.get('error', '?')}"
        )
        audit.info("%s from %s on %s: %s", name, who, query.key_expr, verdict)
        if reply.get("ok"):
            try:
                self._audit_pub.put(json.dumps({"command": name, "from": who, "cycle": reply.get("cycle")}))
            except Exception:  # the session is closing
                log.debug("audit not published", exc_info=True)

    @staticmethod
    def _reply(query: zenoh.Query, reply: dict, final: bool = False) -> None:
        """``final`` (the worker's replies, after Zenoh's callback has returned): finalise
        the query now, so that the client's get() ends here and not when the object is
        collected. In the callback Zenoh finalises it itself on return."""
        try:
            query.reply(query.key_expr, json.dumps(reply))
        except Exception:  # the client went away
            log.warning("reply to %s not sent", query.key_expr, exc_info=True)
        finally:
            if final:
                try:
                    query.drop()
                except Exception:
                    log.debug("query %s already finalised", query.key_expr, exc_info=True)

    def publish_telemetry(self, data: bytes) -> None:
        self._telemetry_pub.put(data)

    def _status_loop(self) -> None:
        while not self._stop.wait(0.1):
            self._status_pub.put(json.dumps(self.target.status()))

    def start(self) -> CommandServer:
        self._status_thread.start()
        self._worker.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._status_thread.join(timeout=2)
        for q in self._queryables:
            q.undeclare()
        self._worker.join(timeout=5)  # it finishes the command in hand (bounded by its timeout)


def command(
    session: zenoh.Session,
    name: str,
    payload: dict | None = None,
    timeout: float = 2.0,
    user: str | None = None,
) -> dict:
    """Send one command (as ``user`` where the daemon has roles); raise
    :class:`NoDaemonError` if nobody answers."""
    body = json.dumps(payload or {})
    key = command_key(name, user)
    replies = list(session.get(key, payload=body, timeout=timeout))
    for r in replies:
        if r.ok is not None:
            return json.loads(r.ok.payload.to_string())
    who = f"user {user!r}" if user else "this client (no credentials)"
    raise NoDaemonError(
        f"no daemon answered {key} within {timeout:g} s: no daemon there, or {who} is not authorised "
        "for it (Zenoh drops a query its access control denies without a reply)"
    )
