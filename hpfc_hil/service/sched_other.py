"""The helper threads of the loop's process and the service process run at SCHED_OTHER,
whatever the thread or the unit that started them ran at: only the loop thread is to be
real-time (a helper at the loop's FIFO priority would compete with it on the same cores)."""

from __future__ import annotations

import contextlib
import os


def become_sched_other() -> None:
    """The calling thread (Linux: ``sched_setscheduler(0, …)`` is per thread) to SCHED_OTHER;
    nothing where that is not possible."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
