"""Shared set-up for tests on an in-process python-can ``virtual`` bus."""

from __future__ import annotations

import itertools
from contextlib import contextmanager

import can

from drivers.bring_up import Master
from drivers.bus_config import BusConfig
from sim_bus.emulator import ArmEmulator
from sim_bus.faults import FaultPlan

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
    """Emulator served from a thread while the master brings the bus up; then stopped
    so that the lockstep runner can pump it."""
    emu.power_on()
    th = emu.start_thread()
    try:
        with Master(master_bus, cfg, sdo_timeout=sdo_timeout) as m:
            return m.bring_up()
    finally:
        emu.stop()
        th.join()


def emulator(bus, cfg, plant, faults: FaultPlan | None = None) -> ArmEmulator:
    return ArmEmulator(bus, cfg, plant, faults)
