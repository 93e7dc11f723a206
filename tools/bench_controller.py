#!/usr/bin/env python3
"""Benchmark one ``update()`` per controller, and the IK and PFC steps on their own.

Prints median, p99, p99.9 and max in µs and the share of the 1 ms period, for

* each controller's ``update()`` on a realistic input stream (a recorded closed-loop run
  on the nominal plant, replayed, so the branches taken are the real ones);
* one LM IK iteration: the scalar implementation used in the loop, and a straightforward
  numpy implementation of the same equations, side by side (same inputs, same run);
* one PFC step for the three joints.

Timing on a shared 2-core VM is noisy: read the ratios, not the absolute numbers.

    python tools/bench_controller.py [--cycles 100000]
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np

from hpfc_hil.config import load_controller, load_robot
from hpfc_hil.control import CONTROLLER_NAMES, Measurement, References, RefMode, make_controller
from hpfc_hil.control.inverse_kinematics import LevenbergMarquardtIK, lm_step_numpy
from hpfc_hil.control.pfc import JointPfc
from hpfc_hil.experiments.progress import Progress
from hpfc_hil.paper import X0_REF, q0_reference
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant


def stats(ns: np.ndarray) -> dict[str, float]:
    us = ns / 1e3
    return {
        "median": float(np.median(us)),
        "p99": float(np.percentile(us, 99)),
        "p99.9": float(np.percentile(us, 99.9)),
        "max": float(us.max()),
    }


def row(label: str, s: dict[str, float], period_us: float = 1000.0) -> str:
    return (
        f"{label:34s} {s['median']:8.2f} {s['p99']:8.2f} {s['p99.9']:8.2f} {s['max']:9.1f}"
        f"   {100 * s['p99'] / period_us:6.2f} %"
    )


def record_inputs(robot, cfg, n: int) -> list[tuple[Measurement, References]]:
    """Measurements from a closed-loop run: joint move, then force control at 2 N."""
    q0 = q0_reference(robot, cfg.ik.elbow)
    ctrl = make_controller("proposed", robot, cfg)
    t_pos = n // 2 * robot.sample_time
    plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=t_pos))
    plant.reset((0.0, 0.0, 0.0))
    ctrl.reset(q0)
    joint = References(RefMode.JOINT, q=q0)
    force = References(RefMode.FORCE, X=X0_REF, fx=2.0)
    out = []
    for k in range(n):
        refs = joint if k < n // 2 else force
        m = Measurement(plant.joint_angles(), plant.load_cell())
        plant.step(ctrl.update(m, refs).tau)
        out.append((m, refs))
    return out


def time_calls(fn, args_seq) -> np.ndarray:
    out = np.empty(len(args_seq), dtype=np.int64)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for i, a in enumerate(args_seq):
            t0 = clock()
            fn(*a)
            out[i] = clock() - t0
    finally:
        gc.enable()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=100_000)
    ap.add_argument("--record", type=int, default=20_000, help="closed-loop cycles recorded and replayed")
    args = ap.parse_args()
    robot, cfg = load_robot(), load_controller()
    with Progress(len(CONTROLLER_NAMES) + 5, "bench_controller", "steps") as pr:
        bench(args, robot, cfg, pr)


def bench(args, robot, cfg, pr: Progress) -> None:
    """The figures, printed as they come; ``pr`` moved on a step each."""
    print = pr.write  # the rows on stdout without tearing a progress bar
    n = args.cycles
    inputs = record_inputs(robot, cfg, args.record)
    pr.advance(1, "inputs recorded")
    stream = [inputs[i % len(inputs)] for i in range(n)]

    print(f"{n} cycles each; µs                  median      p99    p99.9       max   p99/1ms")
    for name in CONTROLLER_NAMES:
        ctrl = make_controller(name, robot, cfg)
        ctrl.reset(q0_reference(robot, cfg.ik.elbow))
        law = f" [K_f {cfg.force.law}]" if name == "proposed" else ""  # the baselines keep theirs
        print(row(f"{name}.update(){law}", stats(time_calls(ctrl.update, stream))))
        pr.advance(1, f"{name}.update()")
    # the proposed method with the other force law, on the same inputs
    other = "adaptive" if cfg.force.law == "constant" else "constant"
    cfg_other = cfg.with_force(law=other)
    ctrl = make_controller("proposed", robot, cfg_other)
    ctrl.reset(q0_reference(robot, cfg.ik.elbow))
    print(row(f"proposed.update() [K_f {other}]", stats(time_calls(ctrl.update, stream))))
    pr.advance(1, f"proposed.update() [K_f {other}]")

    # IK step: scalar (used in the loop) vs plain numpy, on the same inputs
    rng = np.random.default_rng(0)
    arm = make_controller("proposed", robot, cfg).arm
    q_in = [tuple(v) for v in rng.uniform(-2, 2, size=(n, 3))]
    lows, highs = (0.3, -0.1, -0.5), (0.5, 0.1, 0.5)
    X_in = [tuple(v) for v in rng.uniform(lows, highs, size=(n, 3))]
    ik_cfg = cfg.ik
    ik = LevenbergMarquardtIK(
        arm, ik_cfg.weights, ik_cfg.damping_bias, ik_cfg.offset_limit, ik_cfg.singular_bias
    )
    s_scalar = stats(time_calls(ik.step, list(zip(X_in, q_in, strict=True))))
    pr.advance(1, "IK step (scalar)")
    w = np.array(ik_cfg.weights)
    np_args = [
        (arm, np.array(q), np.array(X), w, ik_cfg.damping_bias, ik_cfg.offset_limit)
        for q, X in zip(q_in, X_in, strict=True)
    ]
    s_numpy = stats(time_calls(lm_step_numpy, np_args))
    pr.advance(1, "IK step (numpy)")
    print(row("IK step (scalar, in the loop)", s_scalar))
    print(row("IK step (plain numpy)", s_numpy))
    ratio_med = s_numpy["median"] / s_scalar["median"]
    ratio_p99 = s_numpy["p99"] / s_scalar["p99"]
    print(f"{'  ratio numpy / scalar':34s} {ratio_med:8.2f} {ratio_p99:8.2f}")

    pfcs = [
        JointPfc(cfg.pfc.t_ref[i], robot.sample_time, 3, robot.nominal_inertia[i], robot.torque_limits[i])
        for i in range(3)
    ]

    def pfc3(q, dq, td, s):
        for i in range(3):
            pfcs[i].update(q[i], dq[i], td[i], s[i])

    pfc_in = [(q, q, (1.0, -2.0, 0.5), X) for q, X in zip(q_in, X_in, strict=True)]
    print(row("PFC step, 3 joints", stats(time_calls(pfc3, pfc_in))))
    pr.advance(1, "PFC step")


if __name__ == "__main__":
    main()
