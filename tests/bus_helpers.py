"""Shared set-up for tests on an in-process python-can ``virtual`` bus."""

from __future__ import annotations

import itertools
from contextlib import contextmanager

import can
import numpy as np

from hpfc_hil.control import RefMode
from hpfc_hil.demo import X0_REF
from sim_bus.emulator import ArmEmulator
from sim_bus.in_process import bring_up_in_process

_ids = itertools.count()


def channel() -> str:
    """A channel name no other test uses (virtual buses with one name share frames)."""
    return f"hpfc-test-{next(_ids)}"


@contextmanager
def buses(n: int):
    ch = channel()
    bs = [can.Bus(interface="virtual", channel=ch, receive_own_messages=False) for _ in range(n)]
    try:
        yield bs
    finally:
        for b in bs:
            b.shutdown()


#: the library's own helpers under the short names the tests use
bring_up = bring_up_in_process
emulator = ArmEmulator


def assert_reached_x0_then_held(trace, fx: float, force_tol: float, x0_tol: float = 1e-3) -> None:
    """The IV-B sequence did what it should: X0_ref reached at the end of the joint move,
    F_x^ref held over the last second with y held."""

    i_end = int(np.flatnonzero(trace.mode == int(RefMode.FORCE))[0]) - 1
    assert np.max(np.abs(trace.X[i_end] - np.array(X0_REF))) < x0_tol
    last = slice(len(trace.t) - 1000, None)
    assert abs(float(trace.force_filtered[last].mean()) - fx) < force_tol
    assert np.max(np.abs(trace.X[last, 1])) < 1e-3
