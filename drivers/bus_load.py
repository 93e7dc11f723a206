"""Bus load of classical CAN frames, computed from the frames actually sent.

A base-format data frame on the wire: SOF, 11-bit identifier, RTR, IDE, r0, 4-bit DLC,
data, 15-bit CRC — all subject to bit stuffing (a complementary bit after five equal
ones) — then CRC delimiter, ACK slot and delimiter, 7-bit EOF, plus 3 bits of
interframe space: 13 bits that are never stuffed.

:func:`frame_bits` builds the real bit stream (CRC-15 included) and counts its stuff
bits; :func:`worst_case_frame_bits` is the textbook bound
8n + 47 + ⌊(34 + 8n − 1)/4⌋ for n data bytes.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

_TAIL = 1 + 2 + 7 + 3  # CRC delimiter, ACK slot + delimiter, EOF, IFS


def _bits(value: int, n: int) -> list[int]:
    return [(value >> (n - 1 - i)) & 1 for i in range(n)]


def crc15(bits: Iterable[int]) -> int:
    """CAN CRC-15 (polynomial 0x4599) of a bit sequence."""
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def stuff_count(bits: list[int]) -> int:
    """Number of stuff bits the transmitter inserts into ``bits``."""
    count, last = 0, None
    run = 0  # pragma: no mutate (equivalent: last is None, so the first bit always sets run = 1)
    for b in bits:
        if b == last:
            run += 1
        else:
            run, last = 1, b
        if run == 5:
            count += 1
            last, run = 1 - b, 1  # the stuff bit starts a new run
    return count


def frame_bits(can_id: int, data: bytes) -> int:
    """Bits on the wire for one base-format data frame, stuffing and IFS included."""
    if not 0 <= can_id <= 0x7FF or len(data) > 8:
        raise ValueError(f"can_id = {can_id:#x}, {len(data)} bytes; accepted: 11-bit id, 0-8 bytes")
    head = [0, *_bits(can_id, 11), 0, 0, 0, *_bits(len(data), 4)]
    for byte in data:
        head += _bits(byte, 8)
    stuffed = head + _bits(crc15(head), 15)
    return len(stuffed) + stuff_count(stuffed) + _TAIL


def worst_case_frame_bits(n_bytes: int) -> int:
    """Upper bound on the bits of a base-format frame with ``n_bytes`` of data: the
    textbook 8n + 47 + ⌊(34 + 8n − 1)/4⌋, where ⌊(33 + 8n)/4⌋ = 8 + 2n, so 55 + 10n."""
    return 55 + 10 * n_bytes


@dataclass(frozen=True)
class BusLoad:
    frames: int
    bits: int  #: with the stuffing of these frames
    worst_case_bits: int
    period_s: float
    bitrate: int

    @property
    def load(self) -> float:
        return self.bits / (self.period_s * self.bitrate)

    @property
    def worst_case_load(self) -> float:
        return self.worst_case_bits / (self.period_s * self.bitrate)


def bus_load(frames: Iterable[tuple[int, bytes]], period_s: float, bitrate: int) -> BusLoad:
    """Load of the given frames sent once per ``period_s``."""
    frames = list(frames)
    return BusLoad(
        frames=len(frames),
        bits=sum(frame_bits(i, d) for i, d in frames),
        worst_case_bits=sum(worst_case_frame_bits(len(d)) for _, d in frames),
        period_s=period_s,
        bitrate=bitrate,
    )
