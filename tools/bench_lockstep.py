#!/usr/bin/env python3
"""Lockstep closed loop over an in-process bus: real-time factor and where the time goes,
and the bus load of the frames actually sent.

Runs the proposed controller through the whole CAN stack (ArmIO ⇄ in-process python-can
bus ⇄ emulated drives ⇄ PyBullet) for the short IV-B sequence, timing the controller's
``update()``, the plant's ``step()`` (physics) and the rest (frame encode/decode, bus
transport, emulated devices). A sniffer on the same channel records every frame of the
cyclic phase; the bus load per 1 ms cycle is computed from them with the real bit
stuffing, and with the worst case.

Every plant profile found (:func:`sim_bus.plant_profiles.profile_names`: the shipped
ones and any on ``$HPFC_PROFILE_PATH``) runs in one invocation, side by side, each with
the physics substeps its highest resonance needs; the proposed controller with the
shipped config. Each over both transports, side by side: python-can's ``virtual`` bus
and the direct pair (``drivers.direct_bus``, what ``hpfc reproduce``, ``hpfc demo --bus``
and ``sim_bus.in_process`` use). The real-time factor is given on the wall clock and on
this thread's CPU time (the latter barely moves when other processes share the CPUs);
the table at the end has every run's.

    python tools/bench_lockstep.py [--seconds 8] [--profiles NAME ...]
        [--transports virtual direct]
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import can
import numpy as np

from drivers.arm_io import ArmIO
from drivers.bus_config import load_bus
from drivers.bus_load import frame_bits, worst_case_frame_bits
from drivers.direct_bus import direct_pair
from hpfc_hil.config import load_controller, load_robot
from hpfc_hil.control import make_controller
from hpfc_hil.experiments.progress import Progress
from hpfc_hil.loop.lockstep import run_over_bus
from hpfc_hil.paper import q0_reference, standard_phases
from sim_bus.emulator import ArmEmulator
from sim_bus.in_process import bring_up_in_process
from sim_bus.plant_profiles import plant_options, profile_names
from sim_bus.pybullet_arm import PybulletArmPlant


class Timed:
    """Wraps a callable and adds up the time spent in it."""

    def __init__(self, fn):
        self.fn, self.ns, self.n = fn, 0, 0

    def __call__(self, *a):
        t0 = time.perf_counter_ns()
        out = self.fn(*a)
        self.ns += time.perf_counter_ns() - t0
        self.n += 1
        return out


def run(seconds: float, sniffer: bool, profile: str = "soft", transport: str = "virtual"):
    robot, ctrl_cfg, cfg = load_robot(), load_controller(), load_bus()
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    half = seconds / 2
    if transport == "direct":  # point to point: no sniffer
        assert not sniffer
        buses: list[can.BusABC] = list(direct_pair("bench"))
    else:
        buses = [
            can.Bus(interface="virtual", channel="bench", receive_own_messages=False)
            for _ in range(2 + sniffer)
        ]
    mbus, ebus = buses[:2]
    plant = PybulletArmPlant(robot, plant_options(profile, reference_pose=q0, mount_from=half))
    emu = ArmEmulator(ebus, cfg, plant)
    bring_up_in_process(mbus, emu, cfg)
    if sniffer:
        while buses[2].recv(0) is not None:  # bring-up traffic is not the cyclic load
            pass
    ctrl = make_controller("proposed", robot, ctrl_cfg)
    ctrl_t = Timed(ctrl.update)
    ctrl.update = ctrl_t  # type: ignore[method-assign]
    phys_t = Timed(plant.step)
    plant.step = phys_t  # type: ignore[method-assign]
    io = ArmIO(mbus, cfg)
    cpu0 = time.thread_time_ns()
    t0 = time.perf_counter_ns()
    phases = standard_phases(q0, 2.0, half, half)
    out = run_over_bus(ctrl, io, phases, plant.arm, robot.sample_time, q0, pump=emu.service)
    total = time.perf_counter_ns() - t0
    cpu = time.thread_time_ns() - cpu0
    frames = []
    if sniffer:
        while (msg := buses[2].recv(0)) is not None:
            frames.append(msg)
    plant.close()
    for b in buses:
        b.shutdown()
    sim_s = len(out.trace.t) * robot.sample_time
    return cfg, sim_s, total, cpu, ctrl_t.ns, phys_t.ns, frames, plant.substeps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--seconds", type=float, default=8.0, help="simulated seconds (half joint move, half force)"
    )
    names = profile_names()
    ap.add_argument(
        "--profiles", nargs="+", choices=names, default=names, help="plant profiles (default: every one)"
    )
    ap.add_argument("--transports", nargs="+", choices=("virtual", "direct"), default=["virtual", "direct"])
    args = ap.parse_args()
    with Progress(2 + len(args.profiles) * len(args.transports), "bench_lockstep", "runs") as pr:
        bench(args, pr)


def bench(args, pr: Progress) -> None:
    """The runs, their figures printed as they come; ``pr`` moved on a run each."""
    print = pr.write  # the figures on stdout without tearing a progress bar
    factors = {}
    cpu_factors = {}
    steps = {}
    run(1.0, sniffer=False, profile=args.profiles[0], transport=args.transports[0])  # warm-up, not timed
    pr.advance(1, "warm-up")
    for profile in args.profiles:
        for transport in args.transports:
            cfg, sim_s, total, cpu, ctrl_ns, phys_ns, _, substeps = run(
                args.seconds, sniffer=False, profile=profile, transport=transport
            )
            pr.advance(1, f"{profile} over {transport}")
            n = round(sim_s / 1e-3)
            f = factors[profile, transport] = sim_s / (total / 1e9)
            fc = cpu_factors[profile, transport] = sim_s / (cpu / 1e9)
            steps[profile] = substeps
            print(f"profile {profile}, transport {transport}: {substeps} physics step(s) per cycle")
            print(f"  lockstep, {n} cycles ({sim_s:g} s simulated) in {total / 1e9:.3f} s wall")
            print(f"  real-time factor        {f:6.2f} x   (target: >= 10 x)")
            print(f"  on this thread's CPU    {fc:6.2f} x   ({cpu / 1e9:.3f} s)")
            print(f"  per cycle               {total / n / 1e3:7.1f} µs")
            split = (
                ("controller update()", ctrl_ns),
                ("physics (PyBullet)", phys_ns),
                ("frames + transport + devices", total - ctrl_ns - phys_ns),
            )
            for name, ns in split:
                print(f"    {name:28s} {ns / n / 1e3:7.1f} µs  {100 * ns / total:5.1f} %")
    for profile in args.profiles:
        if {"virtual", "direct"} <= set(args.transports):
            ratio = factors[profile, "direct"] / factors[profile, "virtual"]
            print(f"real-time factor {profile}, direct / virtual: {ratio:.2f}")
    if len(args.profiles) > 1:
        first = args.profiles[0]
        for profile in args.profiles[1:]:
            for t in args.transports:
                ratio = factors[profile, t] / factors[first, t]
                print(f"real-time factor {profile} / {first}, {t}: {ratio:.2f}")

    print("real-time factor per profile (wall clock / this thread's CPU time):")
    print(f"  {'profile':24s} {'steps':>5s}  " + "  ".join(f"{t:>16s}" for t in args.transports))
    for profile in args.profiles:
        cells = "  ".join(
            f"{factors[profile, t]:6.2f} / {cpu_factors[profile, t]:6.2f} x" for t in args.transports
        )
        print(f"  {profile:24s} {steps[profile]:5d}  {cells}")

    # second run with a sniffer on the channel (it costs transport time, so not timed)
    cfg, *_, frames, _ = run(args.seconds, sniffer=True, profile=args.profiles[0])
    pr.advance(1, "with the sniffer")
    per_cycle: dict[int, list[can.Message]] = defaultdict(list)
    cycle = 0
    for msg in frames:
        if msg.arbitration_id == cfg.sync_cob_id:
            cycle += 1
        per_cycle[cycle].append(msg)
    cycles_frames = [v for c, v in per_cycle.items() if c > 0]
    bits = np.array([sum(frame_bits(m.arbitration_id, bytes(m.data)) for m in v) for v in cycles_frames])
    worst = np.array([sum(worst_case_frame_bits(len(m.data)) for m in v) for v in cycles_frames])
    counts = np.array([len(v) for v in cycles_frames])
    us = 1e6 / cfg.bitrate
    print(f"bus load at {cfg.bitrate / 1e6:g} Mbit/s, layout '{cfg.rpdo_layout}', {cycle} cycles")
    print(f"  frames per cycle        median {int(np.median(counts))}, max {counts.max()}")
    for label, b in (("nominal (actual stuffing)", bits), ("worst-case stuffing", worst)):
        print(f"  {label:26s} mean {b.mean() * us / 10:5.1f} %   max {b.max() * us / 10:5.1f} %")


if __name__ == "__main__":
    main()
