"""``hpfc identify``: the verb around :mod:`hpfc_hil.calibration.identify` (docs/identify.md).

* ``--sim``: the emulated arm (PyBullet behind the emulated CiA 402 drives and load cell)
  in this process on python-can's ``virtual`` bus, brought up over SDO like any bus, the
  loop in lockstep (the emulator answers right after each SYNC); no mount (the
  excitation sweeps the arm; nothing to press on). ``--sim-profile``, ``--inertia-scale``,
  ``--viscous`` and ``--coulomb`` set its physics — the plant the identification is not
  told.
* Otherwise the bus of ``bus.yaml`` (``--interface``/``--channel`` override it), owned the
  way the daemon owns it (:mod:`hpfc_hil.service.ownership`): the bus lock taken before
  any frame is sent (held by a daemon: exit 9 — stop the daemon first, identification
  is a commissioning step with the bus to itself), then listening for another master,
  bring-up, the loop on real deadlines (service.yaml's ``realtime``), and at the end
  zero torque, drives disabled and read back, NMT stop.

Both run the same :func:`~hpfc_hil.calibration.identify.run_identification` on a
:class:`~hpfc_hil.loop.control_loop.ControlLoop` with the daemon's supervisor (service.yaml's
``supervisor`` limits) and controller (service.yaml's ``controller``). SIGINT/SIGTERM
send ``stop``: the excitation ends at the next cycle boundary.

Exit codes: 0 identified; 1 refused before anything moved (not idle, in fault, stop
latched, torque limits unset, an excitation out of the workspace); 2 usage (a flag out of
range, named with the accepted range); 3 config; 5 bus or bring-up; 9 the bus has a master
already; 11 aborted once started (a stop, a fault, a position that did not settle).
Every expected failure is one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import logging
import math
import signal
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from hpfc_base.schema import ConfigError
from hpfc_hil.calibration.identify import (
    ExcitationPlan,
    Identification,
    IdentifyError,
    format_report,
    run_identification,
)
from hpfc_hil.config import ControllerConfig, RobotConfig, load_controller, load_robot
from hpfc_hil.config.service import ServiceConfig, load_service
from hpfc_hil.errors import (
    EXIT_ABORTED,
    EXIT_BUS,
    EXIT_BUS_TAKEN,
    EXIT_CONFIG,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_USAGE,
)
from hpfc_hil.loop.control_loop import ControlLoop
from hpfc_hil.loop.supervisor import EXCITE_DURATION, EXCITE_MAX_AMPLITUDE, EXCITE_MAX_FREQUENCY

log = logging.getLogger(__name__)

PROG = "hpfc identify"
#: the emulator's profile unless --sim-profile says otherwise: rigid joints
SIM_PROFILE = "soft"

#: what each of identify's exit codes means for it (the codes: hpfc_hil.errors.EXIT_TABLE's rows
#: naming identify, tests/cli/test_identify.py)
EXIT_TEXT = (
    (EXIT_OK, "identified"),
    (EXIT_REFUSED, "refused before anything moved: not idle, in fault, stop latched, torque limits unset"),
    (EXIT_USAGE, "usage: a flag out of range (named, with the accepted range)"),
    (EXIT_CONFIG, "config: a config file or value"),
    (EXIT_BUS, "bus or bring-up"),
    (EXIT_BUS_TAKEN, "the bus has a master already (a daemon): stop it first"),
    (EXIT_ABORTED, "aborted once started: a stop, a fault, a position that did not settle"),
)


class _SessionError(Exception):
    """A session that could not be set up: one line, one exit code."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code
        self.message = message


# --- argument types ---------------------------------------------------------------------------


def _ranged(name: str, lo: float, hi: float, unit: str, lo_open: bool = True) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            x = math.nan
        ok = math.isfinite(x) and (lo < x if lo_open else lo <= x) and x <= hi
        if not ok:
            bracket = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(f"{name} = {text}; accepted: {bracket}{lo:g}, {hi:g}] {unit}")
        return x

    return parse


def _add_sim_flags(p: argparse.ArgumentParser) -> None:
    """``--sim`` and what it takes: the emulated arm's profile, inertia and friction."""
    p.add_argument("--sim", action="store_true", help="the emulated arm in this process, in lockstep")
    p.add_argument(
        "--sim-profile", default=None, help=f"--sim: the emulator's physics (default {SIM_PROFILE})"
    )
    p.add_argument(
        "--inertia-scale",
        type=_ranged("--inertia-scale", 0.01, 10.0, "× J_n"),
        default=None,
        help="--sim: the emulated arm's inertia at q0_ref over J_n",
    )
    for name, unit in (("--viscous", "N m s/rad"), ("--coulomb", "N m")):
        p.add_argument(
            name,
            type=_ranged(name, 0.0, 100.0, unit, lo_open=False),
            nargs=3,
            default=None,
            metavar=("J1", "J2", "J3"),
            help=f"--sim: the emulated arm's {name[2:]} friction per joint [{unit}]",
        )


def add_identify_parser(sub) -> argparse.ArgumentParser:
    """Add ``identify`` to ``sub`` (an ``add_subparsers()`` object); return its parser."""
    help_ = "identify each joint's inertia about q0_ref and its viscous and Coulomb friction"
    p = sub.add_parser(
        "identify",
        help=help_,
        description=help_ + " (docs/identify.md); exit codes: " + "; ".join(f"{c} {t}" for c, t in EXIT_TEXT),
    )
    _add_sim_flags(p)
    p.add_argument("--interface", default=None, help="python-can interface (default: bus.yaml)")
    p.add_argument("--channel", default=None, help="bus channel, e.g. can0 (default: bus.yaml)")
    p.add_argument(
        "--joints",
        type=int,
        nargs="+",
        choices=(1, 2, 3),
        default=[1, 2, 3],
        help="joints to excite, in turn",
    )
    p.add_argument(
        "--amplitude",
        type=_ranged("--amplitude", 0.0, EXCITE_MAX_AMPLITUDE, "rad"),
        default=ExcitationPlan.amplitude,
        help=f"joint-reference amplitude [rad], at most {EXCITE_MAX_AMPLITUDE:g} (default %(default)s)",
    )
    p.add_argument(
        "--band",
        type=_ranged("--band", 0.0, EXCITE_MAX_FREQUENCY, "Hz"),
        nargs=2,
        default=[ExcitationPlan.f_start, ExcitationPlan.f_stop],
        metavar=("F_START", "F_STOP"),
        help="chirp band [Hz] (default %(default)s)",
    )
    lo, hi = EXCITE_DURATION
    p.add_argument(
        "--seconds",
        type=_ranged("--seconds", lo, hi, "s", lo_open=False),
        default=ExcitationPlan.seconds,
        help="excitation per joint [s] (default %(default)s)",
    )
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--config", type=Path, default=None, help="service.yaml (default: the config dir's)")
    return p


# --- sessions: a started loop with the daemon's supervisor ---------------------------------------


@dataclass(frozen=True)
class _Configs:
    robot: RobotConfig
    ctrl: ControllerConfig
    service: ServiceConfig
    bus: object  #: drivers.bus_config.BusConfig


def _loop(cfgs: _Configs, io, clock) -> ControlLoop:
    from hpfc_hil.control import make_controller  # noqa: PLC0415
    from hpfc_hil.experiments.demo import q0_reference  # noqa: PLC0415
    from hpfc_hil.loop.supervisor import Supervisor  # noqa: PLC0415

    svc = cfgs.service
    q0 = q0_reference(cfgs.robot, cfgs.ctrl.ik.elbow)
    sup = Supervisor(cfgs.robot, q0, svc.supervisor)
    controller = make_controller(svc.controller, cfgs.robot, cfgs.ctrl, svc.gain_set)
    return ControlLoop(io, controller, sup, clock)


def sim_options(cfgs: _Configs, args: argparse.Namespace):
    """The emulator's :class:`~sim_bus.pybullet_arm.PybulletOptions` of the flags."""
    from hpfc_hil.experiments.demo import q0_reference  # noqa: PLC0415
    from sim_bus.plant_profiles import plant_options  # noqa: PLC0415

    over: dict[str, object] = {
        "reference_pose": q0_reference(cfgs.robot, cfgs.ctrl.ik.elbow),
        "mount_x": None,
    }
    if args.inertia_scale is not None:
        over["inertia_scale"] = args.inertia_scale
    if args.viscous is not None:
        over["viscous"] = tuple(args.viscous)
    if args.coulomb is not None:
        over["coulomb"] = tuple(args.coulomb)
    return plant_options(args.sim_profile or SIM_PROFILE, **over)


@contextlib.contextmanager
def sim_session(cfgs: _Configs, options, faults=None, start=None) -> Iterator[ControlLoop]:
    """The emulated arm on a virtual bus, brought up, and a started lockstep loop on it.
    ``start``: the arm's pose at power-on (default: the emulator's, stretched along x);
    ``faults``: a :class:`~sim_bus.faults.FaultPlan` (tests)."""
    from hpfc_hil.loop.control_loop import LockstepClock  # noqa: PLC0415
    from sim_bus.in_process import in_process_arm  # noqa: PLC0415
    from sim_bus.pybullet_arm import PybulletArmPlant  # noqa: PLC0415

    plant = PybulletArmPlant(cfgs.robot, options)
    try:
        if start is not None:
            plant.reset(start)
        with in_process_arm(cfgs.bus, plant, faults, transport="virtual") as arm:  # type: ignore[arg-type]
            loop = _loop(cfgs, arm.io, LockstepClock(arm.emulator.service))
            loop.plant = plant  # type: ignore[attr-defined]  # for the tests: the truth
            loop.start(loop.supervisor.q0_ref, freeze_gc=False)
            try:
                yield loop
            finally:
                arm.io.write((0.0, 0.0, 0.0))
    finally:
        plant.close()


def _claim_bus(held: contextlib.ExitStack, bus_cfg, interface: str | None, channel: str | None):
    """The bus opened as the daemon opens it: its lock taken (released by ``held``), then
    a listen for another master, before any frame is sent (not on the in-process virtual
    bus); :class:`_SessionError` for each way that fails."""
    import can  # noqa: PLC0415

    from drivers.bus_open import UnsafeNetworkError, open_bus  # noqa: PLC0415
    from hpfc_hil.service.bus_hints import open_failure  # noqa: PLC0415
    from hpfc_hil.service.ownership import (  # noqa: PLC0415
        LISTEN_WINDOW,
        BusLockError,
        BusTakenError,
        bus_id,
        listen_for_master,
        take_bus_lock,
    )

    iface, chan = interface or bus_cfg.interface, channel or bus_cfg.channel
    if iface != "virtual":
        shared = bus_id(iface, chan)
        try:
            lock = take_bus_lock(shared, about={"verb": "identify"})
        except BusTakenError as e:
            raise _SessionError(EXIT_BUS_TAKEN, f"{PROG}: bus: {e}; nothing was sent") from None
        except BusLockError as e:
            raise _SessionError(EXIT_CONFIG, f"{PROG}: bus: {e}; nothing was sent") from None
        held.callback(lock.release)
    try:
        bus = open_bus(bus_cfg, "master", interface, channel)  # type: ignore[arg-type]
    except (OSError, can.CanError, UnsafeNetworkError, ValueError) as e:
        raise _SessionError(EXIT_BUS, f"{PROG}: bus: {open_failure(iface, chan, e)}") from None
    held.callback(bus.shutdown)
    if iface != "virtual":
        try:
            heard = listen_for_master(bus, bus_cfg)  # type: ignore[arg-type]
        except (OSError, can.CanError) as e:
            raise _SessionError(EXIT_BUS, f"{PROG}: bus: cannot listen before bring-up: {e}") from None
        if heard:
            raise _SessionError(
                EXIT_BUS_TAKEN,
                f"{PROG}: bus: another master: heard {heard} within {LISTEN_WINDOW:g} s; "
                "stop it first (a daemon?); no frame was sent",
            )
    return bus


def _bring_up(bus, bus_cfg):
    """The drives to operation enabled (drivers.bring_up); on failure they are disabled
    again and :class:`_SessionError` says why."""
    import can  # noqa: PLC0415

    from drivers.bring_up import BringUpError, Master  # noqa: PLC0415
    from drivers.shutdown import disable_drives  # noqa: PLC0415

    master = Master(bus, bus_cfg, sdo_timeout=1.0)
    try:
        with master:
            master.bring_up()
    except (BringUpError, OSError, can.CanError) as e:
        with contextlib.suppress(Exception), master:
            disable_drives(master, bus_cfg, retries=1)
        raise _SessionError(EXIT_BUS, f"{PROG}: bring-up failed: {e}") from None
    return master


@contextlib.contextmanager
def bus_session(cfgs: _Configs, interface: str | None, channel: str | None) -> Iterator[ControlLoop]:
    """The bus of bus.yaml, owned as the daemon owns it (module text), and a started loop
    on real deadlines. :class:`_SessionError` for what fails before the loop runs."""
    import can  # noqa: PLC0415

    from drivers.shutdown import POWER_OFF_STATES, disable_drives  # noqa: PLC0415
    from hpfc_hil.loop.control_loop import RealTimeClock, apply_realtime  # noqa: PLC0415

    bus_cfg = cfgs.bus
    with contextlib.ExitStack() as held:
        bus = _claim_bus(held, bus_cfg, interface, channel)
        master = _bring_up(bus, bus_cfg)
        from drivers.arm_io import ArmIO  # noqa: PLC0415

        off = [False]

        def shut_down() -> None:
            """Zero torque and every drive disabled (once): when the motion is over, or on
            the way out. A drive not confirmed off is logged and made the session's error."""
            if off[0]:
                return
            off[0] = True
            gc.enable()
            with contextlib.suppress(Exception):
                io.write((0.0, 0.0, 0.0))
            try:
                with master:
                    states = disable_drives(master, bus_cfg)  # type: ignore[arg-type]
            except Exception as e:
                raise _SessionError(EXIT_BUS, f"{PROG}: drives not disabled: {e}; check them") from None
            if not all(s is not None and s in POWER_OFF_STATES for s in states.values()):
                log.error("NOT every drive confirmed disabled: %s", states)
                raise _SessionError(
                    EXIT_BUS, f"{PROG}: not every drive confirmed disabled: {states}; check them"
                )

        io = None
        try:
            io = ArmIO(bus, bus_cfg)  # type: ignore[arg-type]
            rt = cfgs.service.realtime
            loop = _loop(cfgs, io, RealTimeClock(read_timeout=rt.read_timeout_us * 1e-6))
            loop.shut_down = shut_down  # type: ignore[attr-defined]  # run_identification's motion_done
            apply_realtime(rt)
            loop.start(loop.supervisor.q0_ref)  # the heap collected and frozen
            gc.disable()  # no collection inside a cycle (as ControlLoop.run)
            try:
                yield loop
            except (OSError, can.CanError) as e:  # the bus failed under the running loop
                raise _SessionError(EXIT_BUS, f"{PROG}: bus failed: {e}; torque off") from None
        finally:
            if io is None:  # ArmIO itself failed: the drives are enabled, disable them
                with contextlib.suppress(Exception), master:
                    disable_drives(master, bus_cfg)  # type: ignore[arg-type]
            else:
                shut_down()


# --- the verb --------------------------------------------------------------------------------


def plan_of(args: argparse.Namespace) -> ExcitationPlan:
    return ExcitationPlan(
        joints=tuple(args.joints),
        amplitude=args.amplitude,
        f_start=args.band[0],
        f_stop=args.band[1],
        seconds=args.seconds,
    )


def _finite(x):
    """``x`` with every NaN or infinity (a standard error pinv could not give) as None."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def print_result(
    result: Identification, as_json: bool, extra: dict | None = None, out: TextIO | None = None
) -> None:
    out = out or sys.stdout
    if as_json:
        print(json.dumps(_finite({**result.as_dict(), **(extra or {})})), file=out)
        return
    for line in format_report(result):
        print(line, file=out)
    if extra:
        for k, v in extra.items():
            print(f"{k}: {v}", file=out)


def identify_on(
    loop: ControlLoop,
    plan: ExcitationPlan,
    ctrl_cfg: ControllerConfig,
    as_json: bool = False,
    extra: dict | None = None,
    on_cycle: Callable[[ControlLoop], None] | None = None,
) -> int:
    """Run the identification on a started loop, print the result (or one error line on
    stderr); return the exit code."""
    bad = plan.problems()
    if bad:
        print(f"{PROG}: {'; '.join(bad)}", file=sys.stderr)
        return EXIT_USAGE
    previous = {}
    asked = [False]

    def on_signal(*_) -> None:
        asked[0] = True  # the runner submits the stop before the next cycle (no lock here)

    with contextlib.suppress(ValueError):  # not the main thread: no handlers (tests)
        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        result = run_identification(
            loop,
            plan,
            ctrl_cfg,
            on_cycle=on_cycle,
            motion_done=getattr(loop, "shut_down", None),
            stop_requested=lambda: asked[0],
        )
    except IdentifyError as e:
        print(f"{PROG}: {'refused' if e.code == EXIT_REFUSED else 'aborted'}: {e}", file=sys.stderr)
        return e.code
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    print_result(result, as_json, extra)
    return EXIT_OK


def load_configs(args: argparse.Namespace) -> _Configs:
    from drivers.bus_config import load_bus  # noqa: PLC0415

    d = getattr(args, "config_dir", None)
    robot = load_robot(d / "robot.yaml" if d else None)
    ctrl = load_controller(d / "controller.yaml" if d else None)
    svc = load_service(args.config or (d / "service.yaml" if d else None))
    bus = load_bus(d / "bus.yaml" if d else None)
    return _Configs(robot, ctrl, svc, bus)


def run_identify(args: argparse.Namespace) -> int:
    """``hpfc identify``: the exit code (module text)."""
    sim_only = [
        f
        for f, v in (
            ("--inertia-scale", args.inertia_scale),
            ("--viscous", args.viscous),
            ("--coulomb", args.coulomb),
            ("--sim-profile", args.sim_profile),
        )
        if v is not None
    ]
    if sim_only and not args.sim:
        print(f"{PROG}: {', '.join(sim_only)} only with --sim (the emulated arm's physics)", file=sys.stderr)
        return EXIT_USAGE
    if args.sim and (args.interface or args.channel):
        print(f"{PROG}: --interface/--channel are for a real bus, not with --sim", file=sys.stderr)
        return EXIT_USAGE
    plan = plan_of(args)
    bad = plan.problems()
    if bad:  # before any config is read or a bus is opened
        print(f"{PROG}: {'; '.join(bad)}", file=sys.stderr)
        return EXIT_USAGE
    try:
        cfgs = load_configs(args)
        if args.sim:
            opts = sim_options(cfgs, args)
    except (ConfigError, ValueError) as e:
        print(f"{PROG}: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        if args.sim:
            extra = {
                "emulator": {
                    "profile": args.sim_profile or SIM_PROFILE,
                    "inertia_scale": opts.inertia_scale,
                    "viscous": list(opts.viscous),
                    "coulomb": list(opts.coulomb),
                }
            }
            with sim_session(cfgs, opts) as loop:
                return identify_on(loop, plan, cfgs.ctrl, args.json, extra)
        with bus_session(cfgs, args.interface, args.channel) as loop:
            return identify_on(loop, plan, cfgs.ctrl, args.json)
    except _SessionError as e:
        print(e.message, file=sys.stderr)
        return e.code


def build_parser() -> argparse.ArgumentParser:
    """A parser with ``hpfc``'s global flags and the ``identify`` verb only (until cli.py
    wires :func:`add_identify_parser`)."""
    p = argparse.ArgumentParser(prog="hpfc")
    p.add_argument("--config-dir", type=Path, default=None)
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="command", required=True)
    add_identify_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """``hpfc identify ...`` as ``hpfc_hil.cli.main`` will run it: ``argv`` starts with
    ``identify``. A usage error raises ``SystemExit(2)`` from argparse after its message."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    logging.getLogger("canopen").setLevel(logging.DEBUG if args.verbose else logging.CRITICAL)
    return run_identify(args)


if __name__ == "__main__":
    sys.exit(main())


__all__ = ("add_identify_parser", "bus_session", "identify_on", "main", "run_identify", "sim_session")
