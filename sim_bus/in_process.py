"""The emulated arm on an in-process python-can ``virtual`` bus, brought up and ready for
a lockstep run: what ``hpfc demo --bus`` and the bus tests stand on."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import can

from drivers.arm_io import ArmIO
from drivers.bring_up import BringUpReport, Master
from drivers.bus_config import BusConfig
from drivers.bus_open import BusTap
from sim_bus.emulator import ArmEmulator, Plant
from sim_bus.faults import FaultPlan

_channels = itertools.count()


@dataclass
class InProcessArm:
    io: ArmIO
    emulator: ArmEmulator
    report: BringUpReport


def bring_up_in_process(
    master_bus: can.BusABC, emu: ArmEmulator, cfg: BusConfig, sdo_timeout: float = 5.0
) -> BringUpReport:
    """Serve the emulator from a thread while the master brings the bus up, then stop
    the thread so that a lockstep runner can pump the emulator itself. The SDO timeout is
    long: in one process nothing is lost on the way, and a VM that freezes for a second or
    two (this one does) would otherwise time out an answer that is on its way."""
    emu.power_on()
    with emu.serving(), Master(master_bus, cfg, sdo_timeout=sdo_timeout) as m:
        return m.bring_up()


@contextmanager
def in_process_arm(
    cfg: BusConfig, plant: Plant, faults: FaultPlan | None = None, record: str | Path | None = None
) -> Iterator[InProcessArm]:
    """Master and emulator on a fresh virtual channel, brought up; buses shut on exit.
    ``record``: write the master's traffic (bring-up included) to a candump log."""
    channel = f"hpfc-in-process-{next(_channels)}"
    mbus: can.BusABC = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    if record:
        mbus = BusTap(mbus, record=Path(record))
    ebus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        emu = ArmEmulator(ebus, cfg, plant, faults)
        report = bring_up_in_process(mbus, emu, cfg)
        yield InProcessArm(ArmIO(mbus, cfg), emu, report)
    finally:
        mbus.shutdown()
        ebus.shutdown()
