"""Every run can record its bus traffic in candump format; a recorded log replays."""

from __future__ import annotations

import re

import can
import numpy as np
import pytest
from bus_helpers import bring_up, buses, channel, emulator

from drivers.arm_io import ArmIO
from drivers.bus_config import load_bus
from drivers.bus_open import IN_PROCESS_LOG_CHANNEL, BusTap, open_bus, produced_ids
from hpfc_hil.control import make_controller
from hpfc_hil.loop.lockstep import run_over_bus
from hpfc_hil.paper import q0_reference, standard_phases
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
    assert text[0].startswith("(") and "#" in text[0]  # candump -L: "(ts) can0 ID#DATA T"
    logged = list(can.LogReader(str(log)))
    assert {m.channel for m in logged} == {IN_PROCESS_LOG_CHANNEL}
    master_ids = produced_ids(cfg, "master")
    assert [m.is_rx for m in logged] == [m.arbitration_id not in master_ids for m in logged]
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
    # one channel name; the tap's own sends (0x60x) are T, what it received (0x58x) R
    bad = [
        line
        for line in lines
        if not re.fullmatch(
            r"\(\d+\.\d{6}\) can0 (6[0-9A-F]{2}#[0-9A-F]{16} T|58[0-9A-F]#[0-9A-F]{16} R)", line
        )
    ]
    assert bad == []
    assert sum(line.endswith(" T") for line in lines) == n


def test_a_log_has_the_channel_name_of_the_bus_opened_and_the_direction_of_each_frame(tmp_path):
    """``open_bus(record=...)`` logs under the channel it opened (or ``log_channel``);
    ``can.LogReader`` gives back the channel and is_rx: False for sent, True for received."""
    cfg = load_bus()
    ch = channel()
    peer = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        for log_channel, want in ((None, ch), ("vcan7", "vcan7")):
            log = tmp_path / f"{want}.log"
            bus = open_bus(cfg, "master", "virtual", ch, record=log, log_channel=log_channel)
            sync = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
            bus.send(sync)
            peer.send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False))
            assert bus.recv(5.0).arbitration_id == 0x181
            bus.shutdown()
            assert peer.recv(5.0).arbitration_id == 0x080
            assert sync.channel is None and sync.is_rx  # the sender's message is not touched
            got = [(m.channel, m.arbitration_id, m.is_rx) for m in can.LogReader(str(log))]
            assert got == [(want, 0x080, False), (want, 0x181, True)]
            lines = log.read_text().splitlines()
            assert [line.split()[1] for line in lines] == [want, want]
            assert [line.split()[-1] for line in lines] == ["T", "R"]
    finally:
        peer.shutdown()


@pytest.mark.parametrize("name", ["", "can 0", "a\tb"])
def test_a_log_channel_that_a_candump_line_cannot_carry_is_refused(tmp_path, name):
    with buses(1) as (bus,), pytest.raises(ValueError, match=r"log channel = .*; accepted: a non-empty name"):
        BusTap(bus, record=tmp_path / "x.log", log_channel=name)
