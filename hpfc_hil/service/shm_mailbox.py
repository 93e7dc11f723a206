"""The command mailbox between the service process (Zenoh, parsing, validation) and the
loop's process: requests in, verdicts out, matched by sequence number, and a stop that
never waits behind anything.

* Requests: a lossless :class:`~hpfc_hil.service.shm_ring.ShmRing` the service writes and
  the loop reads at a cycle boundary. Each carries the service's sequence number, the
  request's kind (its code, :attr:`hpfc_hil.loop.requests.RequestSpec.code`) and up to six
  numbers (:data:`REQUEST`). A full ring refuses the request
  (the service answers "busy"); nothing is dropped.
* Verdicts: a lossless ring the loop writes, one per request taken, carrying the request's
  sequence number, ok, the loop's cycle count, and the message (UTF-8, at most
  :data:`MESSAGE_BYTES` bytes, cut at
  a character boundary). The loop takes no more requests than it has room to answer, so
  requests wait in their ring while the service is slow to collect; a verdict posted
  beyond that (``answer`` on its own) is counted in ``verdicts_unsent`` and the loop goes
  on: it never blocks.
* Stop: a counter of its own, the *control words* (two u64 in a
  :class:`~hpfc_hil.service.shm_ring.ShmBlock`, outside its sequence lock): the service
  stores how many requests the ring had been given, then the incremented stop count;
  the loop reads the count, then the other word, at every cycle boundary, before it
  looks at the requests. Each word is one atomic store, so a service process that is
  preempted or killed between them never leaves the loop a word it cannot read (with a
  sequence lock it would retry a thousand times a cycle and miss the stop until the
  writer ran again). So a stop reaches the loop within one cycle whatever is queued;
  the requests still waiting that were submitted before it are answered "cancelled" and
  never reach the supervisor (as the supervisor's own stop clears its queue), so nothing
  queued before a stop moves the arm after it.
* Stops a request was sent after: each request carries the stop count the service had
  when the client's command *arrived* (in Zenoh's callback, before any queue of the
  service), so a request that waited in the service's own queues while a stop overtook
  it is cancelled by the loop too, whenever it reaches the ring: the loop cancels every
  request whose count is below the stops it has seen.
* Deadlines: each request carries a CLOCK_MONOTONIC deadline (the service's wait for
  its verdict); a request the loop takes after it is answered "expired" and not applied,
  so a client told "no verdict in time" can rely on nothing having happened.

Both ends are plain objects over the segments; :func:`create_mailbox` makes the segments
(the loop's process owns them: they outlive a restarted service process, which attaches
again with :meth:`MailboxClient.attach`).
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass

from hpfc_hil.loop.requests import MAILBOX_KINDS, RequestKind, spec_of
from hpfc_hil.service.shm_ring import ShmBlock, ShmRing

#: request kinds in the ring (index = code; the table: hpfc_hil.loop.requests.SPECS);
#: "stop" travels as the control word, not here
KINDS: tuple[RequestKind, ...] = MAILBOX_KINDS
MAX_VALUES = 6
#: seq, deadline [ns, CLOCK_MONOTONIC], stops sent when the command arrived, kind code, count, values
REQUEST = struct.Struct("<QQQBB6x6d")
MESSAGE_BYTES = 1024  #: the longest verdict (a recovery that failed, naming four causes) is ~400
VERDICT = struct.Struct(f"<QBxH4xQ{MESSAGE_BYTES}s")  # seq, ok, message length, cycle, message
CONTROL = struct.Struct("<QQ")  # stops requested (a counter), requests written before the last
_STOPS, _BEFORE = 0, 1  # the control words
CANCELLED = "cancelled by a stop sent after it"  #: the verdict of a request a stop overtook


@dataclass(frozen=True)
class WireRequest:
    seq: int
    kind: RequestKind
    values: tuple[float, ...]
    deadline_ns: int = 0  #: CLOCK_MONOTONIC; 0: none
    stops: int = 0  #: the stops the service had sent when the command arrived


@dataclass(frozen=True)
class WireVerdict:
    seq: int
    ok: bool
    message: str
    cycle: int = 0  #: the loop's completed cycles when it gave the verdict


def _cut_utf8(text: str, limit: int) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) <= limit:
        return raw
    return raw[:limit].decode("utf-8", errors="ignore").encode("utf-8")


@dataclass(frozen=True)
class MailboxNames:
    requests: str
    verdicts: str
    control: str

    @classmethod
    def for_prefix(cls, prefix: str) -> MailboxNames:
        return cls(f"{prefix}-req", f"{prefix}-verdict", f"{prefix}-control")


class MailboxServer:
    """The loop's end: takes requests, posts verdicts, sees stops. Owns the segments."""

    def __init__(self, names: MailboxNames, capacity: int = 16):
        self.names = names
        made: list[ShmRing | ShmBlock] = []
        try:  # all three or none: a segment made before a failed one is removed again
            self.requests = ShmRing.create(names.requests, REQUEST.size, capacity, lossless=True)
            made.append(self.requests)
            self.verdicts = ShmRing.create(names.verdicts, VERDICT.size, capacity, lossless=True)
            made.append(self.verdicts)
            self.control = ShmBlock.create(names.control, CONTROL.size)
        except Exception:
            for seg in made:
                seg.close()
            raise
        self._ctl = self.control.words(2)
        self._stops_seen = 0
        #: requests at ring positions below this were submitted before the last stop
        self._cancel_below = 0
        self.verdicts_unsent = 0
        self.cancelled = 0  #: requests answered "cancelled": a stop came after them
        self.expired = 0  #: requests answered "expired": taken after their deadline

    def stop_requested(self) -> bool:
        """True once per stop the service has asked for since the last call. The requests
        it had submitted before the stop are cancelled: :meth:`take` answers them so and
        hands them to nobody (a reference queued before a stop must not move the arm
        after it)."""
        n = int(self._ctl[_STOPS])  # the count first: the other word was stored before it
        if n != self._stops_seen:
            self._stops_seen = n
            self._cancel_below = max(self._cancel_below, int(self._ctl[_BEFORE]))
            return True
        return False

    @property
    def stops_seen(self) -> int:
        return self._stops_seen

    def take(self, limit: int = 4) -> list[WireRequest]:
        """Up to ``limit`` requests, oldest first, and never more than there is room for
        their verdicts (a request taken is a request answered); a record that does not
        decode is answered at once and skipped."""
        out: list[WireRequest] = []
        while len(out) < min(limit, self.verdicts.free):
            at = self.requests.next  # its position in the ring (the ring's, not the service's, count)
            raw = self.requests.pop()
            if raw is None:
                break
            seq, deadline, stops, code, n, *values = REQUEST.unpack(raw)
            if code >= len(KINDS) or n > MAX_VALUES:
                self.answer(seq, False, f"request {seq}: kind code {code}, {n} values; not a request")
                continue
            if at < self._cancel_below or stops < self._stops_seen:
                self._cancel(seq, KINDS[code])
                continue
            if deadline and time.monotonic_ns() > deadline:
                self.expired += 1
                self.answer(seq, False, f"{KINDS[code]}: expired before the loop could take it; not applied")
                continue
            out.append(WireRequest(seq, KINDS[code], tuple(values[:n]), deadline, stops))
        return out

    def not_overtaken(self, taken: list[WireRequest], cycle: int) -> list[WireRequest]:
        """Those of ``taken`` that no stop seen since overtook (a stop read by
        :meth:`stop_requested` after :meth:`take`); the others are answered "cancelled"."""
        kept = []
        for req in taken:
            if req.stops < self._stops_seen:
                self._cancel(req.seq, req.kind, cycle)
            else:
                kept.append(req)
        return kept

    def _cancel(self, seq: int, kind: str, cycle: int = 0) -> None:
        self.cancelled += 1
        self.answer(seq, False, f"{kind}: {CANCELLED}", cycle)

    def answer(self, seq: int, ok: bool, message: str = "", cycle: int = 0) -> bool:
        raw = _cut_utf8(message, MESSAGE_BYTES)
        if not self.verdicts.push_packed(VERDICT, seq, int(ok), len(raw), cycle, raw):
            self.verdicts_unsent += 1
            return False
        return True

    def close(self) -> None:
        self._ctl = None  # type: ignore[assignment]  # the view goes before the mapping
        for seg in (self.requests, self.verdicts, self.control):
            seg.close()


class MailboxClient:
    """The service's end: submits requests, collects verdicts, asks for stops."""

    def __init__(self, requests: ShmRing, verdicts: ShmRing, control: ShmBlock):
        self.requests, self.verdicts, self.control = requests, verdicts, control
        self._ctl = control.words(2)
        #: sequence numbers start at a base of this attach's own (the clock's low 32 bits
        #: above 24 free bits), so a verdict the loop posts late for a previous service
        #: process's request cannot be taken for one of this one's
        self._seq = (time.time_ns() & 0xFFFFFFFF) << 24
        self.stops_sent = 0

    @classmethod
    def attach(cls, names: MailboxNames) -> MailboxClient:
        client = cls(
            ShmRing.attach(names.requests), ShmRing.attach(names.verdicts), ShmBlock.attach(names.control)
        )
        client.stops_sent = int(client._ctl[_STOPS])  # continue the count
        return client

    def stale(self) -> bool:
        """True if the segments this client is mapped to are no longer the loop's: the
        loop's process ended (they were unlinked) or made new ones under the same names
        (a restart; the request ring's epoch differs). A service that sees it attaches
        again; until then what it submits goes nowhere."""
        try:
            now = ShmRing.attach(self.requests.name)
        except (FileNotFoundError, ValueError):
            return True
        try:
            return now.epoch != self.requests.epoch
        finally:
            now.close()

    def submit(
        self,
        kind: RequestKind | str,
        values: tuple[float, ...] = (),
        timeout: float | None = None,
        stops: int | None = None,
    ) -> int | None:
        """The request's sequence number, or None if the mailbox is full (try again).
        ``timeout`` [s]: the loop refuses the request ("expired") if it takes it later.
        ``stops``: :attr:`stops_sent` when the command arrived (default: now); the loop
        cancels the request if it has seen more stops than that."""
        spec = spec_of(kind)
        if spec is None or spec.code is None:
            raise ValueError(f"kind = {str(kind)!r}; accepted: {', '.join(KINDS)}")
        if len(values) > MAX_VALUES:
            raise ValueError(f"{len(values)} values; accepted: at most {MAX_VALUES}")
        seq = self._seq + 1
        padded = (*values, *(0.0,) * (MAX_VALUES - len(values)))
        deadline = time.monotonic_ns() + round(timeout * 1e9) if timeout is not None else 0
        sent = self.stops_sent if stops is None else stops
        code = spec.code
        if not self.requests.push_packed(REQUEST, seq, deadline, sent, code, len(values), *padded):
            return None
        self._seq = seq
        return seq

    def stop(self) -> None:
        """Ask for a stop: seen by the loop at its next cycle boundary, ahead of any request;
        every request submitted before it is cancelled."""
        self.stops_sent += 1
        self._ctl[_BEFORE] = self.requests.written  # first: the loop reads it after the count
        self._ctl[_STOPS] = self.stops_sent

    def collect(self) -> list[WireVerdict]:
        out = []
        while (raw := self.verdicts.pop()) is not None:
            seq, ok, n, cycle, msg = VERDICT.unpack(raw)
            out.append(WireVerdict(seq, bool(ok), msg[:n].decode("utf-8"), cycle))
        return out

    def close(self) -> None:
        self._ctl = None  # type: ignore[assignment]  # the view goes before the mapping
        for seg in (self.requests, self.verdicts, self.control):
            seg.close()


def create_mailbox(prefix: str, capacity: int = 16) -> MailboxServer:
    return MailboxServer(MailboxNames.for_prefix(prefix), capacity)
