"""Operator commands: JSON in, JSON ``{ok, error, ...}`` out, validated before anything
changes. Served over Zenoh as ``hpfc/cmd/<name>`` (see :mod:`hpfc_hil.service.zenoh_io`).

| name | payload | effect |
|---|---|---|
| status | — | mode, fault (its reason, causes and kinds), loop and telemetry counters |
| position | — | joint move to q0_ref |
| ref | ``{"x": m, "y": m, "phi": rad}`` | workspace reference (hold, or y/φ in force mode) |
| ref_joint | ``{"q": [q1, q2, q3]}`` | joint reference [rad] |
| force_on | ``{"fx": N}`` | force control on x from a settled position |
| force_off | — | back to a workspace hold |
| tref | ``{"t_ref": [s, s, s]}`` | PFC target response times (proposed controller) |
| stop | — | torque off; latched: every motion request (and tref) is refused until resume |
| resume | — | clears a stop; the arm stays at zero torque (idle) until a new ``position`` |
| fault_reset | — | fault → idle, once the cause is gone (after a bus fault: bring-up again first) |

Every command but ``status`` is a request for the loop: its name, payload fields and how
they are read are in :data:`hpfc_hil.loop.requests.SPECS`.

A command that is refused changes nothing, and its ``error`` says what was wrong and what
is accepted. Accepted requests take effect at the next cycle boundary; the reply of a
request for the supervisor carries ``cycle``, the loop's cycle count when it was accepted.

Every payload gets a reply, whatever it holds: a payload over :data:`MAX_PAYLOAD` bytes,
one that is not UTF-8 or nests too deep, a number too large for a float, and any
exception of a handler become an error reply (the last also logged with its traceback).
No handler does work that grows with its input: ``tref`` accepts exactly the config's
range and designs the PFCs in O(n) (:func:`hpfc_hil.control.pfc.forced_response`), off
the loop, which only swaps the designs in at a cycle boundary.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from typing import Any

from hpfc_hil.config.controller import T_REF_MAX, T_REF_MIN
from hpfc_hil.loop.requests import BY_COMMAND, Request, RequestKind, command_of, vector
from hpfc_hil.service.recovery import needs_bus_recovery
from hpfc_hil.service.shm_mailbox import CANCELLED

log = logging.getLogger(__name__)

#: the largest payload a command is read from [bytes]; the longest valid one is ~100
MAX_PAYLOAD = 4096

STATUS = "status"  #: the one command that is no request: answered without the loop
#: every command and the fields of its payload, in the order of the table above
FIELDS: dict[str, tuple[str, ...]] = {STATUS: (), **{name: s.fields for name, s in BY_COMMAND.items()}}
#: commands a stop sent before them does not cancel: the stop itself, and status
NEVER_CANCELLED = frozenset({STATUS, command_of(RequestKind.STOP)})
#: the commands that are requests for the supervisor, by name
SUPERVISOR_COMMANDS = {name: s for name, s in BY_COMMAND.items() if s.supervisor}


def _err(msg: str) -> dict[str, Any]:
    return {"ok": False, "error": msg}


def guarded(name: str, handler: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """``handler()``'s reply, or, if it raised (a bug of ours), an error reply naming the
    exception: the client always gets an answer, the daemon's log the traceback."""
    try:
        return handler()
    except Exception as e:
        log.exception("command %r: internal error", name)
        return _err(f"{name}: internal error ({type(e).__name__}: {str(e)[:200]}); see the daemon's log")


def parse(name: str, payload: bytes | str | None) -> dict[str, Any]:
    """The payload as a dict with exactly the command's fields; ValueError says why not."""
    if name not in FIELDS:
        raise ValueError(f"unknown command {name!r}; accepted: {', '.join(FIELDS)}")
    if isinstance(payload, str):  # in-process callers: the limit is in UTF-8 bytes all the same
        try:
            payload = payload.encode()
        except UnicodeEncodeError as e:
            raise ValueError(f"{name}: the payload is not UTF-8 (character {e.start})") from None
    size = len(payload) if payload is not None else 0  # pragma: no mutate (equivalent: 0 or 1 <= MAX_PAYLOAD)
    if size > MAX_PAYLOAD:
        raise ValueError(f"{name}: the payload is {size} bytes; accepted: at most {MAX_PAYLOAD}")
    try:
        text = payload.decode() if payload is not None else ""
    except UnicodeDecodeError as e:
        raise ValueError(f"{name}: the payload is not UTF-8 (byte {e.start})") from None
    try:
        data = json.loads(text) if text.strip() else {}
    except json.JSONDecodeError as e:
        raise ValueError(f"{name}: the payload is not JSON ({e.msg} at character {e.pos})") from None
    except RecursionError:
        raise ValueError(f"{name}: the payload nests too deep; accepted: a flat JSON object") from None
    if not isinstance(data, dict):
        raise ValueError(f"{name}: the payload is {type(data).__name__}; accepted: a JSON object")
    want = FIELDS[name]
    extra = sorted(set(data) - set(want))
    missing = [f for f in want if f not in data]
    if extra:
        raise ValueError(f"{name}: unknown field {extra[0]!r}; accepted: {', '.join(want) or 'none'}")
    if missing:
        raise ValueError(f"{name}: missing field {missing[0]!r}; accepted: {', '.join(want)}")
    return data


def handle(loop, name: str, payload: bytes | str | None, stops: int | None = None) -> dict[str, Any]:
    """Validate and hand one command to the loop's supervisor (or controller); always a
    reply, never an exception. ``stops``: the supervisor's stop count when the command
    arrived; a stop accepted since cancels it."""
    if stops is not None and stops < loop.supervisor.stops and name not in NEVER_CANCELLED:
        return cancelled(name)
    return guarded(name, lambda: _handle(loop, name, payload))


def cancelled(name: str) -> dict[str, Any]:
    """The reply to a command that a stop sent after it overtook before it was applied."""
    return _err(f"{name}: {CANCELLED}")


def request_of(name: str, d: dict[str, Any]) -> Request:
    """The supervisor request of a parsed command other than ``status`` and ``tref``;
    ValueError (naming the field and the accepted range) for a value that is not one.
    Needs no loop state: the service process runs it before anything reaches the loop."""
    spec = SUPERVISOR_COMMANDS.get(name)
    if spec is None:
        raise ValueError(f"{name}: not a supervisor request; accepted: {', '.join(SUPERVISOR_COMMANDS)}")
    return Request(spec.kind, spec.read(d))


def t_ref_of(controller: str, has_pfc: bool, d: dict[str, Any]) -> tuple[float, float, float]:
    """The three target response times of a parsed ``tref`` command, checked against the
    config's range; ValueError says what was wrong. Needs no loop state."""
    t = vector("t_ref", d["t_ref"])
    if not has_pfc:
        raise ValueError(f"tref: the {controller} controller has no PFC; accepted only for proposed")
    for i, ti in enumerate(t):
        if not T_REF_MIN <= ti <= T_REF_MAX:
            raise ValueError(f"tref: t_ref[{i}] = {ti:g} s; accepted: [{T_REF_MIN:g}, {T_REF_MAX:g}] s")
    return t


def _handle(loop, name: str, payload: bytes | str | None) -> dict[str, Any]:
    try:
        d = parse(name, payload)
        sup = loop.supervisor
        if name == STATUS:
            return {"ok": True, **status(loop)}
        if BY_COMMAND[name].kind == RequestKind.TREF:  # parse took a command of the table
            ctl = loop.controller
            t = t_ref_of(ctl.name, hasattr(ctl, "design_t_ref"), d)
            try:
                designs = ctl.design_t_ref(t)
            except ValueError as e:
                return _err(f"tref: {e}")
            loop.pending_pfc = designs  # swapped in by the loop at the next cycle boundary
            return {"ok": True}
        req = request_of(name, d)
    except ValueError as e:
        return _err(str(e))
    slot = getattr(loop, "fault_reset_slot", None)
    if req.kind == RequestKind.FAULT_RESET and slot is not None and needs_bus_recovery(loop):
        return slot.request()  # the loop thread brings the bus up again, then resets
    v = sup.submit(req)
    # the loop's cycle count when the request was accepted: it takes effect at the next
    # boundary, so a client can measure the latency in cycles from telemetry
    return {"ok": True, "cycle": loop.stats.cycles} if v.ok else _err(v.error)


def deadline_met_share(overruns: int, cycles: int) -> float:
    """The share of cycles that met their deadline (1 before the first)."""
    return 1.0 - overruns / cycles if cycles else 1.0


def fault_kinds(sup) -> list[str]:
    """The kinds of the present fault, sorted, as the status carries them: what a client
    decides on (``fault`` and ``causes`` are sentences for people)."""
    return sorted(str(k) for k in sup.fault_kinds)


def status(loop) -> dict[str, Any]:
    s, sup = loop.stats, loop.supervisor
    out = {
        "mode": sup.mode.value,
        "fault": sup.fault_reason,
        "causes": list(sup.causes),
        "fault_kinds": fault_kinds(sup),
        "reaction": sup.reaction,
        "recovering": sup.recovering,
        "stop_latched": sup.stop_latched,
        "cycles": s.cycles,
        "overruns": s.overruns,
        "deadline_met_last_100": s.last100_met,
        "deadline_met_share": deadline_met_share(s.overruns, s.cycles),
        "incomplete_reads": s.incomplete_reads,
        "missed": s.missed,
        "stalls": s.stalls,
        "longest_stall_cycles": s.max_missed,
        "requests_queued": sup.queued,
        "requests_dropped": sup.dropped,
        "fault_files": [str(p) for p in loop.fault_files],
    }
    dumps = getattr(loop, "dumps", None)
    if dumps is not None:
        out["fault_dumps_failed"] = dumps.failed
    tq = getattr(loop, "telemetry", None)
    if tq is not None:
        out["telemetry"] = {"queued": tq.queued, "published": tq.published, "dropped": tq.dropped}
    return out


class InProcessTarget:
    """Commands for a loop in this process (tests, tools): :func:`handle` and :func:`status`."""

    def __init__(self, loop):
        self.loop = loop

    def handle(self, name: str, payload: bytes | str | None, stops: int | None = None) -> dict[str, Any]:
        return handle(self.loop, name, payload, stops)

    def stop_count(self) -> int:
        return self.loop.supervisor.stops

    def status(self) -> dict[str, Any]:
        return status(self.loop)
