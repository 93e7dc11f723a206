"""The loop's status in shared memory: written by the loop's process after every cycle,
read whole by the service process for ``status`` and ``hpfc/status``.

One :class:`~hpfc_hil.service.shm_ring.ShmBlock` holding :data:`STATUS`: the counters as
fixed-width numbers (packed in place every cycle: no allocation), then the text fields
(fault reason, causes, reaction, fault files) as JSON, encoded again only when one of them
changed (a fault, a cause that clears, a dump written), so that a normal cycle packs
numbers only. :func:`decode_status` gives the same dictionary as
:func:`hpfc_hil.service.commands.status` does for an in-process loop, so a client cannot
tell the layouts apart.
"""

from __future__ import annotations

import json
import os
import struct
from typing import Any

from hpfc_hil.service.shm_ring import ShmBlock
from hpfc_hil.service.telemetry import MODES

TEXT_BYTES = 3072
#: mode, recovering, 2 pad; last100 u32; cycles, overruns, incomplete, missed, stalls,
#: longest stall, dropped requests, telemetry written (u64); queued, dumps failed, pid (u32);
#: text length u16, 2 pad; text
STATUS = struct.Struct(f"<BB2xI8Q3IH2x{TEXT_BYTES}s")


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
        key = (sup.fault_reason, sup.causes, sup.reaction, len(files))
        if key != self._key:
            self._key = (sup.fault_reason, list(sup.causes), sup.reaction, len(files))
            text = json.dumps(
                {
                    "fault": sup.fault_reason,
                    "causes": list(sup.causes),
                    "reaction": sup.reaction,
                    "fault_files": [str(p) for p in files],
                }
            ).encode()
            while len(text) > TEXT_BYTES and files:  # the oldest files first: the newest matter
                files = files[1:]
                text = json.dumps(
                    {
                        "fault": sup.fault_reason[:500],
                        "causes": [c[:200] for c in sup.causes],
                        "reaction": sup.reaction,
                        "fault_files": [str(p) for p in files],
                    }
                ).encode()
            self._text = text[:TEXT_BYTES]
        return self._text

    def write(self, loop, telemetry_written: int) -> None:
        s, sup = loop.stats, loop.supervisor
        text = self._text_of(loop)
        dumps = loop.dumps
        self.block.write_packed(
            STATUS,
            MODES.index(sup.mode.value),
            int(sup.recovering),
            s.last100_met,
            s.cycles,
            s.overruns,
            s.incomplete_reads,
            s.missed,
            s.stalls,
            s.max_missed,
            sup.dropped,
            telemetry_written,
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
        recovering,
        last100,
        cycles,
        overruns,
        incomplete,
        missed,
        stalls,
        longest,
        dropped,
        written,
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
        "reaction": t.get("reaction", ""),
        "recovering": bool(recovering),
        "cycles": cycles,
        "overruns": overruns,
        "deadline_met_last_100": last100,
        "deadline_met_share": 1.0 - overruns / cycles if cycles else 1.0,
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
    }


class StatusReader:
    """The service process's end."""

    def __init__(self, name: str):
        self.block = ShmBlock.attach(name)

    def read(self) -> dict[str, Any] | None:
        """The status, or None while the loop has not written one yet (or a write was
        under way for every try)."""
        if self.block.writes == 0:
            return None
        raw = self.block.read()
        return None if raw is None else decode_status(raw)

    def close(self) -> None:
        self.block.close()
