"""Bring-up over NMT/SDO against the emulated drives: the exact frames, clear errors."""

from __future__ import annotations

import dataclasses
import struct

import pytest
from bus_helpers import bring_up, buses, emulator

from drivers import cia402 as ds
from drivers.bring_up import BringUpError
from drivers.bus_config import load_bus
from sim_bus.ds402_device import Ds402Device
from sim_bus.faults import FaultPlan, NodeWindow, Window
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant


@pytest.fixture
def cfg():
    return load_bus()


def up(index: int, sub: int) -> bytes:
    """SDO initiate-upload request (CiA 301 §7.2.4.3.6)."""
    return struct.pack("<BHB4x", 0x40, index, sub)


def down(index: int, sub: int, fmt: str, value: int) -> bytes:
    """SDO expedited download request with the size indicated."""
    data = struct.pack("<" + fmt, value)
    cs = 0x23 | ((4 - len(data)) << 2)
    return struct.pack("<BHB", cs, index, sub) + data + bytes(4 - len(data))


def pdo(comm: int, mapping: int, cob: int, entries: list[int]) -> list[bytes]:
    out = [down(comm, 1, "I", cob | 1 << 31), down(mapping, 0, "B", 0)]
    out += [down(mapping, i + 1, "I", e) for i, e in enumerate(entries)]
    return [*out, down(mapping, 0, "B", len(entries)), down(comm, 2, "B", 1), down(comm, 1, "I", cob)]


def expected_master_frames(cfg) -> list[tuple[int, bytes]]:
    frames = [(0x000, bytes([0x80, 0]))]
    consumer = (127 << 16) | 300
    for i, d in enumerate(cfg.drives):
        n, sdo = d.node_id, 0x600 + d.node_id
        rpdo = [0x60710010 if j == i else 0x00030010 for j in range(3)]
        reqs = [up(0x1000, 0), *(up(0x1018, s) for s in (1, 2, 3, 4)), up(0x6076, 0)]
        reqs += [down(0x6060, 0, "b", 10), up(0x6061, 0), down(0x6072, 0, "H", 1440)]
        reqs += pdo(0x1400, 0x1600, 0x200, rpdo)
        reqs += pdo(0x1800, 0x1A00, 0x180 + n, [0x60410010, 0x60640020, 0x60770010])
        reqs += [down(0x1017, 0, "H", 100), down(0x1016, 1, "I", consumer)]
        frames += [(sdo, r) for r in reqs]
    cell = 0x600 + cfg.load_cell.node_id
    reqs = [up(0x1000, 0), *(up(0x1018, s) for s in (1, 2, 3, 4))]
    reqs += pdo(0x1800, 0x1A00, 0x18A, [0x20000020, 0x20010008, 0x20020008])
    reqs += [down(0x1017, 0, "H", 100)]
    frames += [(cell, r) for r in reqs]
    frames.append((0x000, bytes([0x01, 0])))
    for d in cfg.drives:  # SWITCH ON DISABLED -> READY -> SWITCHED ON -> OPERATION ENABLED
        sdo = 0x600 + d.node_id
        for cw in (0x0006, 0x0007, 0x000F):
            frames += [(sdo, up(0x6041, 0)), (sdo, down(0x6040, 0, "H", cw))]
        frames.append((sdo, up(0x6041, 0)))
    return frames


def test_start_up_sequence_is_exactly_the_expected_frames(robot, cfg):
    with buses(3) as (mbus, ebus, sniff):
        emu = emulator(ebus, cfg, RigidArmPlant(robot, PlantOptions(wall_x=None)))
        report = bring_up(mbus, emu, cfg)
        seen = []
        while (m := sniff.recv(0)) is not None:
            seen.append((m.arbitration_id, bytes(m.data)))
    master = [f for f in seen if f[0] == 0 or 0x600 <= f[0] < 0x680]
    assert master == expected_master_frames(cfg)
    # the emulator's side: four boot-ups, then one SDO response per request
    boot = [f for f in seen if 0x700 <= f[0] < 0x780]
    assert boot == [(0x700 + n, b"\x00") for n in (1, 2, 3, 10)]
    assert len([f for f in seen if 0x580 <= f[0] < 0x600]) == len(master) - 2
    assert [d.sm.state for d in emu.drives] == [ds.State.OPERATION_ENABLED] * 3
    assert report.rated_torque_mnm == {1: 144, 2: 144, 3: 88}
    assert report.identities[10].product_code == 0x404


def test_sdo_abort_names_node_object_and_code(robot, cfg):
    bad = dataclasses.replace(
        cfg,
        drives=(cfg.drives[0], dataclasses.replace(cfg.drives[1], max_torque_permille=3500), cfg.drives[2]),
    )
    with buses(2) as (mbus, ebus):
        emu = emulator(ebus, bad, RigidArmPlant(robot, PlantOptions(wall_x=None)))
        with pytest.raises(BringUpError) as ei:
            bring_up(mbus, emu, bad)
    assert str(ei.value) == (
        "node 2: object 0x6072:00: SDO abort 0x06090030 (Value range of parameter exceeded)"
    )


def test_missing_node_says_which_and_where(robot, cfg):
    plan = FaultPlan(silence=(NodeWindow(3, Window(0)),))
    with buses(2) as (mbus, ebus):
        emu = emulator(ebus, cfg, RigidArmPlant(robot, PlantOptions(wall_x=None)), plan)
        with pytest.raises(BringUpError) as ei:
            bring_up(mbus, emu, cfg, sdo_timeout=0.05)
    assert ei.value.node_id == 3
    assert str(ei.value).startswith("node 3: object 0x1000:00: no SDO response")
    assert "is the node on the bus?" in str(ei.value)


def test_rated_torque_mismatch_is_refused(robot, cfg):
    drive1 = dataclasses.replace(cfg.drives[0], motor_rated_torque_mnm=150)
    wrong = dataclasses.replace(cfg, drives=(drive1, *cfg.drives[1:]))
    with buses(2) as (mbus, ebus):
        emu = emulator(ebus, cfg, RigidArmPlant(robot, PlantOptions(wall_x=None)))  # the drive says 144
        with pytest.raises(BringUpError, match=r"node 1: rated torque 0x6076: 144 mN m, bus.yaml says 150"):
            bring_up(mbus, emu, wrong)


def test_fault_reset_works_only_on_a_rising_edge():
    dev = Ds402Device()
    for cw in (ds.CW_SHUTDOWN, ds.CW_SWITCH_ON, ds.CW_ENABLE_OPERATION):
        dev.on_controlword(cw)
    assert dev.state == ds.State.OPERATION_ENABLED
    assert dev.fault(0x5000)
    dev.tick()
    assert dev.state == ds.State.FAULT
    dev.on_controlword(0x0080)  # rising edge: reset
    assert dev.state == ds.State.SWITCH_ON_DISABLED
    dev.fault(0x5000)
    dev.tick()
    dev.on_controlword(0x0080)  # bit 7 still high: no edge, no reset
    assert dev.state == ds.State.FAULT
    dev.on_controlword(0x0000)
    dev.on_controlword(0x0080)
    assert dev.state == ds.State.SWITCH_ON_DISABLED


def test_fault_reset_refused_while_the_cause_persists():
    dev = Ds402Device()
    dev.fault(0x5000, cause_persists=True)
    dev.tick()
    dev.on_controlword(0x0000)
    dev.on_controlword(0x0080)
    assert dev.state == ds.State.FAULT
    dev.clear_cause()
    dev.on_controlword(0x0000)
    dev.on_controlword(0x0080)
    assert dev.state == ds.State.SWITCH_ON_DISABLED


@pytest.mark.parametrize(
    "sw, state",
    [
        (0x0250, ds.State.SWITCH_ON_DISABLED),
        (0x0231, ds.State.READY_TO_SWITCH_ON),
        (0x0233, ds.State.SWITCHED_ON),
        (0x0237, ds.State.OPERATION_ENABLED),
        (0x0217, ds.State.QUICK_STOP_ACTIVE),
        (0x0218, ds.State.FAULT),
        (0x021F, ds.State.FAULT_REACTION_ACTIVE),
        (0x0000, ds.State.NOT_READY_TO_SWITCH_ON),
    ],
)
def test_statusword_decoding(sw, state):
    assert ds.decode_statusword(sw) == state
