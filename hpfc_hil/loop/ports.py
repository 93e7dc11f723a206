"""What the control loop is handed at construction besides the arm's I/O, the controller,
the supervisor and the clock: where each cycle's telemetry sample goes, and what runs at
each cycle boundary before the supervisor's ``begin_cycle``.

Each has an in-process and a shared-memory form, the same Protocol: the telemetry sink is
:class:`hpfc_hil.service.telemetry.TelemetryQueue` in a lockstep run or a test, and the
daemon's lossy :class:`hpfc_hil.service.shm_ring.ShmRing`; the boundary is the daemon's
mailbox (:meth:`hpfc_hil.service.loop_channels.LoopChannels.boundary`) or nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from hpfc_hil.loop.control_loop import ControlLoop


class TelemetrySink(Protocol):
    """Takes one encoded sample per cycle and never blocks (a full sink drops it)."""

    def push(self, sample: bytes, /) -> object: ...


#: called at every cycle boundary with the loop, before the supervisor's ``begin_cycle``
Boundary = Callable[["ControlLoop"], None]
