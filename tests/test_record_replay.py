"""Every run can record its bus traffic in candump format; a recorded log replays."""

from __future__ import annotations

import re

import can
import numpy as np
from bus_helpers import bring_up, buses, channel, emulator

from drivers.arm_io import ArmIO
from drivers.bus_config import load_bus
from drivers.bus_open import BusTap
from hpfc_hil.bus_lockstep import run_over_bus
from hpfc_hil.control import make_controller
from hpfc_hil.demo import q0_reference, standard_phases
from sim_bus.replay import RecordedDevices, frames_by_cycle
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant


def test_record_then_replay_gives_the_same_rpdos(robot, ctrl_cfg, tmp_path):
    cfg = load_bus()
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    phases = standard_phases(q0, 2.0, 0.8, 0.7)
    log = tmp_path / "run.log"
    with buses(2) as (mbus, ebus):
        tap = BusTap(mbus, record=log)
        plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=0.8))
        emu = emulator(ebus, cfg, plant)
        bring_up(tap, emu, cfg)
        first = run_over_bus(
            make_controller("proposed", robot, ctrl_cfg),
            ArmIO(tap, cfg),
            phases,
            plant.arm,
            robot.sample_time,
            q0,
            pump=emu.service,
        )
        tap.shutdown()  # flushes and closes the log
    text = log.read_text().splitlines()
    assert text[0].startswith("(") and "#" in text[0]  # candump -L: "(ts) can0 ID#DATA"
    dev, mas = frames_by_cycle(log, cfg)
    n = len(first.trace.t)
    assert len(dev) == n + 1
    assert all(len([m for m in c if 0x181 <= m.arbitration_id <= 0x18A]) == 4 for c in dev[1:])
    assert all(sum(m.arbitration_id == 0x200 for m in c) == 1 for c in mas[1:])

    # replay: the devices' frames from the log, the controller fresh
    ch = channel()
    mbus = can.Bus(interface="virtual", channel=ch)
    rbus = can.Bus(interface="virtual", channel=ch)
    try:
        rec = RecordedDevices(rbus, log, cfg)
        second = run_over_bus(
            make_controller("proposed", robot, ctrl_cfg),
            ArmIO(mbus, cfg),
            phases,
            plant.arm,
            robot.sample_time,
            q0,
            pump=rec.pump,
        )
    finally:
        mbus.shutdown()
        rbus.shutdown()
    assert np.array_equal(first.permille, second.permille)
    assert np.array_equal(first.trace.q, second.trace.q)


def test_a_tap_recording_sends_and_receives_from_two_threads_keeps_every_line_whole(tmp_path):
    """The daemon's tap is written by the loop (sends) and by a notifier thread (receives)
    at once: every frame is one whole candump line (the suite once read a torn log here)."""
    import threading  # noqa: PLC0415

    log = tmp_path / "two.log"
    with buses(2) as (a, b):
        tap = BusTap(a, record=log)
        n = 3000
        sent = [
            can.Message(arbitration_id=0x600 + k % 8, data=bytes([k & 0xFF] * 8), is_extended_id=False)
            for k in range(n)
        ]

        def peer() -> None:
            for m in sent:
                b.send(
                    can.Message(
                        arbitration_id=0x580 + (m.arbitration_id & 7), data=m.data, is_extended_id=False
                    )
                )

        def reader(out: list) -> None:
            while len(out) < n:
                msg = tap.recv(5.0)
                if msg is None:
                    return
                out.append(msg)

        got: list = []
        threads = [threading.Thread(target=peer), threading.Thread(target=reader, args=(got,))]
        for t in threads:
            t.start()
        for m in sent:
            tap.send(m)
        for t in threads:
            t.join(30)
        tap.shutdown()
    assert len(got) == n
    lines = log.read_text().splitlines()  # raises on a torn multi-byte sequence
    assert len(lines) == 2 * n
    bad = [
        line
        for line in lines
        if not re.fullmatch(r"\(\d+\.\d{6}\) \S+ [0-9A-F]{3}#[0-9A-F]{16}( [RT])?", line)
    ]
    assert bad == []
