#!/usr/bin/env python3
"""Force loops against contact stiffness and damping, on the PyBullet emulator's plant.

Per case (joints rigid or flexible, contact stiffness, contact damping, F_x^ref) and per
controller (proposed with the adaptive K_f, proposed with K_f = 10 F_x^ref, HPFC, DRAC):
the arm starts at rest at q0_ref (X0_ref = [0.45, 0, 0]), the mount's face at x = 0.50 m
(as in IV-B: 4.5 cm to go, then the tip radius), and force control runs. Printed: the
peak contact force, the contact losses after the first touch (the force falling below
5 % of F_x^ref), the time from force on until the low-passed force stays within ±5 % of
F_x^ref, and the mean and σ of the low-passed force over the last second. A run lasts ``--seconds`` after the
touch it can make at the earliest: 4.5 cm / v_a for the adaptive law (which caps the
approach at v_a), at once for the others (they arrive within 0.5 s).

The loop here is the plant without the bus: what the bus adds is one cycle of torque
delay (the drive latches the RPDO at the next SYNC) and the encoder's quantisation, and
both are applied; the plant is the emulator's (``sim_bus.pybullet_arm``) with the
profile's values (``--profile``, default paper-hardware) except what a case sets.

    python tools/contact_stiffness_sweep.py [--profile paper-hardware] [--inertia 0.3]
        [--rigid 1e3 1e4 1e5] [--flexible 1e3 1e5 1e6] [--damping 0 5] [--fx 2 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from drivers.bus_config import load_bus
from hpfc_hil.config import load_controller, load_robot
from hpfc_hil.control import Measurement, References, RefMode, make_controller
from hpfc_hil.demo import X0_REF, q0_reference
from hpfc_hil.progress import Progress
from sim_bus.plant_profiles import DEFAULT_PROFILE, PROFILES, plant_options
from sim_bus.pybullet_arm import PybulletArmPlant

CONTROLLERS = (
    ("proposed adaptive K_f", "proposed", "adaptive"),
    ("proposed K_f = 10 F^ref", "proposed", "constant"),
    ("hpfc", "hpfc", None),
    ("drac", "drac", None),
)


@dataclasses.dataclass(frozen=True)
class Outcome:
    peak: float  #: [N]
    losses: int  #: contact losses after the first touch
    settle: float  #: [s] from force on; nan: never within ±5 % to the end
    mean: float  #: low-passed force, last second [N]
    sigma: float  #: [N]
    touch: float  #: first touch [s] from force on; nan: none


def run_case(robot, cfg, name, law, opts, fx, seconds) -> Outcome:
    if law is not None:
        cfg = cfg.with_force(law=law)
    q0 = opts.reference_pose
    plant = PybulletArmPlant(robot, opts)
    counts = [d.counts_per_rad for d in load_bus().drives]
    try:
        plant.reset(q0)
        ctrl = make_controller(name, robot, cfg, "5N" if fx > 3 else "2N")
        ctrl.reset(q0)
        refs = References(RefMode.FORCE, X=X0_REF, fx=fx)
        n = round(seconds / robot.sample_time)
        force, filt = np.empty(n), np.empty(n)
        tau = (0.0, 0.0, 0.0)
        for k in range(n):
            q = tuple(round(v * c) / c for v, c in zip(plant.joint_angles(), counts, strict=True))
            cmd = ctrl.update(Measurement(q, plant.load_cell()), refs)  # type: ignore[arg-type]
            plant.step(tau)  # the torque latched at this SYNC is last cycle's
            tau = cmd.tau
            force[k] = plant.contact_force
            filt[k] = cmd.internals.force_filtered
    finally:
        plant.close()
    Ts = robot.sample_time
    on = force > 0.05 * fx
    first = int(np.argmax(on)) if on.any() else -1
    losses = int(np.sum(on[first:-1] & ~on[first + 1 :])) if first >= 0 else 0
    outside = np.flatnonzero(np.abs(filt - fx) > 0.05 * fx)
    settle = (
        math.nan if outside.size and outside[-1] >= n - 1 else (outside[-1] + 1) * Ts if outside.size else 0.0
    )
    last = filt[-round(1.0 / Ts) :]
    return Outcome(
        float(force.max()),
        losses,
        settle,
        float(last.mean()),
        float(last.std()),
        first * Ts if first >= 0 else math.nan,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", choices=sorted(PROFILES), default=DEFAULT_PROFILE)
    ap.add_argument("--inertia", type=float, default=None, help="arm inertia / J_n (default: the profile's)")
    ap.add_argument("--rigid", type=float, nargs="*", default=[1e3, 1e4, 1e5], help="stiffness, rigid joints")
    ap.add_argument("--flexible", type=float, nargs="*", default=[1e3, 1e5, 1e6], help="stiffness, flexible")
    ap.add_argument("--damping", type=float, nargs="+", default=[0.0, 5.0], help="contact damping [N s/m]")
    ap.add_argument("--fx", type=float, nargs="+", default=[2.0, 5.0], help="F_x^ref [N]")
    ap.add_argument(
        "--seconds", type=float, default=12.0, help="force control after the earliest touch, per case [s]"
    )
    ap.add_argument("--controllers", nargs="+", default=[c[0] for c in CONTROLLERS])
    ap.add_argument(
        "--approach",
        type=float,
        nargs="+",
        default=None,
        help="approach speeds v_a [m/s] for the adaptive law, one row each (default: controller.yaml's)",
    )
    args = ap.parse_args()
    robot, cfg = load_robot(), load_controller()
    controllers = list(CONTROLLERS)
    if args.approach:
        controllers = [c for c in controllers if c[2] != "adaptive"]
        for v in args.approach:
            label = f"proposed adaptive K_f, v_a {v * 1e3:g} mm/s"
            controllers.insert(0, (label, "proposed", ("adaptive", v)))
            args.controllers.append(label)
    q0 = q0_reference(robot, cfg.ik.elbow)
    extra = {} if args.inertia is None else {"inertia_scale": args.inertia}
    base = plant_options(args.profile, reference_pose=q0, mount_x=0.50, **extra)
    print(
        f"profile {args.profile}, inertia {base.inertia_scale:g} x J_n, mount face at x = 0.50 m, "
        f"force control until {args.seconds:g} s after the earliest touch; "
        "losses: force below 5 % of F^ref after the first touch"
    )
    print(
        "| joints | K_e [N/m] | c [N s/m] | F^ref [N] | controller | touch [s] | peak [N] | losses "
        "| ±5 % after [s] | mean [N] | σ [N] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    cases = [("rigid", k) for k in args.rigid] + [("flexible", k) for k in args.flexible]
    chosen = [c for c in controllers if c[0] in args.controllers]
    total = len(cases) * len(args.damping) * len(args.fx) * len(chosen)
    t0 = time.perf_counter()
    with Progress(max(total, 1), "contact_stiffness_sweep", "runs") as pr:
        sweep(args, robot, cfg, base, cases, controllers, pr)
    print(f"({time.perf_counter() - t0:.0f} s)")


def sweep(args, robot, cfg, base, cases, controllers, pr: Progress) -> None:
    """A table row a case and controller, printed as it comes; ``pr`` moved on each."""
    for joints, k in cases:
        for c in args.damping:
            for fx in args.fx:
                opts = dataclasses.replace(base, joints=joints, contact_stiffness=k, contact_damping=c)
                for label, name, spec in controllers:
                    if label not in args.controllers:
                        continue
                    run_cfg, seconds, law = cfg, args.seconds, spec
                    if isinstance(spec, tuple):
                        law, v = spec
                        run_cfg = cfg.with_force(approach_speed=v)
                    if law == "adaptive":
                        seconds += 0.045 / run_cfg.force.approach_speed
                    o = run_case(robot, run_cfg, name, law, opts, fx, seconds)
                    pr.write(
                        f"| {joints} | {k:.0e} | {c:g} | {fx:g} | {label} | {o.touch:.2f} | {o.peak:.1f} "
                        f"| {o.losses} | {o.settle:.2f} | {o.mean:.2f} | {o.sigma:.3f} |"
                    )
                    pr.advance(1, f"{joints} {k:.0e} {label}")


if __name__ == "__main__":
    main()
