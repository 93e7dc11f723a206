"""Operator commands: JSON in, JSON ``{ok, error, ...}`` out, validated before anything
changes. Served over Zenoh as ``hpfc/cmd/<name>`` (see :mod:`hpfc_hil.zenoh_io`).

| name | payload | effect |
|---|---|---|
| status | — | mode, fault, loop and telemetry counters |
| position | — | joint move to q0_ref |
| ref | ``{"x": m, "y": m, "phi": rad}`` | workspace reference (hold, or y/φ in force mode) |
| ref_joint | ``{"q": [q1, q2, q3]}`` | joint reference [rad] |
| force_on | ``{"fx": N}`` | force control on x from a settled position |
| force_off | — | back to a workspace hold |
| tref | ``{"t_ref": [s, s, s]}`` | PFC target response times (proposed controller) |
| stop | — | torque off |
| fault_reset | — | fault → idle, once the cause is gone (after a bus fault: bring-up again first) |

A command that is refused changes nothing, and its ``error`` says what was wrong and what
is accepted. Accepted requests take effect at the next cycle boundary.
"""

from __future__ import annotations

import json
import math
from typing import Any

from hpfc_hil.control.pfc import design_pfc
from hpfc_hil.recovery import needs_bus_recovery
from hpfc_hil.supervisor import Request

FIELDS: dict[str, tuple[str, ...]] = {
    "status": (),
    "position": (),
    "ref": ("x", "y", "phi"),
    "ref_joint": ("q",),
    "force_on": ("fx",),
    "force_off": (),
    "tref": ("t_ref",),
    "stop": (),
    "fault_reset": (),
}


def _err(msg: str) -> dict[str, Any]:
    return {"ok": False, "error": msg}


def _number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{name} = {v!r}; accepted: a finite number")
    return float(v)


def _vector(name: str, v: Any) -> tuple[float, float, float]:
    if not isinstance(v, list) or len(v) != 3:
        raise ValueError(f"{name} = {v!r}; accepted: a list of 3 finite numbers")
    a, b, c = (_number(f"{name}[{i}]", x) for i, x in enumerate(v))
    return (a, b, c)


def parse(name: str, payload: bytes | str | None) -> dict[str, Any]:
    """The payload as a dict with exactly the command's fields; ValueError says why not."""
    if name not in FIELDS:
        raise ValueError(f"unknown command {name!r}; accepted: {', '.join(FIELDS)}")
    text = payload.decode() if isinstance(payload, bytes) else (payload or "")
    try:
        data = json.loads(text) if text.strip() else {}
    except json.JSONDecodeError as e:
        raise ValueError(f"{name}: the payload is not JSON ({e.msg} at character {e.pos})") from None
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


def handle(loop, name: str, payload: bytes | str | None) -> dict[str, Any]:
    """Validate and hand one command to the loop's supervisor (or controller)."""
    try:
        d = parse(name, payload)
        sup = loop.supervisor
        if name == "status":
            return {"ok": True, **status(loop)}
        if name == "tref":
            t = _vector("t_ref", d["t_ref"])
            if not hasattr(loop.controller, "set_t_ref"):
                return _err(
                    f"tref: the {loop.controller.name} controller has no PFC; accepted only for proposed"
                )
            n = loop.controller.pfc[0].design.n
            for i, ti in enumerate(t):
                try:
                    design_pfc(ti, sup.robot.sample_time, n)
                except ValueError as e:
                    return _err(f"tref: t_ref[{i}]: {e}")
            loop.pending_t_ref = t
            return {"ok": True}
        req = {
            "position": lambda: Request("position"),
            "ref": lambda: Request(
                "workspace", (_number("x", d["x"]), _number("y", d["y"]), _number("phi", d["phi"]))
            ),
            "ref_joint": lambda: Request("joint", _vector("q", d["q"])),
            "force_on": lambda: Request("force_on", (_number("fx", d["fx"]),)),
            "force_off": lambda: Request("force_off"),
            "stop": lambda: Request("stop"),
            "fault_reset": lambda: Request("fault_reset"),
        }[name]()
    except ValueError as e:
        return _err(str(e))
    slot = getattr(loop, "fault_reset_slot", None)
    if name == "fault_reset" and slot is not None and needs_bus_recovery(loop):
        return slot.request()  # the loop thread brings the bus up again, then resets
    v = sup.submit(req)
    return {"ok": True} if v.ok else _err(v.error)


def status(loop) -> dict[str, Any]:
    s, sup = loop.stats, loop.supervisor
    out = {
        "mode": sup.mode.value,
        "fault": sup.fault_reason,
        "causes": list(sup.causes),
        "reaction": sup.reaction,
        "cycles": s.cycles,
        "overruns": s.overruns,
        "deadline_met_last_100": s.last100_met,
        "deadline_met_share": 1.0 - s.overruns / s.cycles if s.cycles else 1.0,
        "incomplete_reads": s.incomplete_reads,
        "fault_files": [str(p) for p in loop.fault_files],
    }
    tq = getattr(loop, "telemetry", None)
    if tq is not None:
        out["telemetry"] = {"queued": tq.queued, "published": tq.published, "dropped": tq.dropped}
    return out
