"""The loop process's ends of the shared-memory channels, and what the loop does with
them at each cycle boundary (``hpfc daemon``; docs/architecture.md, "The two processes").

The loop's process owns every segment (it makes them before it starts the service
process and removes them when it ends), so a service process that dies and is started
again attaches to the same telemetry ring, status block and mailbox and carries on.

At every cycle boundary (:meth:`LoopChannels.boundary`, called by
:meth:`hpfc_hil.loop.control_loop.ControlLoop.step` before the supervisor's ``begin_cycle``):

1. the stop word: a stop the service asked for since the last boundary goes to the
   supervisor first, ahead of anything queued (and latches there until ``resume``);
2. a PFC design finished by the designer thread (``tref``) is handed to the loop, which
   swaps it in this cycle, and its verdict is posted;
3. the requests waiting in the mailbox (at most four a cycle, never more than there is
   room to answer), then the stop word once more: a request sent before any stop the
   loop has seen is answered "cancelled" (whichever queue of the service it waited in);
   each other is checked for its number of values and handed to the
   supervisor, whose verdict goes back with the cycle count; ``tref`` goes to the
   designer thread (a design takes 2–6 ms: never inside a cycle); a ``fault_reset`` that
   needs the bus brought up again is left for the daemon to run between two cycles
   (:attr:`recovery_seq`).

After every cycle the daemon calls :meth:`after_cycle`: the status block is written.
Telemetry samples go straight into :attr:`telemetry` (a lossy ring: a service process
that is slow or gone never holds the loop up; it counts what it missed).

The loop process trusts nothing the service sends: the values are checked here again
(counts, the T_ref range, the supervisor's own checks), whatever the service checked.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

from hpfc_hil.loop.requests import MAILBOX_KINDS, SPEC, Request, RequestKind
from hpfc_hil.service.commands import t_ref_of
from hpfc_hil.service.recovery import needs_bus_recovery
from hpfc_hil.service.sched_other import become_sched_other
from hpfc_hil.service.shm_mailbox import MailboxNames, MailboxServer, WireRequest
from hpfc_hil.service.shm_ring import ShmRing
from hpfc_hil.service.status_block import StatusWriter
from hpfc_hil.service.telemetry import SAMPLE

log = logging.getLogger(__name__)

#: values each request kind carries on the wire (the table: hpfc_hil.loop.requests.SPECS)
VALUE_COUNTS: dict[RequestKind, int] = {k: SPEC[k].values for k in MAILBOX_KINDS}
TELEMETRY_CAPACITY = 16384  #: samples the ring holds: 16 s at 1 kHz for a slow service


@dataclass(frozen=True)
class ChannelNames:
    """The segments' names (under /dev/shm), all from one prefix."""

    telemetry: str
    status: str
    mailbox: MailboxNames

    @classmethod
    def for_prefix(cls, prefix: str) -> ChannelNames:
        return cls(f"{prefix}-telemetry", f"{prefix}-status", MailboxNames.for_prefix(prefix))

    def as_dict(self) -> dict[str, str]:
        m = self.mailbox
        return {
            "telemetry": self.telemetry,
            "status": self.status,
            "requests": m.requests,
            "verdicts": m.verdicts,
            "control": m.control,
        }

    @classmethod
    def from_dict(cls, d: dict[str, str]) -> ChannelNames:
        return cls(d["telemetry"], d["status"], MailboxNames(d["requests"], d["verdicts"], d["control"]))


class _Designer:
    """A thread of the loop's process (SCHED_OTHER: made before the loop asks for FIFO)
    that designs PFCs for ``tref``; the loop reads :attr:`done` once per cycle."""

    def __init__(self, controller):
        self.controller = controller
        self._job: tuple[int, tuple[float, ...], int] | None = None
        #: (seq, designs or None, error, stops seen at submit) of the last finished job,
        #: until the loop takes it
        self.done: tuple[int, object, str, int] | None = None
        self._wake = threading.Event()
        self._closed = False
        self._t = threading.Thread(target=self._run, name="pfc-designer", daemon=True)
        self._t.start()

    @property
    def busy(self) -> bool:
        return self._job is not None or self.done is not None

    def submit(self, seq: int, values: tuple[float, ...], stops: int) -> None:
        self._job = (seq, values, stops)
        self._wake.set()

    def _run(self) -> None:
        become_sched_other()
        while not self._closed:
            self._wake.wait()
            self._wake.clear()
            job = self._job
            if job is None:
                continue
            seq, values, stops = job
            ctl = self.controller
            try:
                t = t_ref_of(ctl.name, hasattr(ctl, "design_t_ref"), {"t_ref": list(values)})
                result: tuple[int, object, str, int] = (seq, ctl.design_t_ref(t), "", stops)
            except ValueError as e:
                msg = str(e)
                result = (seq, None, msg if msg.startswith("tref:") else f"tref: {msg}", stops)
            except Exception as e:  # a bug of ours: the client still gets an answer
                log.exception("tref design")
                result = (
                    seq,
                    None,
                    f"tref: internal error ({type(e).__name__}); see the daemon's log",
                    stops,
                )
            self.done = result
            self._job = None

    def close(self) -> None:
        self._closed = True
        self._wake.set()
        self._t.join(timeout=2)


class LoopChannels:
    """Makes the segments; :meth:`boundary` and :meth:`after_cycle` run on the loop thread."""

    def __init__(
        self,
        prefix: str,
        controller,
        telemetry_capacity: int = TELEMETRY_CAPACITY,
        mailbox_capacity: int = 16,
    ):
        self.names = ChannelNames.for_prefix(prefix)
        made: list = []
        try:  # all or none: a segment made before a failed one is removed again
            self.telemetry = ShmRing.create(self.names.telemetry, SAMPLE.size, telemetry_capacity)
            made.append(self.telemetry)
            self.status = StatusWriter(self.names.status)
            made.append(self.status)
            self.mailbox = MailboxServer(self.names.mailbox, mailbox_capacity)
        except Exception:
            for seg in made:
                seg.close()
            raise
        self._designer = _Designer(controller)
        #: a fault_reset that needs a bus recovery: its sequence number, until the daemon ran it
        self.recovery_seq: int | None = None

    # --- on the loop thread ------------------------------------------------------------
    def boundary(self, loop) -> None:
        mb = self.mailbox
        if mb.stop_requested():
            loop.supervisor.submit(Request(RequestKind.STOP))
        done = self._designer.done
        if done is not None:
            self._designer.done = None
            seq, designs, error, stops = done
            if designs is not None and stops != mb.stops_seen:  # a stop came while it was designed
                designs, error = None, "tref: cancelled by a stop sent while it was designed"
            if designs is not None:
                loop.pending_pfc = designs  # swapped in by this very cycle
            mb.answer(seq, designs is not None, error, loop.stats.cycles)
        if mb.requests.available:
            taken = mb.take()
            if mb.stop_requested():  # a stop sent while they were taken: it outranks them
                loop.supervisor.submit(Request(RequestKind.STOP))
            for req in mb.not_overtaken(taken, loop.stats.cycles):
                self._serve(loop, req)

    def _serve(self, loop, req: WireRequest) -> None:
        mb, k = self.mailbox, loop.stats.cycles
        want = VALUE_COUNTS.get(req.kind)
        if want is None or len(req.values) != want:
            mb.answer(req.seq, False, f"request {req.seq}: {req.kind} with {len(req.values)} values", k)
        elif req.kind == RequestKind.TREF:
            if loop.supervisor.stop_latched:
                mb.answer(req.seq, False, "tref: stopped: send resume first", k)
            elif self._designer.busy:
                mb.answer(req.seq, False, "tref: the previous tref is still being designed; try again", k)
            else:
                self._designer.submit(req.seq, req.values, mb.stops_seen)
        elif req.kind == RequestKind.FAULT_RESET and needs_bus_recovery(loop):
            if self.recovery_seq is not None:
                mb.answer(req.seq, False, "fault_reset: a bus recovery is already running", k)
            else:
                self.recovery_seq = req.seq  # the daemon runs it after this cycle
        else:
            v = loop.supervisor.submit(Request(req.kind, req.values))
            mb.answer(req.seq, v.ok, v.error, k)

    def after_cycle(self, loop) -> None:
        self.status.write(loop, self.telemetry.written, self.mailbox.stops_seen)

    def finish_recovery(self, loop, result: dict) -> None:
        """The daemon ran the bus recovery of :attr:`recovery_seq`: post its verdict."""
        seq, self.recovery_seq = self.recovery_seq, None
        if seq is not None:
            self.mailbox.answer(seq, bool(result.get("ok")), result.get("error", ""), loop.stats.cycles)

    # --- ending -------------------------------------------------------------------------
    def close(self) -> None:
        self._designer.close()
        for seg in (self.mailbox, self.status, self.telemetry):
            seg.close()
