"""Telemetry: one binary sample per cycle, published off the control loop's critical path.

Layout (little-endian, version 2; ``SAMPLE.size`` = 120 bytes):

| field | type | |
|---|---|---|
| version | u16 | 2 |
| mode | u8 | index in :data:`MODES` |
| saturated | u8 | bit i: joint i+1 at its limit |
| cycle | u32 | |
| t | f64 | loop time [s] |
| q_hat, dq_hat, tau_d_hat | 9 × f32 | IDOB estimates [rad, rad/s, N m] |
| q_ref | 3 × f32 | joint set point [rad] |
| X_hat, X_ref | 6 × f32 | [m, m, rad] |
| force, fx_ref | 2 × f32 | low-passed load cell and F_x^ref [N] |
| tau | 3 × f32 | torque sent [N m] |
| latency, compute | 2 × f32 | wake-up latency and compute time [s] |
| missed | u32 | deadlines skipped by the clock since the start (stalls), cumulative |

:class:`TelemetryQueue` is what the loop sees: a non-blocking append to a bounded deque;
a sample that does not fit is counted in ``dropped``, never lost silently. A publisher
thread drains it (``drain``) and puts each sample on Zenoh. :func:`decode_many` reads
many samples at once into a numpy record array (the dashboard, recordings).
"""

from __future__ import annotations

import struct
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

VERSION = 2
MODES = ("idle", "position", "force", "hold", "fault", "stopped")
SAMPLE = struct.Struct("<HBBId" + "f" * 25 + "I")

#: the same layout as a numpy record, for decoding many samples at once
DTYPE = np.dtype(
    [
        ("version", "<u2"),
        ("mode", "u1"),
        ("saturated", "u1"),
        ("cycle", "<u4"),
        ("t", "<f8"),
        ("q_hat", "<f4", 3),
        ("dq_hat", "<f4", 3),
        ("tau_d_hat", "<f4", 3),
        ("q_ref", "<f4", 3),
        ("X_hat", "<f4", 3),
        ("X_ref", "<f4", 3),
        ("force", "<f4"),
        ("fx_ref", "<f4"),
        ("tau", "<f4", 3),
        ("latency", "<f4"),
        ("compute", "<f4"),
        ("missed", "<u4"),
    ]
)
assert DTYPE.itemsize == SAMPLE.size


@dataclass(frozen=True)
class TelemetrySample:
    cycle: int
    t: float
    mode: str
    saturated: tuple[bool, bool, bool]
    q_hat: tuple[float, float, float]
    dq_hat: tuple[float, float, float]
    tau_d_hat: tuple[float, float, float]
    q_ref: tuple[float, float, float]
    X_hat: tuple[float, float, float]
    X_ref: tuple[float, float, float]
    force: float
    fx_ref: float
    tau: tuple[float, float, float]
    latency: float
    compute: float
    missed: int = 0  #: deadlines skipped since the start (cumulative)


def encode(s: TelemetrySample) -> bytes:
    sat = sum(1 << i for i, f in enumerate(s.saturated) if f)
    return SAMPLE.pack(
        VERSION,
        MODES.index(s.mode),
        sat,
        s.cycle,
        s.t,
        *s.q_hat,
        *s.dq_hat,
        *s.tau_d_hat,
        *s.q_ref,
        *s.X_hat,
        *s.X_ref,
        s.force,
        s.fx_ref,
        *s.tau,
        s.latency,
        s.compute,
        s.missed,
    )


def decode(data: bytes) -> TelemetrySample:
    if len(data) != SAMPLE.size:
        raise ValueError(
            f"telemetry sample of {len(data)} bytes; accepted: {SAMPLE.size} (version {VERSION})"
        )
    v = SAMPLE.unpack(data)
    if v[0] != VERSION:
        raise ValueError(f"telemetry version {v[0]}; accepted: {VERSION}")
    f = v[5:30]

    def t3(i: int) -> tuple[float, float, float]:
        return (f[i], f[i + 1], f[i + 2])

    return TelemetrySample(
        cycle=v[3],
        t=v[4],
        mode=MODES[v[1]],
        saturated=tuple(bool(v[2] >> i & 1) for i in range(3)),  # type: ignore[arg-type]
        q_hat=t3(0),
        dq_hat=t3(3),
        tau_d_hat=t3(6),
        q_ref=t3(9),
        X_hat=t3(12),
        X_ref=t3(15),
        force=f[18],
        fx_ref=f[19],
        tau=t3(20),
        latency=f[23],
        compute=f[24],
        missed=v[30],
    )


def decode_many(data: bytes) -> np.ndarray:
    """Concatenated samples → a record array of :data:`DTYPE` (one row per cycle)."""
    if len(data) % SAMPLE.size:
        raise ValueError(
            f"telemetry of {len(data)} bytes is not a whole number of {SAMPLE.size}-byte samples"
        )
    rows = np.frombuffer(data, dtype=DTYPE)
    bad = rows["version"] != VERSION
    if bad.any():
        v = int(rows["version"][bad][0])
        at = int(np.flatnonzero(bad)[0])
        raise ValueError(f"telemetry version {v} in sample {at}; accepted: {VERSION}")
    if rows.size and int(rows["mode"].max()) >= len(MODES):
        raise ValueError(f"telemetry mode index {int(rows['mode'].max())}; accepted: 0-{len(MODES) - 1}")
    return rows


class TelemetryQueue:
    """Bounded hand-over from the loop to the publisher thread, without locks on the
    loop's side (a deque append is atomic)."""

    def __init__(self, capacity: int = 10_000):
        self._q: deque[bytes] = deque()
        self.capacity = capacity
        self.dropped = 0
        self.queued = 0
        self.published = 0

    def push(self, sample: bytes) -> None:
        if len(self._q) >= self.capacity:
            self.dropped += 1
            return
        self._q.append(sample)
        self.queued += 1

    def drain(self, publish: Callable[[bytes], None], limit: int = 1000) -> int:
        n = 0
        while n < limit:
            try:
                data = self._q.popleft()
            except IndexError:
                break
            publish(data)
            n += 1
        self.published += n
        return n


class PublisherThread:
    """Drains a :class:`TelemetryQueue` into ``publish`` until stopped."""

    def __init__(self, queue: TelemetryQueue, publish: Callable[[bytes], None], period: float = 0.002):
        self.queue, self.publish, self.period = queue, publish, period
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, name="telemetry", daemon=True)

    def start(self) -> PublisherThread:
        self._t.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self.queue.drain(self.publish):
                self._stop.wait(self.period)
        self.queue.drain(self.publish, limit=10**9)

    def stop(self) -> None:
        self._stop.set()
        self._t.join(timeout=5)
