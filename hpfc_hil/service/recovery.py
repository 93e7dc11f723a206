"""Fault reset with bus recovery: a fault whose cause was on the bus (a node's TPDOs
missing, a drive in fault) cannot be reset by the supervisor alone — a drive that was
power-cycled, or an emulator that was restarted, is back in *pre-operational* with no PDO
mapping, and a drive in *fault* needs its own reset edge. So ``fault_reset`` does, in the
loop's thread and between two cycles (torque is zero in fault anyway):

1. every drive whose last statusword says *fault* gets a fault-reset edge over SDO;
2. the full bring-up again (NMT, PDO mapping, heartbeats, CiA 402 enable);
3. one SYNC to read where the arm is now; the controller is reset to that pose (the
   observer would otherwise see the jump as a disturbance) and the clock restarted;
4. cycles run until the supervisor sees no cause (at most ``settle`` cycles, by default
   enough for an overrun cause to clear: ``overrun_clear_cycles`` + 10);
5. the supervisor's own ``fault_reset``: fault → idle. Never straight back into a mode
   that moves the arm: ``position`` is the operator's next command.

A failure at any step leaves the supervisor in fault and says why (bring-up errors name
the node and the object). Without a bus cause, ``fault_reset`` is the supervisor's alone.

:class:`FaultResetSlot` hands the request from the command thread to the loop thread:
the command thread waits on an event; the loop only reads one attribute per cycle and
never takes a lock.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field

from drivers import cia402 as ds
from drivers.bring_up import BringUpError, Master, fault_reset
from hpfc_hil.loop.control_loop import ControlLoop
from hpfc_hil.loop.faults import BUS_FAULTS
from hpfc_hil.loop.requests import Request, RequestKind
from hpfc_hil.loop.supervisor import Mode

log = logging.getLogger(__name__)


@dataclass
class _Job:
    done: threading.Event = field(default_factory=threading.Event)
    result: dict = field(default_factory=dict)


class FaultResetSlot:
    """One pending fault reset that needs the loop thread (and the bus)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()  # taken by command threads only
        self._job: _Job | None = None

    def request(self, timeout: float = 8.0) -> dict:
        """From a command thread: wait until the loop thread has done the job."""
        with self._lock:
            if self._job is not None:
                return {"ok": False, "error": "fault_reset: a bus recovery is already running"}
            job = self._job = _Job()
        if not job.done.wait(timeout):
            msg = f"fault_reset: the loop did not finish the recovery in {timeout:g} s"
            return {"ok": False, "error": msg}
        return job.result

    def take(self) -> _Job | None:
        """From the loop thread, between cycles: the pending job, if any."""
        return self._job

    def finish(self, job: _Job, result: dict) -> None:
        job.result = result
        self._job = None
        job.done.set()


def needs_bus_recovery(loop: ControlLoop) -> bool:
    """The present fault had a bus cause, or a drive is not in *operation enabled* now."""
    sup = loop.supervisor
    if sup.mode != Mode.FAULT:
        return False
    if sup.fault_kinds & BUS_FAULTS or sup.cause_kinds & BUS_FAULTS:
        return True
    last = loop.last_reading
    return last is not None and any(
        ds.decode_statusword(sw) != ds.State.OPERATION_ENABLED for sw in last.statusword
    )


def recover(
    loop: ControlLoop,
    master: Master,
    settle: int | None = None,
    bring_up: Callable | None = None,
    sdo_context: Callable[[], AbstractContextManager] = nullcontext,
) -> dict:
    """Steps 1–5 above, on the loop's thread; returns the command reply ``{ok, error}``.
    ``sdo_context``: what must run while steps 1–2 exchange SDOs (``hpfc daemon --sim``:
    the in-process emulator's thread; the loop pumps it itself in cyclic operation)."""
    sup = loop.supervisor
    if sup.mode != Mode.FAULT:
        return {"ok": False, "error": f"fault_reset: mode is {sup.mode.value}, not fault"}
    if sup.braking:
        return {"ok": False, "error": "fault_reset: the quick stop is still braking the arm; wait"}
    cause = "; ".join(sup.causes) or sup.fault_reason
    log.warning("fault reset with bus recovery (fault: %s)", sup.fault_reason)
    try:
        with sdo_context(), master:
            last = loop.last_reading
            for d, sw in zip(master.cfg.drives, last.statusword if last else (0, 0, 0), strict=True):
                if ds.decode_statusword(sw) in (ds.State.FAULT, ds.State.FAULT_REACTION_ACTIVE):
                    state = fault_reset(master.ports[d.node_id])
                    log.info("node %d: fault reset → %s", d.node_id, state.value if state else "?")
            (bring_up or master.bring_up)()
    except BringUpError as e:
        log.error("bus recovery failed: %s", e)
        # the attempt ran on the loop's thread between two cycles: that time is not a stall
        # of the loop (it would trip the overrun cause and spoil the next, valid attempt)
        loop.clock.start(loop.period)
        return {
            "ok": False,
            "error": f"fault_reset: the cause is still present ({cause}); bring-up to recover failed: {e}",
        }
    loop.restart()
    if settle is None:  # long enough for an overrun cause to clear, too
        settle = max(50, sup.limits.overrun_clear_cycles + 10)
    for _ in range(settle):
        loop.step()
        if not sup.causes:
            break
    if sup.causes:
        return {
            "ok": False,
            "error": f"fault_reset: bus brought up, but the cause is still present ({'; '.join(sup.causes)})",
        }
    v = sup.submit(Request(RequestKind.FAULT_RESET))
    if not v.ok:
        return {"ok": False, "error": v.error}
    loop.step()  # the request takes effect at this cycle boundary
    log.info("bus recovered; mode %s", sup.mode.value)
    if sup.mode != Mode.IDLE:
        return {"ok": False, "error": f"fault_reset: mode is {sup.mode.value} after the reset"}
    return {"ok": True}
