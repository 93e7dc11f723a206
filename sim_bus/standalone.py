"""The emulator on its own, on a given bus, until stopped: what ``hpfc sim`` runs.

A user points the real daemon, or ``candump``, at it; the cross-process tests run it in a
process of its own on the netns ``udp_multicast`` bus.
"""

from __future__ import annotations

import logging
import signal
import threading
from dataclasses import dataclass, field

from drivers.bus_config import BusConfig
from drivers.bus_open import open_bus
from hpfc_base.kinematics import Vec3
from hpfc_base.robot import RobotConfig
from sim_bus.emulator import ArmEmulator, EmulatorStats
from sim_bus.faults import FaultPlan
from sim_bus.pybullet_arm import PybulletArmPlant, PybulletOptions

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimOptions:
    interface: str | None = None
    channel: str | None = None
    record: str | None = None
    start_pose: Vec3 = (0.0, 0.0, 0.0)
    plant: PybulletOptions = field(default_factory=PybulletOptions)
    faults: FaultPlan | None = None


def run_emulator(
    robot: RobotConfig, cfg: BusConfig, opts: SimOptions, stop: threading.Event | None = None
) -> EmulatorStats:
    """Serve the bus until SIGINT/SIGTERM (or ``stop`` is set); return the counters."""
    stop = stop or threading.Event()
    bus = open_bus(cfg, "devices", opts.interface, opts.channel, opts.record)
    plant = None
    try:
        plant = PybulletArmPlant(robot, opts.plant)
        plant.reset(opts.start_pose)
        emu = ArmEmulator(bus, cfg, plant, opts.faults)  # ConfigError: an EDS it cannot serve
    except BaseException:
        if plant is not None:
            plant.close()
        bus.shutdown()
        raise
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        emu.power_on()
        log.info(
            "emulator ready on %s (%s): drives %s, load cell %d",
            opts.channel or cfg.channel,
            opts.interface or cfg.interface,
            [d.node_id for d in cfg.drives],
            cfg.load_cell.node_id,
        )
        while not stop.is_set():
            emu.service(0.05)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        plant.close()
        bus.shutdown()
    log.info("emulator stopped after %d SYNCs: %s", emu.stats.syncs, emu.stats)
    log.info(
        "drive states at exit: %s; NMT: %s",
        ", ".join(f"{d.cfg.node_id}: {d.sm.state.value}" for d in emu.drives),
        ", ".join(f"{n}: {s:#04x}" for n, s in emu.nmt.items()),
    )
    return emu.stats
