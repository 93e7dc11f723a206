"""Fault dumps: the ring of the last cycles, written to disk off the loop's thread.

On a fault the loop hands a *copy* of its ring (:meth:`hpfc_hil.loop.control_loop.FaultRing.snapshot`)
to :class:`FaultDumpWriter` and goes on; a writer thread saves it as
``fault-<UTC time>-cycle<N>.npz`` (unique across restarts: the time has microseconds and
the cycle is the loop's), then deletes the oldest dumps beyond ``keep``. Each dump is
written to ``<name>.tmp.npz`` and renamed when complete; a write that fails (a full disk,
a directory that went away) removes that file, and is logged and counted, never raised
into the loop. :func:`check_writable` is what the daemon runs before it touches the bus.
"""

from __future__ import annotations

import logging
import os
import queue
import tempfile
import threading
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from hpfc_hil.service.sched_other import become_sched_other

log = logging.getLogger(__name__)

PATTERN = "fault-*-cycle*.npz"
TMP_SUFFIX = ".tmp.npz"  #: the file a dump is written to before it takes its name


class FaultDirError(RuntimeError):
    """The fault directory cannot be created or written to."""


def check_writable(directory: Path) -> None:
    """Create ``directory`` if needed and write (then remove) a file in it; raise
    :class:`FaultDirError` saying why not."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=".write-check-", dir=directory)
        os.close(fd)
        os.unlink(name)
    except OSError as e:
        raise FaultDirError(f"fault_dir {str(directory)!r} is not writable: {e.strerror or e}") from None


@dataclass(frozen=True)
class Snapshot:
    """What the loop hands over: the ring's arrays (copies, oldest first) and when."""

    cycle: int
    reason: str
    arrays: dict[str, np.ndarray]
    utc: datetime


class FaultDumpWriter:
    """One thread that writes snapshots; :meth:`submit` never blocks."""

    def __init__(self, directory: Path, keep: int = 20):
        self.directory = Path(directory)
        self.keep = keep
        self.files: list[Path] = []  #: written by this process, oldest first
        self.failed = 0
        self._q: queue.SimpleQueue[Snapshot | None] = queue.SimpleQueue()
        self._t = threading.Thread(target=self._run, name="fault-dumps", daemon=True)
        self._t.start()

    def submit(self, snap: Snapshot) -> None:
        """From the loop: queue the snapshot (an unbounded queue of a few per fault)."""
        self._q.put(snap)

    def path_for(self, snap: Snapshot) -> Path:
        stamp = snap.utc.strftime("%Y%m%dT%H%M%S.%fZ")
        return self.directory / f"fault-{stamp}-cycle{snap.cycle}.npz"

    def _run(self) -> None:
        become_sched_other()
        while True:
            snap = self._q.get()
            if snap is None:
                return
            self._write(snap)

    def _write(self, snap: Snapshot) -> None:
        path = self.path_for(snap)
        try:
            self._save(snap, path)
        except Exception as e:  # OSError (a full disk, a directory gone) or numpy's own
            self.failed += 1
            reason = (e.strerror or e) if isinstance(e, OSError) else f"{type(e).__name__}: {e}"
            log.error("fault dump of cycle %d not written to %s: %s", snap.cycle, path, reason)
            return
        self.files.append(path)
        log.error("last %d cycles written to %s", len(snap.arrays["cycle"]), path)
        self._prune()

    def _save(self, snap: Snapshot, path: Path) -> None:
        """Write ``path`` through a temporary file beside it (a reader never sees half a
        file), which is removed whatever fails."""
        self.directory.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(TMP_SUFFIX)
        try:
            np.savez(tmp, reason=np.array(snap.reason), **snap.arrays)
            tmp.replace(path)
        except BaseException:
            try:
                tmp.unlink(missing_ok=True)
            except OSError as e:
                log.warning("partial fault dump %s not removed: %s", tmp, e.strerror or e)
            raise

    def _prune(self) -> None:
        dumps = sorted(self.directory.glob(PATTERN))  # the UTC stamp sorts by time
        for old in dumps[: max(0, len(dumps) - self.keep)]:
            try:
                old.unlink()
            except OSError as e:
                log.warning("old fault dump %s not removed: %s", old, e.strerror or e)
            else:
                if old in self.files:
                    self.files.remove(old)

    def close(self, timeout: float = 5.0) -> None:
        """Write what is queued, then stop (bounded)."""
        self._q.put(None)
        self._t.join(timeout)


def now_utc() -> datetime:
    return datetime.now(UTC)
