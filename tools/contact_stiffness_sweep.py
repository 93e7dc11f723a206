#!/usr/bin/env python3
"""Force-loop behaviour against the wall stiffness, on the nominal plant.

For each controller (and both readings of the IK anchor of eq. 16 for the proposed one)
and each wall stiffness, run the short IV-B sequence (3 s joint move, 5 s force control)
and print the peak low-passed force, the mean and standard deviation of the force over
the last second, and where the tip ended (the wall is at x = 0.48 m). A standard
deviation well above the noise floor means sustained bouncing. The numbers back the
choices written in docs/method.md.

    python tools/contact_stiffness_sweep.py [--stiffness 100 1000 3000 10000]
"""

from __future__ import annotations

import argparse
import dataclasses

from hpfc_hil.config import load_controller, load_robot
from hpfc_hil.control import make_controller
from hpfc_hil.demo import q0_reference, run_closed_loop, standard_phases
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant

T_POS, T_FORCE = 3.0, 5.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stiffness", type=float, nargs="+", default=[100.0, 1000.0, 3000.0, 10000.0])
    ap.add_argument("--damping", type=float, default=50.0, help="wall damping [N s/m]")
    args = ap.parse_args()
    robot, cfg = load_robot(), load_controller()
    q0 = q0_reference(robot, cfg.ik.elbow)
    ik = cfg.ik
    variants = [
        ("proposed", "proposed (anchor estimate)", ik),
        # the other reading of the increment limit: |q̃| <= π rad/s · T_s from q̂ each cycle
        (
            "proposed",
            "proposed (estimate, π·T_s)",
            dataclasses.replace(ik, offset_limit=ik.increment_limit * robot.sample_time),
        ),
        ("proposed", "proposed (anchor reference)", dataclasses.replace(ik, anchor="reference")),
        ("hpfc", "hpfc", None),
        ("drac", "drac", None),
    ]
    print(f"wall damping {args.damping:g} N s/m; last 1 s of {T_FORCE:g} s force control")
    print(
        f"{'controller':30s} {'k [N/m]':>8s} {'F_ref':>5s} {'peak F':>8s} {'mean F':>8s} {'std F':>8s}"
        f" {'x end':>8s}"
    )
    for name, label, ik_cfg in variants:
        c = cfg if ik_cfg is None else dataclasses.replace(cfg, ik=ik_cfg)
        for k in args.stiffness:
            for fx in (2.0, 5.0):
                ctrl = make_controller(name, robot, c, "5N" if fx > 3 else "2N")
                opts = PlantOptions(
                    reference_pose=q0, wall_from=T_POS, wall_stiffness=k, wall_damping=args.damping
                )
                tr = run_closed_loop(
                    ctrl, RigidArmPlant(robot, opts), standard_phases(q0, fx, T_POS, T_FORCE), q_observer0=q0
                )
                last = tr.force_filtered[-1000:]
                peak = tr.force_filtered.max()
                x_end = tr.X[-1, 0]
                print(
                    f"{label:30s} {k:8g} {fx:5g} {peak:8.2f} {last.mean():8.3f} {last.std():8.3f}"
                    f" {x_end:8.4f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
