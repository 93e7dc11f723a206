#!/usr/bin/env python3
"""Force loops against contact stiffness and damping, on the PyBullet emulator's plant.

Per case (joints rigid or flexible, contact stiffness, contact damping, F_x^ref) and per
controller (proposed with the adaptive K_f, proposed with K_f = 10 F_x^ref, HPFC, DRAC):
the arm starts at rest at q0_ref (X0_ref = [0.45, 0, 0]), the mount's face at
``--mount-x`` (default: the profile's; at 0.50 m, as in IV-B, 4.5 cm to go once the tip
radius is taken off), and force control runs. Printed: the time to the touch, the peak
raw contact force, the contact losses after the first touch, whether the low-passed force
stayed within ±5 % of F_x^ref from 5 s after the touch to the end, the time
from force on until the low-passed force stays within ±5 % of F_x^ref, and the mean and
σ of the low-passed force over the last second. A run lasts ``--seconds`` after the touch
it can make at the earliest: the distance to the face / v_a for the adaptive law (v_a
derived from ``force.max_contact_stiffness``, ``--max-contact-stiffness`` to declare
another), at once for the others (they arrive within 0.5 s). A contact loss is what
hpfc_hil.experiments.metrics counts: the raw force below 0.05 N for 20 ms or more.

The loop here is the plant without the bus: what the bus adds is one cycle of torque
delay (the drive latches the RPDO at the next SYNC) and the encoder's quantisation, and
both are applied (``hpfc_hil.experiments.contact_sweep``); the plant is the emulator's
(``sim_bus.pybullet_arm``) with the profile's values (``--profile``, default paper-fit:
the emulator fitted to the paper's Table IV-B) except what a case sets. The runs go to
``--jobs`` local processes or the Dask scheduler at ``--cluster``; each is seeded and
builds its own plant, so the table is the same wherever they run.

    python tools/contact_stiffness_sweep.py [--profile paper-fit] [--mount-x 0.50]
        [--inertia 0.3] [--rigid 1e3 1e4 1e5] [--flexible 1e3 1e5 1e6] [--damping 0 5]
        [--fx 2 5] [--max-contact-stiffness K] [--jobs N | --cluster tcp://HOST:8786]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time

from drivers.bus_config import load_bus
from hpfc_hil.config import load_controller, load_robot
from hpfc_hil.control import ProposedController
from hpfc_hil.errors import EXIT_CLUSTER, EXIT_OK
from hpfc_hil.experiments.contact_sweep import CONTROLLERS, Outcome, approach_distance, run_case, table_row
from hpfc_hil.experiments.engine import Engine, EngineError, EngineSpec, add_engine_arguments, default_jobs
from hpfc_hil.experiments.progress import Progress
from hpfc_hil.paper import q0_reference
from sim_bus.plant_profiles import DEFAULT_PROFILE, load_profile, plant_options, profile_argument

TOOL = "contact_stiffness_sweep"


def _positive(name: str, hi: float):
    """argparse type: a finite number in (0, hi]."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and 0.0 < v <= hi):
            raise argparse.ArgumentTypeError(f"{name} = {text!r}; accepted: a number in (0, {hi:g}]")
        return v

    return parse


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--profile",
        type=profile_argument,
        default=DEFAULT_PROFILE,
        help=f"emulator profile: a name in config/profiles or a .yaml path (default {DEFAULT_PROFILE})",
    )
    ap.add_argument(
        "--mount-x",
        type=_positive("--mount-x", 0.6),
        default=None,
        help="the mount's face [m] (default: the profile's)",
    )
    ap.add_argument(
        "--inertia",
        type=_positive("--inertia", 10.0),
        default=None,
        help="arm inertia / J_n (default: the profile's)",
    )
    ap.add_argument("--rigid", type=float, nargs="*", default=[1e3, 1e4, 1e5], help="stiffness, rigid joints")
    ap.add_argument("--flexible", type=float, nargs="*", default=[1e3, 1e5, 1e6], help="stiffness, flexible")
    ap.add_argument("--damping", type=float, nargs="+", default=[0.0, 5.0], help="contact damping [N s/m]")
    ap.add_argument("--fx", type=float, nargs="+", default=[2.0, 5.0], help="F_x^ref [N]")
    ap.add_argument(
        "--seconds",
        type=_positive("--seconds", 3600.0),
        default=12.0,
        help="force control after the earliest touch, per case [s]",
    )
    ap.add_argument("--controllers", nargs="+", default=[c[0] for c in CONTROLLERS])
    ap.add_argument(
        "--max-contact-stiffness",
        type=_positive("--max-contact-stiffness", 1e9),
        default=None,
        help="force.max_contact_stiffness the adaptive law derives its approach speed from [N/m] "
        "(default: controller.yaml's)",
    )
    add_engine_arguments(ap)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = parser()
    args = ap.parse_args(argv)
    robot, cfg, bus = load_robot(), load_controller(), load_bus()
    counts = tuple(d.counts_per_rad for d in bus.drives)
    if args.max_contact_stiffness is not None:
        cfg = cfg.with_force(max_contact_stiffness=args.max_contact_stiffness)
    controllers = list(CONTROLLERS)
    q0 = q0_reference(robot, cfg.ik.elbow)
    mount_x = load_profile(args.profile).mount_x if args.mount_x is None else args.mount_x
    extra = {} if args.inertia is None else {"inertia_scale": args.inertia}
    base = plant_options(args.profile, reference_pose=q0, mount_x=mount_x, **extra)
    if approach_distance(base) <= 0:
        ap.error(
            f"--mount-x {mount_x:g}: the tip at X0_ref (x = 0.45 m, radius {base.tip_radius:g} m) is "
            "through the face; accepted: a face in front of it"
        )
    v_a = ProposedController(robot, cfg.with_force(law="adaptive")).derived_approach_speed(q0)
    rows = plan(args, robot, cfg, base, counts, controllers, v_a)

    try:
        engine = Engine(EngineSpec(args.jobs or default_jobs(), args.cluster))
    except EngineError as e:
        print(f"{TOOL}: {e}", file=sys.stderr)
        return EXIT_CLUSTER
    print(
        f"profile {args.profile}, inertia {base.inertia_scale:g} x J_n, mount face at x = {mount_x:g} m, "
        f"force control until {args.seconds:g} s after the earliest touch; "
        "losses: the raw force below 0.05 N for 20 ms or more after the first touch (metrics.py)"
    )
    print(
        f"adaptive law: max_contact_stiffness {cfg.force.max_contact_stiffness:g} N/m, impact_force "
        f"{cfg.force.impact_force:g} N: approach at {v_a * 1e3:.2f} mm/s; band: within ±5 % of F^ref "
        "from 5 s after the touch to the end"
    )
    print(
        "| joints | K_e [N/m] | c [N s/m] | F^ref [N] | controller | touch [s] | peak [N] | losses "
        "| in band | ±5 % after [s] | mean [N] | σ [N] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    try:
        with engine, Progress(len(rows), TOOL, "runs") as pr:
            sweep(engine, rows, pr)
    except EngineError as e:
        print(f"{TOOL}: {e}", file=sys.stderr)
        return EXIT_CLUSTER
    print(f"({time.perf_counter() - t0:.0f} s on {engine.spec.describe()})")
    return EXIT_OK


def plan(
    args: argparse.Namespace, robot, cfg, base, counts: tuple[float, ...], controllers: list, v_a: float
) -> list:
    """The table's rows in order, each (its first five cells, :func:`run_case`'s
    arguments): per case (joints, stiffness, damping, F_x^ref) each chosen controller; an
    adaptive run lasts the gap / ``v_a`` (its derived approach speed) longer."""
    gap = approach_distance(base)
    rows: list[tuple[tuple, tuple]] = []
    cases = [("rigid", k) for k in args.rigid] + [("flexible", k) for k in args.flexible]
    for joints, k in cases:
        for c in args.damping:
            for fx in args.fx:
                opts = dataclasses.replace(base, joints=joints, contact_stiffness=k, contact_damping=c)
                for label, name, spec in controllers:
                    if label not in args.controllers:
                        continue
                    seconds = args.seconds + (gap / v_a if spec == "adaptive" else 0.0)
                    task = (robot, cfg, name, spec, opts, fx, seconds, counts)
                    rows.append(((joints, k, c, fx, label), task))
    return rows


def sweep(engine: Engine, rows: list[tuple[tuple, tuple]], pr: Progress) -> list[Outcome]:
    """:func:`run_case` of each row on ``engine``; each row printed once it and every row
    before it are in, ``pr`` moved on as each run finishes."""
    ready: dict[int, Outcome] = {}
    printed = 0

    def done(i: int, o: Outcome) -> None:
        nonlocal printed
        joints, k, _, _, label = rows[i][0]
        pr.advance(1, f"{joints} {k:.0e} {label}")
        ready[i] = o
        while printed in ready:
            pr.write(table_row(*rows[printed][0], ready.pop(printed)))
            printed += 1

    return engine.map(run_case, [task for _, task in rows], done)


if __name__ == "__main__":
    sys.exit(main())
