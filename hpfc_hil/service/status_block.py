"""The loop's status in shared memory: written by the loop's process after every cycle,
read whole by the service process for ``status`` and ``hpfc/status``.

One :class:`~hpfc_hil.service.shm_ring.ShmBlock` holding :data:`STATUS`: the counters as
fixed-width numbers (packed in place every cycle: no allocation), then the text fields
(fault reason, causes, fault kinds, reaction, fault files) as JSON, encoded again only when one of them
changed (a fault, a cause that clears, a dump written), so that a normal cycle packs
numbers only. :func:`decode_status` gives the same dictionary as
:func:`hpfc_hil.service.commands.status` does for an in-process loop, so a client cannot
tell the layouts apart.
"""

from __future__ import annotations

import json
import os
import struct
import time
from typing import Any

from hpfc_hil.service.commands import deadline_met_share, fault_kinds
from hpfc_hil.service.shm_ring import ShmBlock
from hpfc_hil.service.telemetry import MODES

TEXT_BYTES = 3072
#: mode, recovering, 2 pad; last100 u32; cycles, overruns, incomplete, missed, stalls,
#: longest stall, dropped requests, telemetry written, stops seen, written at [ns,
#: CLOCK_MONOTONIC] (u64); queued, dumps failed, pid (u32); text length u16, 2 pad; text
STATUS = struct.Struct(f"<BB2xI10Q3IH2x{TEXT_BYTES}s")
STALE_AFTER = 0.5  #: s without a new status: the loop is not completing cycles
READ_PATIENCE = 0.05  #: s a status read retries while a write is under way


def _encode_text(
    fault: str, causes: list[str], reaction: str, files: list[str], kinds: list[str] | None = None
) -> bytes:
    """The text fields as JSON of at most TEXT_BYTES: shortened field by field (the
    oldest files first, then the texts), never cut mid-JSON; the fault's ``kinds`` (at
    most a dozen short names) always whole."""
    kinds = kinds or []
    for n_files, limit in ((len(files), None), (4, None), (1, 400), (0, 200)):
        kept = files[len(files) - n_files :] if n_files else []
        cut = (lambda t: t) if limit is None else (lambda t, n=limit: t if len(t) <= n else t[:n] + "…")
        text = json.dumps(
            {
                "fault": cut(fault),
                "causes": [cut(c) for c in causes[:8]],
                "fault_kinds": kinds,
                "reaction": reaction,
                "fault_files": kept,
            }
        ).encode()
        if len(text) <= TEXT_BYTES:
            return text
    last = {"fault": fault[:100], "causes": [], "fault_kinds": kinds, "reaction": reaction, "fault_files": []}
    return json.dumps(last).encode()


class StatusWriter:
    """The loop process's end (it owns the segment)."""

    def __init__(self, name: str):
        self.block = ShmBlock.create(name, STATUS.size)
        self._key: tuple = ()
        self._text = b"{}"
        self._pid = os.getpid()

    def _text_of(self, loop) -> bytes:
        sup = loop.supervisor
        dumps = loop.dumps
        files = dumps.files if dumps is not None else []
        # the newest file too: once fault_dumps_keep files exist the count stays the same
        key = (
            sup.fault_reason,
            sup.causes,
            sup.reaction,
            len(files),
            files[-1] if files else None,
            sup.fault_kinds,
        )
        if key != self._key:
            self._key = (*key[:1], list(sup.causes), *key[2:])
            self._text = _encode_text(
                sup.fault_reason, list(sup.causes), sup.reaction, [str(p) for p in files], fault_kinds(sup)
            )
        return self._text

    def write(self, loop, telemetry_written: int, stops_seen: int = 0) -> None:
        s, sup = loop.stats, loop.supervisor
        text = self._text_of(loop)
        dumps = loop.dumps
        self.block.write_packed(
            STATUS,
            MODES.index(sup.mode.value),
            int(sup.recovering) | int(sup.stop_latched) << 1,  # flags: one byte
            s.last100_met,
            s.cycles,
            s.overruns,
            s.incomplete_reads,
            s.missed,
            s.stalls,
            s.max_missed,
            sup.dropped,
            telemetry_written,
            stops_seen,
            time.monotonic_ns(),
            sup.queued,
            dumps.failed if dumps is not None else 0,
            self._pid,
            len(text),
            text,
        )

    def close(self) -> None:
        self.block.close()


def decode_status(raw: bytes) -> dict[str, Any]:
    """The block's bytes → the ``status`` dictionary (telemetry counters are the reader's
    to add: ``queued`` is in ``_telemetry_written``, published/dropped are the service's)."""
    (
        mode,
        flags,
        last100,
        cycles,
        overruns,
        incomplete,
        missed,
        stalls,
        longest,
        dropped,
        written,
        stops_seen,
        written_ns,
        queued,
        dumps_failed,
        pid,
        n,
        text,
    ) = STATUS.unpack(raw)
    t = json.loads(text[:n].decode("utf-8")) if n else {}
    return {
        "mode": MODES[mode] if mode < len(MODES) else f"unknown ({mode})",
        "fault": t.get("fault", ""),
        "causes": t.get("causes", []),
        "fault_kinds": t.get("fault_kinds", []),
        "reaction": t.get("reaction", ""),
        "recovering": bool(flags & 1),
        "stop_latched": bool(flags & 2),
        "cycles": cycles,
        "overruns": overruns,
        "deadline_met_last_100": last100,
        "deadline_met_share": deadline_met_share(overruns, cycles),
        "incomplete_reads": incomplete,
        "missed": missed,
        "stalls": stalls,
        "longest_stall_cycles": longest,
        "requests_queued": queued,
        "requests_dropped": dropped,
        "fault_files": t.get("fault_files", []),
        "fault_dumps_failed": dumps_failed,
        "_telemetry_written": written,
        "_loop_pid": pid,
        "_stops_seen": stops_seen,
        "status_age_s": max(0.0, (time.monotonic_ns() - written_ns) / 1e9),
    }


class StatusReader:
    """The service process's end.

    The loop's process can be preempted in the middle of a write (a loaded machine: the
    sequence stays odd for a whole scheduler slice). A read then retries for up to
    :data:`READ_PATIENCE` s, sleeping between rounds of tries so that the writer gets the
    core, and if every try still met a write under way it gives the last status it read
    whole: its ``status_age_s`` is its true age, so ``stale`` says what it means. Only a
    reader that has never read a status gives None (the service says ``starting``)."""

    def __init__(self, name: str):
        self.block = ShmBlock.attach(name)
        self._last: bytes | None = None  #: the last payload read whole
        self.fallbacks = 0  #: reads that gave the last status because a write was under way

    def read(self) -> dict[str, Any] | None:
        """The status, or None while the loop has not written one yet (and none was read)."""
        if self.block.writes == 0 and self._last is None:
            return None
        raw = self._read_whole()
        if raw is None:
            if self._last is None:
                return None
            self.fallbacks += 1
            raw = self._last
        self._last = raw
        return decode_status(raw)

    def _read_whole(self) -> bytes | None:
        deadline = time.monotonic() + READ_PATIENCE
        while True:
            raw = self.block.read(tries=200)
            if raw is not None or time.monotonic() >= deadline:
                return raw
            time.sleep(0.0005)

    def close(self) -> None:
        self.block.close()
