"""Fixed-size records between two processes through POSIX shared memory, without locks:
a single-producer ring (:class:`ShmRing`) and a single-writer block (:class:`ShmBlock`).

The loop's process writes, its sibling reads (telemetry, status), or the other way round
(requests in :mod:`hpfc_hil.service.shm_mailbox`). Neither side ever waits for the other:
a writer that finds no room either overwrites the oldest record (``lossless=False``: the
telemetry; readers count what they missed) or refuses (``lossless=True``: requests and
verdicts, nothing may be lost; the writer says "full" and its caller decides).

Layout of a ring (little-endian, every counter 8-byte aligned)::

    header (64 B): magic "HPFCRNG1", record_size u32, capacity u32, lossless u32, pad,
                   written u64 (records published), read u64 (lossless: records consumed),
                   epoch u64 (the writer's start, to tell a restarted writer)
    capacity × slot: stamp u64, payload record_size bytes (padded to 8)

Each slot is a sequence lock. To publish record w (counting from 0) the writer stores
stamp = 2w + 1 (being written), the payload, stamp = 2w + 2, then written = w + 1. A reader
of record r copies the payload between two reads of the stamp and keeps it only if both
read 2r + 2: a slot the writer has begun to overwrite meanwhile is counted in
``dropped`` and skipped, never returned torn. The counters and stamps are aligned 8-byte
numpy stores, single-copy atomic on x86-64 and aarch64; the order in which another core
sees the stores is x86-64's (TSO). On a weaker memory model (aarch64) Python cannot issue
the fences a sequence lock needs, so these channels are for x86-64 controller PCs (the
machine class of docs/architecture.md).

A reader that attaches late starts at the oldest record still held (``start="oldest"``)
or at the next one to be written (``"newest"``). The writer allocates nothing per record
when it packs in place (:meth:`ShmRing.push_packed`).
"""

from __future__ import annotations

import contextlib
import os
import struct
import time
from multiprocessing import shared_memory
from typing import Any

import numpy as np

MAGIC_RING = b"HPFCRNG1"
MAGIC_BLOCK = b"HPFCBLK1"
_HEADER = struct.Struct("<8sIII4x")  # magic, record_size, capacity, lossless (24 B)
_HEADER_SIZE = 64  #: header bytes before the first slot (counters at 24, 32, 40)
_WRITTEN, _READ, _EPOCH = 0, 1, 2  # indices in the header's u64 counters


class ShmLayoutError(ValueError):
    """A shared-memory segment that is not the channel asked for (name, size or kind)."""


def _stride(record_size: int) -> int:
    return 8 + (record_size + 7) // 8 * 8


def _attach_untracked(name: str) -> shared_memory.SharedMemory:
    """Open an existing segment without Python's resource tracker taking it for its own:
    up to Python 3.12 an attach registers the segment as a creation does, and the tracker
    (shared with the parent by multiprocessing's children) would unlink it when this
    process ends, or lose the creator's registration if this one unregistered it. The
    creator alone is tracked and unlinks."""
    from multiprocessing import resource_tracker  # noqa: PLC0415

    register = resource_tracker.register
    resource_tracker.register = lambda *a, **k: None  # type: ignore[assignment]
    try:
        return shared_memory.SharedMemory(name=name)
    finally:
        resource_tracker.register = register  # type: ignore[assignment]


class _Segment:
    """What a ring and a block share: the mapping, who owns it, attach and close."""

    _shm: shared_memory.SharedMemory
    owner: bool

    def _drop_views(self) -> None:
        """Let go of the numpy views and the buffer before the mapping closes."""
        raise NotImplementedError

    @classmethod
    def _attach(cls, name: str, **kwargs: Any):
        shm = _attach_untracked(name)
        try:
            return cls(shm, owner=False, **kwargs)  # type: ignore[call-arg]
        except Exception:
            shm.close()
            raise

    @property
    def name(self) -> str:
        return self._shm.name

    def close(self) -> None:
        """Let go of the mapping; the owner also removes the segment."""
        self._drop_views()
        self._shm.close()
        if self.owner:
            with contextlib.suppress(FileNotFoundError):
                self._shm.unlink()


class ShmRing(_Segment):
    """One end of a ring; :meth:`create` (the owner, usually the writer) or :meth:`attach`."""

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool, start: str = "oldest"):
        self._shm = shm
        self.owner = owner
        buf = shm.buf
        magic, self.record_size, self.capacity, lossless = _HEADER.unpack_from(buf, 0)
        if magic != MAGIC_RING:
            raise ShmLayoutError(f"shared memory {shm.name!r} is not an hpfc ring (magic {magic!r})")
        self.lossless = bool(lossless)
        self._stride = _stride(self.record_size)
        need = _HEADER_SIZE + self.capacity * self._stride
        if shm.size < need:
            raise ShmLayoutError(f"shared memory {shm.name!r} has {shm.size} bytes; the ring needs {need}")
        self._ctr = np.ndarray((3,), dtype="<u8", buffer=buf, offset=24)
        self._stamps = np.ndarray(
            (self.capacity,), dtype="<u8", buffer=buf, offset=_HEADER_SIZE, strides=(self._stride,)
        )
        self._buf = buf
        #: this reader's next record
        if start not in ("oldest", "newest"):
            raise ValueError(f"start = {start!r}; accepted: 'oldest', 'newest'")
        w = int(self._ctr[_WRITTEN])
        if self.lossless:
            self.next = int(self._ctr[_READ])
        else:
            self.next = w if start == "newest" else max(0, w - self.capacity)
        self.dropped = 0  #: records this reader missed (overwritten before it read them)
        self.refused = 0  #: records this writer could not publish (lossless, full)

    # --- opening -------------------------------------------------------------------------
    @classmethod
    def create(cls, name: str | None, record_size: int, capacity: int, lossless: bool = False) -> ShmRing:
        if not (1 <= record_size <= 65536 and 2 <= capacity <= 1 << 24):
            raise ValueError(
                f"record_size = {record_size!r}, capacity = {capacity!r}; "
                "accepted: record_size 1-65536, capacity 2-16777216"
            )
        size = _HEADER_SIZE + capacity * _stride(record_size)
        shm = shared_memory.SharedMemory(name=name, create=True, size=size)
        shm.buf[:size] = bytes(size)
        _HEADER.pack_into(shm.buf, 0, MAGIC_RING, record_size, capacity, int(lossless))
        ring = cls(shm, owner=True)
        ring._ctr[_EPOCH] = time.time_ns() ^ os.getpid()
        return ring

    @classmethod
    def attach(cls, name: str, start: str = "oldest") -> ShmRing:
        return cls._attach(name, start=start)

    @property
    def epoch(self) -> int:
        return int(self._ctr[_EPOCH])

    def _drop_views(self) -> None:
        self._ctr = self._stamps = None  # type: ignore[assignment]
        self._buf = None  # type: ignore[assignment]

    # --- writer ---------------------------------------------------------------------------
    @property
    def written(self) -> int:
        """Records published so far."""
        return int(self._ctr[_WRITTEN])

    def _begin(self) -> int:
        """The payload offset for the next record, or -1 (lossless and full)."""
        w = int(self._ctr[_WRITTEN])
        if self.lossless and w - int(self._ctr[_READ]) >= self.capacity:
            self.refused += 1
            return -1
        i = w % self.capacity
        self._stamps[i] = 2 * w + 1
        return _HEADER_SIZE + i * self._stride + 8

    def _publish(self) -> None:
        w = int(self._ctr[_WRITTEN])
        self._stamps[w % self.capacity] = 2 * w + 2
        self._ctr[_WRITTEN] = w + 1

    def push(self, data: bytes) -> bool:
        """Publish one record (``len(data)`` ≤ record_size; the rest zero-filled). False:
        lossless and full (nothing written)."""
        n = len(data)
        if n > self.record_size:
            raise ValueError(f"record of {n} bytes; accepted: at most {self.record_size}")
        off = self._begin()
        if off < 0:
            return False
        self._buf[off : off + n] = data
        if n < self.record_size:
            self._buf[off + n : off + self.record_size] = bytes(self.record_size - n)
        self._publish()
        return True

    def push_packed(self, st: struct.Struct, *values: Any) -> bool:
        """Pack ``values`` with ``st`` straight into the next slot (no bytes object)."""
        if st.size > self.record_size:
            raise ValueError(f"record of {st.size} bytes; accepted: at most {self.record_size}")
        off = self._begin()
        if off < 0:
            return False
        st.pack_into(self._buf, off, *values)
        self._publish()
        return True

    @property
    def free(self) -> int:
        """Records a lossless ring can still take before its reader reads (a lossy one:
        always its capacity)."""
        if not self.lossless:
            return self.capacity
        return self.capacity - (int(self._ctr[_WRITTEN]) - int(self._ctr[_READ]))

    # --- reader ---------------------------------------------------------------------------
    @property
    def available(self) -> int:
        """Records published and not yet read by this reader (some may be overwritten)."""
        return max(0, int(self._ctr[_WRITTEN]) - self.next)

    def pop(self) -> bytes | None:
        """The next record this reader has not read, or None. Records overwritten before
        they could be read are counted in ``dropped`` and skipped."""
        while True:
            w = int(self._ctr[_WRITTEN])
            r = self.next
            if r >= w:
                return None
            if not self.lossless and w - r > self.capacity:  # lapped: the oldest are gone
                self.dropped += w - r - self.capacity
                r = self.next = w - self.capacity
            i = r % self.capacity
            want = 2 * r + 2
            s1 = int(self._stamps[i])
            off = _HEADER_SIZE + i * self._stride + 8
            data = bytes(self._buf[off : off + self.record_size])
            s2 = int(self._stamps[i])
            self.next = r + 1
            if self.lossless:  # the slot is free for the writer again
                self._ctr[_READ] = r + 1
            if s1 == want and s2 == want:
                return data
            self.dropped += 1  # overwritten while (or before) it was copied: skipped, not torn

    def drain(self, limit: int | None = None) -> list[bytes]:
        """Every record waiting (at most ``limit``)."""
        out: list[bytes] = []
        while limit is None or len(out) < limit:
            rec = self.pop()
            if rec is None:
                break
            out.append(rec)
        return out


class ShmBlock(_Segment):
    """A fixed-size block one process writes and others read whole (the loop's status):
    a sequence lock around the payload. :meth:`read` retries while a write is under way
    and gives up (None) after ``tries``; a writer never waits."""

    _OFF_SEQ = 16  # magic 8, size u32, pad 4, seq u64, payload from 24 (8-aligned: 24)

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool):
        self._shm, self.owner = shm, owner
        magic, self.size = struct.unpack_from("<8sI", shm.buf, 0)
        if magic != MAGIC_BLOCK:
            raise ShmLayoutError(f"shared memory {shm.name!r} is not an hpfc block (magic {magic!r})")
        if shm.size < 24 + self.size:
            raise ShmLayoutError(
                f"shared memory {shm.name!r} has {shm.size} bytes; the block needs {24 + self.size}"
            )
        self._seq = np.ndarray((1,), dtype="<u8", buffer=shm.buf, offset=self._OFF_SEQ)
        self._buf = shm.buf
        self.torn_retries = 0  #: reads repeated because a write was under way

    @classmethod
    def create(cls, name: str | None, size: int) -> ShmBlock:
        if not 1 <= size <= 1 << 20:
            raise ValueError(f"size = {size!r}; accepted: 1-1048576 bytes")
        shm = shared_memory.SharedMemory(name=name, create=True, size=24 + size)
        shm.buf[: 24 + size] = bytes(24 + size)
        struct.pack_into("<8sI", shm.buf, 0, MAGIC_BLOCK, size)
        return cls(shm, owner=True)

    @classmethod
    def attach(cls, name: str) -> ShmBlock:
        return cls._attach(name)

    @property
    def writes(self) -> int:
        """Completed writes so far."""
        return int(self._seq[0]) // 2

    def write_packed(self, st: struct.Struct, *values: Any) -> None:
        s = int(self._seq[0])
        s += s & 1  # a writer killed mid-write left it odd: carry on from the next even value
        self._seq[0] = s + 1  # odd: being written
        st.pack_into(self._buf, 24, *values)
        self._seq[0] = s + 2

    def read(self, tries: int = 1000) -> bytes | None:
        for _ in range(tries):
            s1 = int(self._seq[0])
            if s1 % 2 == 0:
                data = bytes(self._buf[24 : 24 + self.size])
                if int(self._seq[0]) == s1:
                    return data
            self.torn_retries += 1
        return None

    def words(self, n: int) -> np.ndarray:
        """The payload as ``n`` little-endian u64 words, outside the sequence lock: each
        word a single-copy-atomic store of its own (for a writer that must never leave
        the block unreadable, e.g. one that can be preempted or killed mid-write)."""
        if 8 * n > self.size:
            raise ValueError(f"{n} words; accepted: at most {self.size // 8}")
        return np.ndarray((n,), dtype="<u8", buffer=self._buf, offset=24)

    def repair(self) -> bool:
        """For a new writer: a write its predecessor did not finish (killed mid-write)
        left the sequence odd and every read failing; close it (the payload may be half
        old, half new: the caller decides what it means). True if it was needed."""
        s = int(self._seq[0])
        if s & 1:
            self._seq[0] = s + 1
            return True
        return False

    def _drop_views(self) -> None:
        self._seq = None  # type: ignore[assignment]
        self._buf = None  # type: ignore[assignment]
