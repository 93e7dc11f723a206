"""A point-to-point python-can bus inside one process: the lockstep runs' transport.

python-can's ``virtual`` bus deep-copies every frame for every receiver of its channel
and hands it over through a locked queue (measured 4.3 µs for the copy alone, python-can
4.6). Between one master and one emulator in the same process nothing of that is needed:
:func:`direct_pair` gives two :class:`DirectBus` ends, each frame sent on one is appended
to the other's inbox (a ``collections.deque``: one producer, one consumer, whose
``append`` and ``popleft`` are atomic under the GIL, so no lock is taken) and read from
it in the order sent.

What the receiver gets is its own :class:`can.Message`: the sender's header fields and
its payload (``bytes`` as they are; a ``bytearray`` is frozen to ``bytes``), with the
receive timestamp and ``is_rx``. So a sender may refill the object it sent as soon as
``send`` returns (:class:`drivers.bus_open.OutgoingFrames` does), as with every other
interface, and the copy is of a dozen references (about 0.2 µs), not of the frame.

Waiting (``recv`` with a timeout, as the master's SDO exchanges and the emulator's
serving thread do during bring-up) polls the inbox with a sleep that grows from 20 µs to
1 ms; the lockstep cycle itself never waits (``recv(0)``). Frames sent after the peer
has shut down are dropped, as on a bus nobody listens to; sending or receiving on a bus
that is shut down raises :class:`can.CanOperationError` (as python-can's ``virtual``
does), and so does a ``recv`` that was waiting when the bus was shut. Filters (``can_filters``) work as on any
python-can bus (``recv(0)`` reads past the frames they reject, where ``BusABC.recv`` gives
up after the first); :class:`drivers.bus_open.BusTap` records a direct bus's traffic as any
other's.
"""

from __future__ import annotations

import time
from collections import deque

import can

_POLL_FIRST = 20e-6  #: first sleep while waiting for a frame [s]
_POLL_MAX = 1e-3  #: longest sleep while waiting [s]
# looked up once: ``send`` runs for every frame of every cycle
_new_message = object.__new__
_Message = can.Message
_now = time.time


class DirectBus(can.BusABC):
    """One end of a :func:`direct_pair`."""

    def __init__(self, channel: str, inbox: deque[can.Message], **kwargs: object) -> None:
        self.channel = channel
        self.channel_info = f"direct pair {channel!r}"
        self._inbox = inbox
        self._peer: DirectBus | None = None
        self.frames_sent = 0
        self.frames_dropped = 0  #: sent after the peer shut down
        super().__init__(channel=channel, **kwargs)  # type: ignore[arg-type]

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info}: send on a bus that is shut down")
        peer = self._peer
        if peer is None or peer._is_shutdown:
            self.frames_dropped += 1
            return
        data = msg.data
        copy = _new_message(_Message)
        copy.timestamp = _now()
        copy.arbitration_id = msg.arbitration_id
        copy.is_extended_id = msg.is_extended_id
        copy.is_remote_frame = msg.is_remote_frame
        copy.is_error_frame = msg.is_error_frame
        copy.channel = peer.channel
        copy.dlc = msg.dlc
        copy.data = data if type(data) is bytes else bytes(data)  # type: ignore[assignment]
        copy.is_fd = msg.is_fd
        copy.is_rx = True
        copy.bitrate_switch = msg.bitrate_switch
        copy.error_state_indicator = msg.error_state_indicator
        peer._inbox.append(copy)
        self.frames_sent += 1

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # the frames already there first, past those the filters reject (BusABC.recv(0)
        # would give up after the first of those); then wait as BusABC does
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info}: recv on a bus that is shut down")
        inbox, filters = self._inbox, self._filters
        while inbox:
            msg = inbox.popleft()
            if filters is None or self._matches_filters(msg):
                return msg
        if timeout is not None and timeout <= 0.0:
            return None
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        inbox = self._inbox
        if inbox:
            return inbox.popleft(), False
        if timeout is not None and timeout <= 0.0:
            return None, False
        deadline = None if timeout is None else time.monotonic() + timeout
        pause = _POLL_FIRST
        while not self._is_shutdown:
            if deadline is None:
                time.sleep(pause)
            else:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    break
                time.sleep(min(pause, left))
            if inbox:
                return inbox.popleft(), False
            pause = min(2.0 * pause, _POLL_MAX)
        if self._is_shutdown:  # shut down while this thread waited: no frame will come
            raise can.CanOperationError(f"{self.channel_info}: shut down while waiting for a frame")
        return None, False

    @property
    def pending(self) -> int:
        """Frames received and not yet read."""
        return len(self._inbox)

    def shutdown(self) -> None:
        super().shutdown()  # first: a frame the other end sends from now on is dropped
        self._inbox.clear()


def direct_pair(channel: str = "direct") -> tuple[DirectBus, DirectBus]:
    """Two connected ends: what one sends, the other receives (and never itself)."""
    a = DirectBus(f"{channel}/a", deque())
    b = DirectBus(f"{channel}/b", deque())
    a._peer, b._peer = b, a
    return a, b
