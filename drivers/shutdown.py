"""A checked shutdown of the drives ("fail safe").

:func:`disable_drives` takes each drive's power stage off and reads back that it is off,
instead of writing controlword 0 once and hoping: under load an SDO may go unanswered,
and a best-effort write leaves the caller not knowing whether a drive is still in
*operation enabled*. For each drive, at most ``retries`` attempts of

1. controlword 0x6040 = *disable voltage* (``CW_DISABLE_VOLTAGE``), then
2. statusword 0x6041 read back (read even if the write got no answer: the write may
   have arrived and only its response been lost),

until the statusword reports a state in :data:`POWER_OFF_STATES`. Each SDO waits at most
the master's SDO timeout, so a call takes at most ``2 x retries x timeout`` per drive, and
a silent node costs exactly ``2 x retries`` SDO requests. Then NMT *stop* to all nodes
(also when a drive did not answer: stopping the PDOs is still right). One log line gives
every drive's state, and the return value gives it to the caller (the daemon).

Safe states: *switch on disabled* (what *disable voltage* leads to), *not ready to switch
on* and *fault*: in these the power stage is off and the drive needs a *shutdown*
command (or a fault reset) before it can be enabled again. Not safe: *ready to switch on*
and *switched on* (voltage may be enabled; one or two controlwords from torque), *operation
enabled*, *quick stop active* and *fault reaction active* (the drive function may still
apply torque), and an undefined statusword.
"""

from __future__ import annotations

import logging
from contextlib import AbstractContextManager, nullcontext

import can

from drivers import cia402 as ds
from drivers.bring_up import BringUpError, Master
from drivers.bus_config import BusConfig

log = logging.getLogger(__name__)

#: states in which the drive's power stage is off (see the module docstring)
POWER_OFF_STATES: frozenset[ds.State] = frozenset(
    {ds.State.SWITCH_ON_DISABLED, ds.State.NOT_READY_TO_SWITCH_ON, ds.State.FAULT}
)

NMT_STOP = 0x02


def _disable_one(master: Master, node: int, retries: int) -> ds.State | None:
    """Up to ``retries`` write-and-read-back attempts; the last state read (None: none)."""
    port = master.ports[node]
    state: ds.State | None = None
    for attempt in range(1, retries + 1):
        try:
            port.write(
                ds.CONTROLWORD,
                0,
                "H",  # pragma: no mutate (equivalent: 0x0000 packs to 00 00 as "h" too)
                ds.CW_DISABLE_VOLTAGE,
            )
        except (BringUpError, can.CanError) as e:
            log.debug("node %d: disable voltage, attempt %d: %s", node, attempt, e)
        try:
            state = port.read_state()[1]
        except (BringUpError, can.CanError) as e:
            log.debug("node %d: statusword, attempt %d: %s", node, attempt, e)
            continue
        if state in POWER_OFF_STATES:
            return state
    return state


def _describe(state: ds.State | None, last_known: ds.State | None) -> str:
    if state is None:
        return f"NO ANSWER (last known: {last_known.value if last_known else 'none'})"
    return state.value if state in POWER_OFF_STATES else f"{state.value} (NOT DISABLED)"


def disable_drives(master: Master, cfg: BusConfig, retries: int = 3) -> dict[int, ds.State | None]:
    """Disable every drive of ``cfg`` with read-back (at most ``retries`` attempts each),
    then NMT stop to all nodes. Returns each drive's state as last read by this call (None
    if its statusword could not be read at all); a state outside :data:`POWER_OFF_STATES`
    means the drive may still have its power stage on. Enters ``master``'s context for the
    call if the caller has not."""
    if retries < 1:
        raise ValueError(f"retries = {retries}: at least one attempt is needed")
    before = {d.node_id: master.ports[d.node_id].last_state for d in cfg.drives}
    ctx: AbstractContextManager[object] = nullcontext() if master.listening else master
    states: dict[int, ds.State | None] = {}
    with ctx:
        try:
            for d in cfg.drives:
                states[d.node_id] = _disable_one(master, d.node_id, retries)
        finally:
            try:
                master.nmt(NMT_STOP)
            except can.CanError as e:
                log.error("NMT stop not sent: %s", e)
    all_off = all(s in POWER_OFF_STATES for s in states.values())
    log.log(
        logging.INFO if all_off else logging.WARNING,
        "drive states at shutdown: %s",
        ", ".join(f"{n}: {_describe(s, before[n])}" for n, s in states.items()),
    )
    return states
