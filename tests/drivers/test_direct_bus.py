"""The direct pair (drivers/direct_bus.py): a python-can bus between two ends in one
process, what the lockstep runs use. Frames on it are checked field by field, and a
closed loop over it must give the very trace the python-can virtual bus gives."""

from __future__ import annotations

import threading
import time

import can
import numpy as np
import pytest

from drivers.bus_config import load_bus
from drivers.bus_open import BusTap, OutgoingFrames
from drivers.direct_bus import DirectBus, direct_pair
from hpfc_hil.control import make_controller
from hpfc_hil.loop.lockstep import run_over_bus
from hpfc_hil.paper import q0_reference, standard_phases
from sim_bus.in_process import in_process_arm
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant


@pytest.fixture
def pair():
    a, b = direct_pair("test")
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


def _msg(cob: int, data: bytes | bytearray) -> can.Message:
    return can.Message(arbitration_id=cob, data=data, is_extended_id=False)


def test_frames_reach_the_other_end_in_order_and_never_the_sender(pair):
    a, b = pair
    sent = [_msg(0x180 + i, bytes([i, 2 * i])) for i in range(1, 6)]
    for m in sent:
        a.send(m)
    assert b.pending == 5 and a.pending == 0
    got = [b.recv(0.0) for _ in range(5)]
    assert [m.arbitration_id for m in got] == [0x181, 0x182, 0x183, 0x184, 0x185]
    assert [bytes(m.data) for m in got] == [bytes([i, 2 * i]) for i in range(1, 6)]
    assert all(m.dlc == 2 and m.is_rx and not m.is_extended_id for m in got)
    assert all(m.channel == b.channel for m in got)
    assert b.recv(0.0) is None and a.recv(0.0) is None  # nothing more, nothing looped back
    assert a.frames_sent == 5 and b.frames_sent == 0


def test_every_field_of_the_frame_is_carried(pair):
    a, b = pair
    m = can.Message(
        arbitration_id=0x1ABCDEF,
        data=b"\x01\x02\x03",
        is_extended_id=True,
        is_remote_frame=False,
        is_error_frame=False,
    )
    b.send(m)
    r = a.recv(0.0)
    assert r is not None and r is not m
    assert r.equals(m, timestamp_delta=None, check_channel=False, check_direction=False)
    assert r.is_rx and r.timestamp > 0.0


@pytest.mark.parametrize(
    "flag", ["is_remote_frame", "is_error_frame", "is_fd", "bitrate_switch", "error_state_indicator"]
)
def test_each_flag_is_carried_on_its_own(pair, flag):
    a, b = pair
    m = can.Message(arbitration_id=0x123, data=b"", is_extended_id=False)
    setattr(m, flag, True)
    a.send(m)
    r = b.recv(0.0)
    flags = ("is_remote_frame", "is_error_frame", "is_fd", "bitrate_switch", "error_state_indicator")
    assert {f for f in flags if getattr(r, f)} == {flag}


def test_a_shut_down_end_refuses_to_receive_and_a_waiting_recv_ends():
    a, b = direct_pair("shut")
    a.shutdown()
    with pytest.raises(can.CanOperationError, match="recv on a bus that is shut down"):
        a.recv(0.0)
    waiting = threading.Timer(0.05, b.shutdown)
    waiting.start()
    try:
        with pytest.raises(can.CanOperationError, match="shut down while waiting for a frame"):
            b.recv(10.0)  # bounded: ends when the bus is shut, not after 10 s
    finally:
        waiting.join(10)


def test_the_sender_may_refill_its_frame_once_send_returns(pair):
    """OutgoingFrames reuses one Message per COB-ID; what was sent must not change."""
    a, b = pair
    out = OutgoingFrames()
    a.send(out(0x201, b"\x10\x00"))
    a.send(out(0x201, b"\x20\x00"))  # the same object, refilled
    first, second = b.recv(0.0), b.recv(0.0)
    assert bytes(first.data) == b"\x10\x00" and bytes(second.data) == b"\x20\x00"


def test_a_bytearray_payload_is_frozen_when_sent(pair):
    a, b = pair
    payload = bytearray(b"\x01\x02")
    a.send(_msg(0x181, payload))
    payload[0] = 0xFF  # a sender that changes its buffer afterwards
    r = b.recv(0.0)
    assert r.data == b"\x01\x02" and isinstance(r.data, bytes)


def test_recv_waits_up_to_its_timeout_and_no_longer_returns_nothing(pair):
    _, b = pair
    t0 = time.monotonic()
    assert b.recv(0.05) is None
    assert time.monotonic() - t0 >= 0.05
    assert b.recv(0.0) is None


def test_a_waiting_recv_gets_a_frame_sent_from_another_thread(pair):
    a, b = pair
    th = threading.Timer(0.05, lambda: a.send(_msg(0x701, b"\x05")))
    th.start()
    try:
        r = b.recv(10.0)  # bounded; returns as soon as the frame is there
    finally:
        th.join(10)
    assert r is not None and r.arbitration_id == 0x701


def test_filters_apply_as_on_any_python_can_bus():
    a, b = direct_pair("filters")
    try:
        b.set_filters([{"can_id": 0x180, "can_mask": 0x780}])  # TPDO1 of any node
        for cob in (0x701, 0x181, 0x581, 0x183):
            a.send(_msg(cob, b"\x00"))
        got = []
        while (m := b.recv(0.0)) is not None:
            got.append(m.arbitration_id)
        assert got == [0x181, 0x183]
    finally:
        a.shutdown()
        b.shutdown()


def test_send_after_shutdown_raises_and_a_frame_to_a_closed_end_is_dropped():
    a, b = direct_pair("closing")
    b.shutdown()
    a.send(_msg(0x080, b""))  # nobody listens: dropped, as on a bus without receivers
    assert a.frames_dropped == 1 and a.frames_sent == 0
    a.shutdown()
    with pytest.raises(can.CanOperationError, match="send on a bus that is shut down"):
        a.send(_msg(0x080, b""))
    a.shutdown()  # twice is harmless


def test_a_tap_records_the_direct_traffic_as_a_candump_log(tmp_path, pair):
    a, b = pair
    log = tmp_path / "direct.log"
    tap = BusTap(a, record=log)
    tap.send(_msg(0x080, b""))
    b.send(_msg(0x181, b"\x01\x02\x03\x04"))
    assert tap.recv(0.0).arbitration_id == 0x181
    tap.shutdown()
    frames = list(can.LogReader(str(log)))
    assert [(f.arbitration_id, bytes(f.data)) for f in frames] == [(0x080, b""), (0x181, b"\x01\x02\x03\x04")]


def test_a_direct_bus_is_a_python_can_bus(pair):
    a, _ = pair
    assert isinstance(a, can.BusABC) and isinstance(a, DirectBus)
    assert "direct pair" in a.channel_info


def test_in_process_arm_names_its_transports():
    arm = in_process_arm(load_bus(), RigidArmPlant.__new__(RigidArmPlant), transport="serial")
    with pytest.raises(ValueError, match="transport = 'serial'; accepted: 'direct', 'virtual'"):
        arm.__enter__()


def test_the_closed_loop_over_the_direct_pair_is_the_one_over_the_virtual_bus(robot, soft_cfg):
    """Same frames, same order, same trace: the transport changes nothing but the time."""
    q0 = q0_reference(robot, soft_cfg.ik.elbow)
    traces, counters = {}, {}
    for transport in ("virtual", "direct"):
        plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=1.0))
        with in_process_arm(load_bus(), plant, transport=transport) as arm:
            ctrl = make_controller("proposed", robot, soft_cfg)
            run = run_over_bus(
                ctrl,
                arm.io,
                standard_phases(q0, 2.0, 1.0, 1.5),
                plant.arm,
                robot.sample_time,
                q0,
                pump=arm.emulator.service,
            )
            traces[transport] = run
            counters[transport] = (arm.io.counters.frames_in, arm.io.counters.frames_out)
            assert run.readings_incomplete == 0 and arm.emulator.stats.unknown == 0
    v, d = traces["virtual"], traces["direct"]
    assert counters["virtual"] == counters["direct"] and counters["direct"][0] > 4 * 2500
    np.testing.assert_array_equal(v.permille, d.permille)
    np.testing.assert_array_equal(v.trace.q, d.trace.q)
    np.testing.assert_array_equal(v.trace.force, d.trace.force)
    assert np.any(d.trace.force > 0.0)  # the wall was met: the force path was exercised
