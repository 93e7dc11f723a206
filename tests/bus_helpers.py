"""Shared set-up for tests on an in-process python-can ``virtual`` bus."""

from __future__ import annotations

import itertools
from contextlib import contextmanager

import can

from drivers.bus_config import BusConfig
from sim_bus.emulator import ArmEmulator
from sim_bus.faults import FaultPlan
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


def bring_up(master_bus, emu: ArmEmulator, cfg: BusConfig, sdo_timeout: float = 0.3):
    return bring_up_in_process(master_bus, emu, cfg, sdo_timeout)


def emulator(bus, cfg, plant, faults: FaultPlan | None = None) -> ArmEmulator:
    return ArmEmulator(bus, cfg, plant, faults)
