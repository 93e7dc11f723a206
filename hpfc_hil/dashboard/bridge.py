"""Zenoh telemetry → Rerun, in batches.

Zenoh's callback only appends the sample's bytes (and, when asked, its arrival time) to
a deque; a flush thread wakes every ``batch_period`` seconds, decodes everything that
arrived in one go (:func:`hpfc_hil.service.telemetry.decode_many`) and hands the same
rows to each of its loggers (:class:`RowSink`):
:class:`~hpfc_hil.dashboard.columns.TelemetryLogger` — one ``send_columns`` per entity per
batch, which is what keeps up with 1 kHz — and :class:`~hpfc_hil.dashboard.mcap_sink.McapSink`
for an MCAP file. The status JSON (10 Hz) is watched for fault reasons, which go to the
text log.

Counters: ``received`` (samples in), ``sent`` (rows handed to the loggers), ``gaps`` (cycle
numbers missing in the stream, i.e. lost before the bridge), ``rejected`` (samples of
the wrong size or version, counted and skipped, never sent).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import BinaryIO, Protocol

import numpy as np
import zenoh

from hpfc_hil.config import RobotConfig
from hpfc_hil.service.telemetry import SAMPLE, decode_many
from hpfc_hil.service.zenoh_io import AUDIT_KEY, STATUS_KEY, TELEMETRY_KEY

log = logging.getLogger(__name__)


class RowSink(Protocol):
    """What the bridge hands the decoded rows and the text events to."""

    robot: RobotConfig

    def send(self, rows: np.ndarray) -> None:
        """One batch of telemetry rows (:data:`~hpfc_hil.service.telemetry.DTYPE`), cycle order."""
        ...

    def event(self, t: float, text: str, level: str = "INFO") -> None:
        """One line of text at loop time ``t`` [s]."""
        ...


@dataclass
class BridgeCounters:
    received: int = 0
    sent: int = 0
    gaps: int = 0
    rejected: int = 0
    batches: int = 0
    #: status messages received (parsed or not)
    statuses: int = 0
    audits: int = 0  #: accepted-command messages logged
    audits_rejected: int = 0  #: audit messages that did not parse
    #: per sample sent, when asked (``keep_times``): cycle, arrival and hand-over [ns, CLOCK_MONOTONIC]
    times: list[np.ndarray] = field(default_factory=list)


class Bridge:
    def __init__(
        self,
        session: zenoh.Session,
        loggers: RowSink | list[RowSink],
        batch_period: float = 0.05,
        raw_out: BinaryIO | None = None,
        keep_times: bool = False,
    ):
        self.loggers = loggers if isinstance(loggers, list) else [loggers]
        self.batch_period, self.raw_out = batch_period, raw_out
        self.keep_times = keep_times
        self.counters = BridgeCounters()
        self._q: deque[tuple[bytes, int]] = deque()
        self._last_cycle: int | None = None
        self._last_fault = ""
        #: deadlines the loop skipped, as last seen: a row's time is (cycle + missed) x T,
        #: so an event named by its cycle is placed the same way
        self._missed = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rerun-bridge", daemon=True)
        self._subs = [
            session.declare_subscriber(TELEMETRY_KEY, self._on_sample),
            session.declare_subscriber(STATUS_KEY, self._on_status),
            session.declare_subscriber(AUDIT_KEY, self._on_audit),
        ]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._q.append((sample.payload.to_bytes(), time.monotonic_ns() if self.keep_times else 0))
        self.counters.received += 1

    def _on_status(self, sample: zenoh.Sample) -> None:
        self.counters.statuses += 1
        try:
            st = json.loads(sample.payload.to_string())
        except ValueError:
            return
        fault = st.get("fault", "") if isinstance(st, dict) else ""
        if isinstance(st, dict) and isinstance(st.get("missed"), int):
            self._missed = st["missed"]
        if fault and fault != self._last_fault:
            t = (st.get("cycles", 0) + self._missed) * self.loggers[0].robot.sample_time
            reaction = st.get("reaction", "")
            text = f"fault: {fault}" + (f" (reaction: {reaction})" if reaction else "")
            for lg in self.loggers:
                lg.event(t, text, "ERROR")
        self._last_fault = fault

    def _on_audit(self, sample: zenoh.Sample) -> None:
        """An accepted command (the daemon's audit): one line of the text log."""
        try:
            a = json.loads(sample.payload.to_string())
            cycle = int(a.get("cycle") or 0)
            text = f"{a['command']} from {a['from']}: accepted" + (f" (cycle {cycle})" if cycle else "")
        except (ValueError, KeyError, TypeError, AttributeError):
            self.counters.audits_rejected += 1
            return
        self.counters.audits += 1
        t = (cycle + self._missed) * self.loggers[0].robot.sample_time
        for lg in self.loggers:
            lg.event(t, text, "INFO")

    def start(self) -> Bridge:
        self._thread.start()
        return self

    def flush(self) -> int:
        """Decode and send everything that has arrived; returns the rows sent."""
        items = []
        while True:
            try:
                items.append(self._q.popleft())
            except IndexError:
                break
        if not items:
            return 0
        good = [(d, t) for d, t in items if len(d) == SAMPLE.size]
        self.counters.rejected += len(items) - len(good)
        if not good:
            return 0
        data = b"".join(d for d, _ in good)
        try:
            rows = decode_many(data)
        except ValueError as e:  # a wrong version somewhere: fall back to one by one
            log.warning("telemetry batch rejected in part: %s", e)
            keep = [i for i, (d, _) in enumerate(good) if self._decodes(d)]
            self.counters.rejected += len(good) - len(keep)
            good = [good[i] for i in keep]
            rows = decode_many(b"".join(d for d, _ in good)) if good else np.zeros(0)
        if rows.size == 0:
            return 0
        order = np.argsort(rows["cycle"], kind="stable")
        rows = rows[order]
        cyc = rows["cycle"].astype(np.int64)
        first = cyc[0] if self._last_cycle is None else self._last_cycle + 1
        steps = np.diff(np.concatenate([[first - 1], cyc]))
        self.counters.gaps += int(np.clip(steps - 1, 0, None).sum())
        self._last_cycle = int(cyc[-1])
        self._missed = int(rows["missed"][-1])
        for lg in self.loggers:
            lg.send(rows)
        if self.raw_out is not None:
            self.raw_out.write(rows.tobytes())
        done = time.monotonic_ns()
        if self.keep_times:
            arrived = np.array([t for _, t in good], dtype=np.int64)[order]
            self.counters.times.append(np.column_stack([cyc, arrived, np.full(cyc.size, done)]))
        self.counters.sent += rows.size
        self.counters.batches += 1
        return int(rows.size)

    @staticmethod
    def _decodes(d: bytes) -> bool:
        try:
            decode_many(d)
        except ValueError:
            return False
        return True

    def _run(self) -> None:
        """Flush every ``batch_period`` on absolute deadlines (the flush's own time does
        not add to the wait)."""
        next_t = time.monotonic()
        while True:
            next_t += self.batch_period
            if self._stop.wait(max(0.0, next_t - time.monotonic())):
                return
            try:
                self.flush()
            except Exception:  # a bad batch must not end the bridge
                log.exception("telemetry batch could not be sent to the dashboard's sinks")

    def stop(self) -> BridgeCounters:
        """Stop, after sending whatever is still queued."""
        for s in self._subs:
            s.undeclare()
        self._stop.set()
        self._thread.join(timeout=5)
        self.flush()
        return self.counters
