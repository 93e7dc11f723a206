"""The emulated arm on an in-process python-can bus (the direct pair of
:mod:`drivers.direct_bus`, or python-can's ``virtual``), brought up and ready for a
lockstep run: what ``hpfc reproduce``, ``hpfc demo --bus`` and the bus tests stand on."""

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
from drivers.direct_bus import direct_pair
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
    cfg: BusConfig,
    plant: Plant,
    faults: FaultPlan | None = None,
    record: str | Path | None = None,
    transport: str = "direct",
) -> Iterator[InProcessArm]:
    """Master and emulator on a fresh in-process link, brought up; buses shut on exit.
    ``transport``: ``"direct"`` (:func:`drivers.direct_bus.direct_pair`, point to point,
    the fast one) or ``"virtual"`` (python-can's virtual bus, a channel others may join).
    ``record``: write the master's traffic (bring-up included) to a candump log."""
    channel = f"hpfc-in-process-{next(_channels)}"
    mbus: can.BusABC
    ebus: can.BusABC
    if transport == "direct":
        mbus, ebus = direct_pair(channel)
    elif transport == "virtual":
        mbus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        ebus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    else:
        raise ValueError(f"transport = {transport!r}; accepted: 'direct', 'virtual'")
    if record:
        mbus = BusTap(mbus, record=Path(record))
    try:
        emu = ArmEmulator(ebus, cfg, plant, faults)
        report = bring_up_in_process(mbus, emu, cfg)
        yield InProcessArm(ArmIO(mbus, cfg), emu, report)
    finally:
        mbus.shutdown()
        ebus.shutdown()
