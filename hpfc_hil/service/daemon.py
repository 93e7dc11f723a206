"""``hpfc daemon``: bring the bus up, then run the 1 kHz loop on real deadlines, serve
commands and publish telemetry over Zenoh, and talk to systemd.

* ``--sim``: the emulated arm (PyBullet behind emulated CiA 402 drives and load cell) in
  this process, on a python-can virtual bus — the embedded default for trying the daemon
  without hardware. A thread serves its SDOs while the bus is brought up, recovered or
  shut down; in cyclic operation the loop itself lets it answer right after each SYNC, as
  the lockstep runs do, so its TPDOs never wait for a second thread to get the CPU and
  the GIL (on a loaded machine that wait made whole bursts of TPDOs "missing"). What the
  TPDO timeout path faces on a real bus is tested with the emulator in another process.
  Otherwise the bus of ``bus.yaml``.
* systemd: READY=1 once the drives are in *operation enabled*; STATUS= with the mode;
  WATCHDOG=1 while the loop completes cycles — in fault too: the watchdog means "the loop
  is alive", and a fault is the supervisor's to handle (zero torque, fault dump, explicit
  reset), not a reason for systemd to kill and restart the daemon; it stops only when the
  loop is stuck. STOPPING=1 on shutdown.
* SIGTERM / SIGINT: zero torque, drives disabled (read back), NMT stop, exit 0.
* One master per bus (:mod:`hpfc_hil.service.ownership`): before the service process is
  started and before any frame is sent, the daemon takes the bus's lock, a ``flock`` on
  ``hpfc-bus-<interface>-<channel>-net<netns inode>.lock`` in ``/run/lock`` (else
  ``/var/lock``; ``$HPFC_LOCK_DIR`` overrides both, for a system without them), the
  directory every daemon uses whatever its runtime directory. It holds it until it ends
  (the kernel drops it if the process is killed). A lock held by another process: exit 9,
  naming the bus, the lock file and the holder's pid. Then, on every bus but the
  in-process virtual one, it listens for :data:`~hpfc_hil.service.ownership.LISTEN_WINDOW`
  seconds before bring-up, sending nothing: a SYNC, an RPDO to a drive, an NMT command,
  an SDO request to a node or the master's heartbeat from someone else is another master
  (exit 9, naming what was heard). ``--sim`` (and ``interface: virtual``) is a bus private
  to this process: no lock, no listening.
* Shared memory: the segments to the service process are named from a prefix whose owner
  lock in /dev/shm this process holds for its lifetime; at start the daemon removes the
  segments of daemons whose owner lock is free (they are dead), never of one whose lock
  is held, whatever PID namespace it runs in.
* The command path is supervised: a service process that ends for any reason while the
  daemon runs (a crash, SIGKILL, or SIGTERM sent to it alone) is started again; only the
  daemon's own shutdown ends it. After ``service_restart_tries`` failures in a row, or once
  none has been ready for 15 s (:mod:`hpfc_hil.service.service_spawner`), the loop stops
  by itself: the supervisor faults with "command path lost: …" (the configured fault
  reaction), shown in the status block; the daemon keeps trying, and once a service
  process has run for 5 s the cause clears and ``fault_reset`` is accepted.

Fail early, fail safe. Everything that can fail without the bus is checked before a
drive is touched: the config (the CLI), the fault directory (written to), the Zenoh
session (opened, so its port is bound — a process that holds the port first makes the
daemon exit here, before bring-up, instead of answering in its place). A failed bring-up
disables whatever it had enabled. Once the drives are enabled, any exception ends in
zero torque, the drives disabled and read back (bounded retries), NMT stop, and a log
line with the state each drive was left in. A restarted daemon never moves the arm by
itself: it comes up in ``idle`` (zero torque); drives found in fault from a previous run
are handled by the bring-up (communication faults reset, others refused with the code).

Exit codes (hpfc_hil.errors.EXIT_TABLE): 0, 2, 3, 5, 6, 7, 9. What each means, there
(``hpfc --help`` and docs/cli.md print it).

* ``fault_reset`` after a bus fault: the loop thread brings the bus up again between two
  cycles (:mod:`hpfc_hil.service.recovery`), so that a power-cycled drive or a restarted emulator
  can be used again without restarting the daemon.

Settings come from ``config/service.yaml`` (:class:`hpfc_hil.config.service.ServiceConfig`).
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack, nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import can

from drivers.arm_io import ArmIO
from drivers.bring_up import BringUpError, Master
from drivers.bus_config import BusConfig
from drivers.bus_open import UnsafeNetworkError, open_bus
from drivers.shutdown import POWER_OFF_STATES, disable_drives
from hpfc_base.schema import ConfigError
from hpfc_hil.config import ControllerConfig, RobotConfig, default_config_dir
from hpfc_hil.config.service import ServiceConfig
from hpfc_hil.control import make_controller
from hpfc_hil.errors import (
    EXIT_BUS,
    EXIT_BUS_TAKEN,
    EXIT_CONFIG,
    EXIT_INTERNAL,
    EXIT_OK,
    EXIT_ZENOH,
)
from hpfc_hil.loop.control_loop import ControlLoop, RealTimeClock, apply_realtime
from hpfc_hil.loop.supervisor import Supervisor
from hpfc_hil.paper import q0_reference
from hpfc_hil.service import access, endpoints
from hpfc_hil.service.bus_hints import open_failure, silent_bus
from hpfc_hil.service.fault_dumps import FaultDirError, check_writable
from hpfc_hil.service.loop_channels import LoopChannels
from hpfc_hil.service.ownership import (
    LISTEN_WINDOW,
    BusId,
    BusLockError,
    BusTakenError,
    bus_id,
    listen_for_master,
    remove_stale_segments,
    segment_prefix,
    take_bus_lock,
)
from hpfc_hil.service.recovery import recover
from hpfc_hil.service.sd_notify import Notifier
from hpfc_hil.service.service_spawner import ServiceProcess, ServiceStartError
from hpfc_hil.service.zenoh_io import error_text, session_config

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
    #: --sim: the emulator's physics (sim_bus/plant_profiles.py)
    sim_profile: str = "paper-fit"
    #: where a relative ``zenoh_config`` is looked up: the service file's directory
    #: (default: the config dir)
    config_dir: Path | None = None


def _safe_shutdown(
    master: Master, io: ArmIO | None, cfg: BusConfig, why: str, serving: Callable = nullcontext
) -> bool:
    """Zero torque, drives disabled and read back, NMT stop; log what each drive was left
    in. True if every drive answered in a state with its power stage off. ``serving``:
    what must run while SDOs are answered (--sim: the emulator's thread)."""
    if io is not None:
        try:
            io.write((0.0, 0.0, 0.0))
        except Exception as e:  # the bus may be what failed
            log.error("zero torque not sent (%s): %s", why, e)
    try:
        with serving(), master:
            states = disable_drives(master, cfg)
    except Exception as e:
        log.error("drives not disabled (%s): %s", why, e)
        return False
    return all(st is not None and st in POWER_OFF_STATES for st in states.values())


class _Sim:
    """--sim: the emulated arm in this process on a virtual bus (module docstring)."""

    def __init__(
        self, robot: RobotConfig, ctrl_cfg: ControllerConfig, bus_cfg: BusConfig, opts: DaemonOptions
    ):
        from sim_bus.emulator import ArmEmulator  # noqa: PLC0415 - PyBullet only with --sim
        from sim_bus.plant_profiles import plant_options  # noqa: PLC0415
        from sim_bus.pybullet_arm import PybulletArmPlant  # noqa: PLC0415

        channel = f"hpfc-daemon-{id(self)}"
        self.bus: can.BusABC = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.ebus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.plant = PybulletArmPlant(
            robot,
            plant_options(
                opts.sim_profile,
                reference_pose=q0_reference(robot, ctrl_cfg.ik.elbow),
                mount_from=opts.sim_mount_from,
            ),
        )
        log.info("emulated arm: profile %s", opts.sim_profile)
        try:
            self.emu = ArmEmulator(self.ebus, bus_cfg, self.plant)  # ConfigError: an EDS it cannot serve
        except BaseException:
            self.bus.shutdown()
            self.close()
            raise
        self.emu.power_on()

    def close(self) -> None:
        self.ebus.shutdown()
        self.plant.close()


def _shared_bus(bus_cfg: BusConfig, opts: DaemonOptions) -> BusId | None:
    """The bus the daemon opens, if other processes can be on it (it needs the bus lock and
    the listening); None for ``--sim`` and python-can's in-process ``virtual`` bus."""
    interface = opts.interface or bus_cfg.interface
    if opts.sim or interface == "virtual":
        return None
    return bus_id(interface, opts.channel or bus_cfg.channel)


def run_daemon(
    robot: RobotConfig, ctrl_cfg: ControllerConfig, bus_cfg: BusConfig, opts: DaemonOptions
) -> int:
    """Run until SIGTERM/SIGINT (or ``opts.seconds``); return the exit code (table above).
    Every expected failure is logged with its reason, without a traceback."""
    svc = opts.service
    fault_dir = Path(svc.fault_dir)
    try:
        check_writable(fault_dir)
    except FaultDirError as e:
        log.error("config: %s; nothing was started", e)
        return EXIT_CONFIG
    zenoh_file = (opts.config_dir or default_config_dir()) / svc.zenoh_config
    listen = endpoints.resolve(svc.zenoh_listen)
    auth_dir = (opts.config_dir or default_config_dir()) / svc.auth_dir if svc.auth_dir else None
    roles = None
    if auth_dir is not None:
        try:
            roles = access.load_roles(auth_dir)
        except access.AccessError as e:
            log.error("config: auth_dir: %s; nothing was started", e)
            return EXIT_CONFIG
        log.info(
            "roles%s: operators %s, observers %s",
            " (lab: mTLS, certificate names)" if roles.lab else " (usrpwd)",
            ", ".join(roles.operators) or "none",
            ", ".join(roles.observers) or "none",
        )
    try:
        cfg = session_config(listen=listen, path=zenoh_file)
        if roles is not None:
            access.apply_server(cfg, auth_dir, roles)  # type: ignore[arg-type]
        problem = endpoints.exposure_problem(listen, cfg)
    except Exception as e:  # zenoh.ZError: the file is not a Zenoh config
        log.error(
            "zenoh: the session cannot open on %s: %s; no drive was touched", ", ".join(listen), error_text(e)
        )
        return EXIT_ZENOH
    if problem:
        log.error("config: zenoh: %s; nothing was started", problem)
        return EXIT_CONFIG
    try:
        for e in listen:
            endpoints.prepare_for_daemon(e)
    except endpoints.EndpointError as e:
        log.error("zenoh: %s; no drive was touched", e)
        return EXIT_ZENOH
    with ExitStack() as held:  # released last: the segments' owner lock, then the bus lock
        shared_bus = _shared_bus(bus_cfg, opts)
        if shared_bus is not None:
            try:
                lock = take_bus_lock(shared_bus, about={"runtime_dir": str(endpoints.runtime_dir())})
            except BusTakenError as e:
                log.error("bus: %s; nothing was started, no frame was sent", e)
                return EXIT_BUS_TAKEN
            except BusLockError as e:
                log.error("bus: %s; nothing was started (a daemon never runs without its bus lock)", e)
                return EXIT_CONFIG
            held.callback(lock.release)
            log.info("bus lock %s taken (%s)", lock.path, shared_bus.describe())
        controller = make_controller(svc.controller, robot, ctrl_cfg, svc.gain_set)
        remove_stale_segments()
        try:
            prefix, owner = segment_prefix()
            held.callback(owner.release)
            channels = LoopChannels(prefix, controller)
        except OSError as e:
            log.error(
                "shared memory: the channels to the service process cannot be made: %s; nothing started", e
            )
            return EXIT_CONFIG
        service = ServiceProcess(
            {
                "names": channels.names.as_dict(),
                "listen": listen,
                "zenoh_config": str(zenoh_file),
                "auth_dir": str(auth_dir) if auth_dir is not None else "",
                "controller": controller.name,
                "has_pfc": hasattr(controller, "design_t_ref"),
                "log_level": logging.getLogger().getEffectiveLevel(),
            },
            restart_tries=svc.service_restart_tries,
            restart_backoff=svc.service_restart_backoff,
        )
        try:
            try:
                service.start()  # its Zenoh session is open (the port bound) before any drive is touched
            except (ServiceStartError, OSError) as e:
                code = getattr(e, "code", None)
                if code == EXIT_ZENOH:
                    return EXIT_ZENOH  # the service process logged the reason
                log.error("the service process did not start: %s; no drive was touched", e)
                return EXIT_INTERNAL if code is None else code
            service.watch()
            return _run_with_service(
                _Setup(robot, ctrl_cfg, bus_cfg, opts, controller, channels, service, listen, shared_bus)
            )
        finally:
            service.close()
            channels.close()


@dataclass(frozen=True)
class _Setup:
    """What the daemon has made before it opens the bus."""

    robot: RobotConfig
    ctrl_cfg: ControllerConfig
    bus_cfg: BusConfig
    opts: DaemonOptions
    controller: object
    channels: LoopChannels
    service: ServiceProcess
    listen: list[str]  #: the resolved endpoints
    #: the bus, when other processes can be on it (locked; listened to before bring-up)
    shared_bus: BusId | None


def _run_with_service(setup: _Setup) -> int:
    robot, ctrl_cfg, bus_cfg, opts = setup.robot, setup.ctrl_cfg, setup.bus_cfg, setup.opts
    sim: _Sim | None = None
    try:
        if opts.sim:
            sim = _Sim(robot, ctrl_cfg, bus_cfg, opts)
            bus = sim.bus
        else:
            bus = open_bus(bus_cfg, "master", opts.interface, opts.channel)
    except ConfigError as e:  # --sim: an EDS the emulated devices cannot serve
        log.error("config error: %s", e)
        return EXIT_CONFIG
    except (OSError, can.CanError, UnsafeNetworkError, ValueError) as e:
        interface, channel = opts.interface or bus_cfg.interface, opts.channel or bus_cfg.channel
        log.error("bus: %s", open_failure(interface, channel, e))
        if sim is not None:
            sim.close()
        return EXIT_BUS
    try:
        shared = setup.shared_bus
        if shared is not None:
            try:
                heard = listen_for_master(bus, bus_cfg)
            except (OSError, can.CanError) as e:
                log.error(
                    "bus: %s cannot be listened to before bring-up: %s; no frame was sent",
                    shared.describe(),
                    e,
                )
                return EXIT_BUS
            if heard:
                log.error(
                    "bus: %s has another master: heard %s within %g s before bring-up; one master per "
                    "bus: stop the other one first; no frame was sent",
                    shared.describe(),
                    heard,
                    LISTEN_WINDOW,
                )
                return EXIT_BUS_TAKEN
        return _run_on_bus(setup, bus, sim)
    finally:
        bus.shutdown()
        if sim is not None:
            sim.close()


def _run_on_bus(setup: _Setup, bus: can.BusABC, sim: _Sim | None) -> int:
    robot, ctrl_cfg, bus_cfg, opts = setup.robot, setup.ctrl_cfg, setup.bus_cfg, setup.opts
    controller, channels, service = setup.controller, setup.channels, setup.service
    svc = opts.service
    # SDO answers come within milliseconds on a real bus; 1 s leaves room for a loaded
    # controller PC, 5 s with --sim for a VM that freezes for a second or two (both
    # processes stop then, and the timeout runs out as they resume)
    master = Master(bus, bus_cfg, sdo_timeout=5.0 if sim is not None else 1.0)
    serving = sim.emu.serving if sim is not None else nullcontext
    try:
        with serving(), master:
            report = master.bring_up()
    except (BringUpError, OSError, can.CanError) as e:
        log.error("bring-up failed: %s%s", "" if isinstance(e, BringUpError) else "the bus: ", e)
        if isinstance(e, BringUpError) and e.cause.startswith("no SDO response") and sim is None:
            log.error(
                "%s",
                silent_bus(opts.interface or bus_cfg.interface, opts.channel or bus_cfg.channel, "--sim"),
            )
        _safe_shutdown(master, None, bus_cfg, "bring-up failed", serving)  # some drives may be enabled
        return EXIT_BUS
    log.debug("bring-up: %s", report)
    notifier = Notifier()
    stop = threading.Event()

    def on_signal(*_) -> None:
        service.begin_close()  # the service process gets SIGTERM too (systemd, Ctrl-C): no restart
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    loop = None
    io = ArmIO(bus, bus_cfg)
    try:
        q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
        sup = Supervisor(robot, q0, svc.supervisor)
        clock = RealTimeClock(read_timeout=svc.realtime.read_timeout_us * 1e-6)
        if sim is not None:
            clock.pump = sim.emu.service  # the emulator answers on this thread, right after SYNC
        loop = ControlLoop(
            io,
            controller,
            sup,
            clock,
            fault_dir=Path(svc.fault_dir),
            fault_dumps_keep=svc.fault_dumps_keep,
            telemetry=channels.telemetry,  # a lossy ring in shared memory
            boundary=channels.boundary,  # the mailbox: stops and requests at the boundary
        )
        apply_realtime(svc.realtime)  # this thread alone: every other thread was made before
        notifier.notify(READY=1, STATUS="drives enabled; mode idle")
        log.info(
            "daemon ready: %s controller, fault reaction %s, zenoh on %s (service process %s)",
            svc.controller,
            svc.supervisor.fault_reaction,
            ", ".join(setup.listen),
            service.pid,
        )
        wd_usec = notifier.watchdog_usec()
        wd_every = max(1, int(wd_usec / 2 / 1000)) if wd_usec else 0  # cycles of 1 ms
        t_end = time.monotonic() + opts.seconds if opts.seconds else None
        loop.start(q0)
        last_mode = None
        lost_seen = ""  #: the command path's state as last handed to the supervisor
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            loop.step()
            channels.after_cycle(loop)
            lost = service.lost  # the service monitor's verdict ("" while up: no work then)
            if lost != lost_seen:
                lost_seen = lost
                sup.set_command_path_lost(lost)  # a fault cause while not "" (the monitor logs it)
            k = loop.stats.cycles
            if wd_every and k % wd_every == 0:  # the loop completes cycles: alive, in fault too
                notifier.notify(WATCHDOG=1)
            if channels.recovery_seq is not None:  # between two cycles, on this thread
                notifier.notify(WATCHDOG=1)
                channels.finish_recovery(loop, recover(loop, master, sdo_context=serving))
                channels.after_cycle(loop)
                notifier.notify(WATCHDOG=1)
            if sup.mode != last_mode or k % 1000 == 0:
                last_mode = sup.mode
                notifier.notify(
                    STATUS=f"mode {sup.mode.value}" + (f": {sup.fault_reason}" if sup.fault_reason else "")
                )
        notifier.notify(STOPPING=1, STATUS="stopping: torque off, drives disabled")
        ok = _safe_shutdown(master, io, bus_cfg, "stop", serving)
        log.info(
            "daemon stopped after %d cycles (%d overruns, %d deadlines missed in %d stalls; "
            "service process restarted %d times)%s",
            loop.stats.cycles,
            loop.stats.overruns,
            loop.stats.missed,
            loop.stats.stalls,
            service.restarts,
            "" if ok else "; NOT every drive confirmed disabled (see above)",
        )
        return EXIT_OK
    except Exception:
        log.exception("internal error after the drives were enabled: zero torque, disabling the drives")
        notifier.notify(STOPPING=1, STATUS="internal error: torque off, drives disabled")
        _safe_shutdown(master, io, bus_cfg, "internal error", serving)
        return EXIT_INTERNAL
    finally:
        if loop is not None:
            loop.close()
        notifier.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
