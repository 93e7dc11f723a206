"""``hpfc daemon``: bring the bus up, then run the 1 kHz loop on real deadlines, serve
commands and publish telemetry over Zenoh, and talk to systemd.

* ``--sim``: the emulated arm (PyBullet behind emulated CiA 402 drives and load cell) in
  this process, on a python-can virtual bus, served by its own thread — the embedded
  default for trying the daemon without hardware. Otherwise the bus of ``bus.yaml``.
* systemd: READY=1 once the drives are in *operation enabled*; STATUS= with the mode;
  WATCHDOG=1 only while the loop is healthy (not in fault, and at least half of the last
  100 cycles on time); STOPPING=1 on shutdown.
* SIGTERM / SIGINT: zero torque, drives disabled (controlword 0, NMT stop), exit 0.
* ``fault_reset`` after a bus fault: the loop thread brings the bus up again between two
  cycles (:mod:`hpfc_hil.recovery`), so that a power-cycled drive or a restarted emulator
  can be used again without restarting the daemon.

Settings come from ``config/service.yaml`` (:class:`hpfc_hil.config.service.ServiceConfig`).
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import zenoh

from drivers import cia402 as ds
from drivers.arm_io import ArmIO
from drivers.bring_up import Master
from drivers.bus_config import BusConfig
from drivers.bus_open import open_bus
from hpfc_hil.config import ControllerConfig, RobotConfig, default_config_dir
from hpfc_hil.config.service import ServiceConfig
from hpfc_hil.control import make_controller
from hpfc_hil.demo import q0_reference
from hpfc_hil.recovery import FaultResetSlot, recover
from hpfc_hil.rt_loop import ControlLoop, RealTimeClock, apply_realtime
from hpfc_hil.sd_notify import Notifier
from hpfc_hil.supervisor import Mode, Supervisor
from hpfc_hil.telemetry import PublisherThread, TelemetryQueue
from hpfc_hil.zenoh_io import CommandServer, session_config

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DaemonOptions:
    service: ServiceConfig = field(default_factory=ServiceConfig)
    sim: bool = False
    interface: str | None = None  #: override bus.yaml's interface
    channel: str | None = None  #: override bus.yaml's channel
    seconds: float | None = None  #: stop by itself after this long (tests, demos)
    #: --sim: the earliest time the emulated mount is put in place [s of loop time]; it waits
    #: anyway until the arm is out of its way (the stretched start pose lies through it)
    sim_mount_from: float = 0.0
    #: where a relative ``zenoh_config`` is looked up: the service file's directory
    #: (default: the config dir)
    config_dir: Path | None = None


def _disable_drives(master: Master, cfg: BusConfig) -> None:
    for d in cfg.drives:
        try:
            master.ports[d.node_id].write(ds.CONTROLWORD, 0, "H", ds.CW_DISABLE_VOLTAGE)
        except Exception as e:
            log.warning("node %d: disable failed: %s", d.node_id, e)
    master.nmt(0x02)


def run_daemon(
    robot: RobotConfig, ctrl_cfg: ControllerConfig, bus_cfg: BusConfig, opts: DaemonOptions
) -> int:
    svc = opts.service
    notifier = Notifier()
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGTERM, signal.SIGINT)}
    emu = emu_thread = plant = None
    if opts.sim:
        from sim_bus.emulator import ArmEmulator  # noqa: PLC0415 - PyBullet only with --sim
        from sim_bus.pybullet_arm import PybulletArmPlant, PybulletOptions  # noqa: PLC0415

        channel = f"hpfc-daemon-{id(stop)}"
        bus: can.BusABC = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        ebus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        plant = PybulletArmPlant(
            robot,
            PybulletOptions(
                reference_pose=q0_reference(robot, ctrl_cfg.ik.elbow), mount_from=opts.sim_mount_from
            ),
        )
        emu = ArmEmulator(ebus, bus_cfg, plant)
        emu.power_on()
        emu_thread = emu.start_thread()
    else:
        bus = open_bus(bus_cfg, "master", opts.interface, opts.channel)
    master = Master(bus, bus_cfg)
    session = server = publisher = None
    try:
        with master:
            master.bring_up()
        q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
        sup = Supervisor(robot, q0, svc.supervisor)
        loop = ControlLoop(
            ArmIO(bus, bus_cfg),
            make_controller(svc.controller, robot, ctrl_cfg, svc.gain_set),
            sup,
            RealTimeClock(read_timeout=svc.realtime.read_timeout_us * 1e-6),
            fault_dir=Path(svc.fault_dir),
        )
        loop.fault_reset_slot = slot = FaultResetSlot()
        zenoh_file = (opts.config_dir or default_config_dir()) / svc.zenoh_config
        session = zenoh.open(session_config(listen=list(svc.zenoh_listen), path=zenoh_file))
        server = CommandServer(session, loop).start()
        loop.telemetry = TelemetryQueue()
        # started before apply_realtime: a thread inherits the scheduling policy and the
        # affinity of the thread that starts it, and only the loop is to run at SCHED_FIFO
        publisher = PublisherThread(loop.telemetry, server.publish_telemetry).start()
        apply_realtime(svc.realtime)
        notifier.notify(READY=1, STATUS="drives enabled; mode idle")
        log.info(
            "daemon ready: %s controller, fault reaction %s, zenoh on %s",
            svc.controller,
            svc.supervisor.fault_reaction,
            ", ".join(svc.zenoh_listen),
        )
        wd_usec = notifier.watchdog_usec()
        wd_every = max(1, int(wd_usec / 2 / 1000)) if wd_usec else 0  # cycles of 1 ms
        t_end = time.monotonic() + opts.seconds if opts.seconds else None
        loop.start(q0)
        last_mode = None
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            loop.step()
            job = slot.take()
            if job is not None:  # between two cycles, on this thread
                slot.finish(job, recover(loop, master))
            k = loop.stats.cycles
            if sup.mode != last_mode or k % 1000 == 0:
                last_mode = sup.mode
                notifier.notify(
                    STATUS=f"mode {sup.mode.value}" + (f": {sup.fault_reason}" if sup.fault_reason else "")
                )
            healthy = sup.mode != Mode.FAULT and loop.stats.last100_met >= 50
            if wd_every and k % wd_every == 0 and healthy:
                notifier.notify(WATCHDOG=1)
        notifier.notify(STOPPING=1, STATUS="stopping: torque off, drives disabled")
        loop.io.write((0.0, 0.0, 0.0))
        with master:
            _disable_drives(master, bus_cfg)
        log.info("daemon stopped after %d cycles (%d overruns)", loop.stats.cycles, loop.stats.overruns)
        return 0
    finally:
        if publisher is not None:
            publisher.stop()
        if server is not None:
            server.close()
        if session is not None:
            session.close()
        if emu is not None:
            emu.stop()
            emu_thread.join()  # type: ignore[union-attr]
            emu.bus.shutdown()
        if plant is not None:
            plant.close()
        bus.shutdown()
        notifier.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
