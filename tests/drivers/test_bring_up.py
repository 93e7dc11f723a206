"""Bring-up over NMT/SDO against the emulated drives: the exact frames, clear errors, and
a restarted master meeting drives that faulted when the previous one died."""

from __future__ import annotations

import dataclasses
import logging
import struct
import threading
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager

import can
import pytest
from bus_helpers import bring_up, buses, channel, emulator
from canopen.sdo.exceptions import SdoAbortedError

from drivers import cia402 as ds
from drivers.arm_io import ArmIO
from drivers.bring_up import BringUpError, Master
from drivers.bus_config import load_bus
from sim_bus.devices import EMCY_INJECTED, EMCY_RPDO_TIMEOUT
from sim_bus.ds402_device import Ds402Device
from sim_bus.emulator import ArmEmulator
from sim_bus.faults import DriveFault, FaultPlan, NodeWindow, Window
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
        reqs = [up(0x1000, 0), *(up(0x1018, s) for s in (1, 2, 3, 4)), up(0x6502, 0), up(0x6076, 0)]
        reqs += [up(0x608F, 1), up(0x608F, 2), up(0x6091, 1), up(0x6091, 2)]  # encoder, gear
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
    frames += [(0x600 + d.node_id, up(0x6041, 0)) for d in cfg.drives]  # any drive in fault?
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
    assert report.fault_resets == {}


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


# --- a restarted master meets drives in fault --------------------------------------------
#: generous: on a loaded machine the emulator's thread may answer late, and canopen's retry
#: of a timed-out request leaves a second, stale response for the next one to trip over
SDO_TIMEOUT = 2.0
ACCEPTED = "0x8130 (heartbeat / life guard error), 0x8250 (RPDO timeout)"
ENABLE = (0x0006, 0x0007, 0x000F)


def serve_error_code(emu: ArmEmulator, codes: dict[int, int] | None = None) -> None:
    """The emulated drives serve 0x603F (CiA 402 error code) from their state machine's
    fault code; ``codes[node]`` makes a node answer another code instead."""
    for d in emu.drives:
        node = d.cfg.node_id
        if node not in (codes or {}):
            continue
        served = d.store.get_data

        def get_data(index, subindex, check_readable=False, _served=served, _code=(codes or {})[node]):
            if (index, subindex) == (ds.ERROR_CODE, 0):
                return struct.pack("<H", _code)
            return _served(index, subindex, check_readable)

        d.store.get_data = get_data  # type: ignore[method-assign]


def without_error_code(emu: ArmEmulator) -> None:
    """Drives without 0x603F (an older drive): an upload of it is aborted, object does
    not exist (0x06020000), as CiA 301 has a server answer for an object it lacks."""
    for d in emu.drives:
        served = d.store.get_data

        def get_data(index, subindex, check_readable=False, _served=served):
            if (index, subindex) == (ds.ERROR_CODE, 0):
                raise SdoAbortedError(0x06020000)
            return _served(index, subindex, check_readable)

        d.store.get_data = get_data  # type: ignore[method-assign]


@contextmanager
def channel_buses() -> Iterator[tuple[str, ExitStack]]:
    """A fresh channel and a stack that shuts every bus opened with :func:`open_on` on it."""
    with ExitStack() as stack:
        yield channel(), stack


def open_on(ch: str, stack: ExitStack) -> can.BusABC:
    """A bus on ``ch`` from now on: it receives only frames sent after it was opened, as
    the socket of a freshly started process would."""
    bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    stack.callback(bus.shutdown)
    return bus


def drain(bus: can.BusABC) -> list[tuple[int, bytes]]:
    out = []
    while (m := bus.recv(0)) is not None:
        out.append((m.arbitration_id, bytes(m.data)))
    return out


def master_sdo_after_nmt_start(frames: list[tuple[int, bytes]]) -> list[tuple[int, bytes]]:
    i = frames.index((0x000, bytes([0x01, 0])))
    return [f for f in frames[i + 1 :] if 0x600 <= f[0] < 0x680]


def kill_master(io: ArmIO, emu: ArmEmulator, cycles: int | None = None) -> None:
    """The old master dies: SYNCs without RPDOs (the emulator's time is SYNCs; they stand
    for the time a real drive's RPDO watchdog counts). By default until the drives have
    faulted and then one SYNC more: the RPDO timeout fires at SYNC ``rpdo_timeout_cycles +
    1`` (fault reaction, fault at the end of that cycle), and the emulated 0x6041 is
    sampled at SYNC, so it reads *fault* from the next one on."""
    for _ in range(io.cfg.rpdo_timeout_cycles + 2 if cycles is None else cycles):
        io.sync()
        emu.service()


def plant(robot) -> RigidArmPlant:
    return RigidArmPlant(robot, PlantOptions(wall_x=None))


def test_restarted_master_resets_drives_faulted_by_rpdo_timeout(robot, cfg, caplog):
    with channel_buses() as (ch, stack):
        old, ebus, sniff = (open_on(ch, stack) for _ in range(3))
        emu = emulator(ebus, cfg, plant(robot))
        bring_up(old, emu, cfg)
        kill_master(ArmIO(old, cfg), emu)
        assert [(d.sm.state, d.sm.fault_code) for d in emu.drives] == [(ds.State.FAULT, 0x8250)] * 3
        drain(sniff)
        new = open_on(ch, stack)  # the restarted daemon: it never saw the EMCYs
        with (
            caplog.at_level(logging.INFO, logger="drivers.bring_up"),
            emu.serving(),
            Master(new, cfg, sdo_timeout=SDO_TIMEOUT) as m,
        ):
            report = m.bring_up()
        frames = drain(sniff)
    assert report.fault_resets == {1: EMCY_RPDO_TIMEOUT, 2: EMCY_RPDO_TIMEOUT, 3: EMCY_RPDO_TIMEOUT}
    assert [d.sm.state for d in emu.drives] == [ds.State.OPERATION_ENABLED] * 3
    for n in (1, 2, 3):
        assert f"node {n}: fault 0x8250 (RPDO timeout) from before this master started: reset" in (
            caplog.messages
        )
    # every drive: statusword (fault), 0x603F, the reset edge, statusword (switch on
    # disabled); only then is any drive walked to operation enabled
    expected = []
    for n in (1, 2, 3):
        sdo = 0x600 + n
        expected += [(sdo, up(0x6041, 0)), (sdo, up(0x603F, 0))]
        expected += [(sdo, down(0x6040, 0, "H", 0x0000)), (sdo, down(0x6040, 0, "H", 0x0080))]
        expected += [(sdo, up(0x6041, 0))]
    for n in (1, 2, 3):
        for cw in ENABLE:
            expected += [(0x600 + n, up(0x6041, 0)), (0x600 + n, down(0x6040, 0, "H", cw))]
        expected.append((0x600 + n, up(0x6041, 0)))
    assert master_sdo_after_nmt_start(frames) == expected


def test_without_0x603f_the_code_of_an_emcy_the_master_received_is_used(robot, cfg, caplog):
    """A drive without 0x603F (abort: object does not exist): the master
    falls back on the EMCY, here because its bus was open when the drive faulted."""
    with channel_buses() as (ch, stack):
        old, ebus, new = (open_on(ch, stack) for _ in range(3))
        emu = emulator(ebus, cfg, plant(robot))
        without_error_code(emu)
        bring_up(old, emu, cfg)
        kill_master(ArmIO(old, cfg), emu)
        with (
            caplog.at_level(logging.INFO, logger="drivers.bring_up"),
            emu.serving(),
            Master(new, cfg, sdo_timeout=SDO_TIMEOUT) as m,
        ):
            report = m.bring_up()
    assert report.fault_resets == {1: 0x8250, 2: 0x8250, 3: 0x8250}
    assert [d.sm.state for d in emu.drives] == [ds.State.OPERATION_ENABLED] * 3
    assert "node 2: error code from its EMCY (0x603F: SDO abort 0x06020000 " in "\n".join(caplog.messages)


def test_a_fault_whose_code_is_unknown_is_not_reset(robot, cfg):
    """Neither 0x603F nor an EMCY: the code is unknown, and an unknown fault is refused."""
    with channel_buses() as (ch, stack):
        old, ebus = (open_on(ch, stack) for _ in range(2))
        emu = emulator(ebus, cfg, plant(robot))
        without_error_code(emu)
        bring_up(old, emu, cfg)
        kill_master(ArmIO(old, cfg), emu)
        with (
            pytest.raises(BringUpError) as ei,
            emu.serving(),
            Master(open_on(ch, stack), cfg, sdo_timeout=SDO_TIMEOUT) as m,
        ):
            m.bring_up()
    assert ei.value.node_id == 1
    msg = str(ei.value)
    assert msg.startswith("node 1: statusword 0x6041: 0x0208: in fault with an unknown error code (0x603F:")
    assert "no EMCY received from it since this master started" in msg and ACCEPTED in msg
    assert [d.sm.state for d in emu.drives] == [ds.State.FAULT] * 3


def test_a_fault_of_another_kind_refuses_the_bring_up_before_any_drive_is_enabled(robot, cfg):
    """Drive 2 faults with an injected hardware fault (0x5000) while the old master runs;
    then the master dies and drives 1 and 3 fault on RPDO timeout. The new master resets
    drive 1, refuses drive 2, and enables nothing."""
    plan = FaultPlan(drive_faults=(DriveFault(2, at_cycle=3),))
    with channel_buses() as (ch, stack):
        old, ebus, sniff = (open_on(ch, stack) for _ in range(3))
        emu = emulator(ebus, cfg, plant(robot), plan)
        bring_up(old, emu, cfg)
        io = ArmIO(old, cfg)
        for _ in range(5):
            io.sync()
            emu.service()
            io.write((0.0, 0.0, 0.0))
        kill_master(io, emu)
        assert [d.sm.fault_code for d in emu.drives] == [EMCY_RPDO_TIMEOUT, EMCY_INJECTED, EMCY_RPDO_TIMEOUT]
        drain(sniff)
        with (
            pytest.raises(BringUpError) as ei,
            emu.serving(),
            Master(open_on(ch, stack), cfg, sdo_timeout=SDO_TIMEOUT) as m,
        ):
            m.bring_up()
        frames = master_sdo_after_nmt_start(drain(sniff))
    assert ei.value.node_id == 2
    assert str(ei.value) == (
        "node 2: statusword 0x6041: in fault with error code 0x5000 (device hardware); not a "
        f"communication fault that a master restart explains (bring-up resets only {ACCEPTED}); "
        "reset it at the drive after checking it (hpfc fault-reset after bring-up is not offered)"
    )
    assert [d.sm.state for d in emu.drives] == [ds.State.SWITCH_ON_DISABLED, ds.State.FAULT, ds.State.FAULT]
    assert frames[-2:] == [(0x602, up(0x6041, 0)), (0x602, up(0x603F, 0))]  # no reset edge for it
    enabling = {down(0x6040, 0, "H", cw) for cw in ENABLE}
    assert not [f for f in frames if f[1] in enabling]  # no drive was walked toward enabled


def test_a_restart_fault_that_a_reset_does_not_clear_refuses_the_bring_up(robot, cfg):
    """A drive reporting 0x8250 whose fault stays after the reset edge (here: an injected
    fault whose cause persists, reported as 0x8250) is not enabled."""
    plan = FaultPlan(drive_faults=(DriveFault(3, at_cycle=1, cause_cycles=10**6),))
    with channel_buses() as (ch, stack):
        old, ebus = (open_on(ch, stack) for _ in range(2))
        emu = emulator(ebus, cfg, plant(robot), plan)
        serve_error_code(emu, {3: EMCY_RPDO_TIMEOUT})
        bring_up(old, emu, cfg)
        io = ArmIO(old, cfg)
        for _ in range(2):
            io.sync()
            emu.service()
            io.write((0.0, 0.0, 0.0))
        with (
            pytest.raises(BringUpError) as ei,
            emu.serving(),
            Master(open_on(ch, stack), cfg, sdo_timeout=SDO_TIMEOUT) as m,
        ):
            m.bring_up()
    assert str(ei.value) == (
        "node 3: statusword 0x6041: fault 0x8250 (RPDO timeout) still there after a fault reset "
        "(fault): its cause persists"
    )
    assert emu.drives[2].sm.state == ds.State.FAULT


def test_a_drive_still_in_fault_reaction_is_refused(robot, cfg):
    """Found in *fault reaction active* (the emulated 0x6041 lags by one SYNC here), the
    drive is neither reset (the edge only acts in *fault*) nor enabled."""
    with channel_buses() as (ch, stack):
        old, ebus = (open_on(ch, stack) for _ in range(2))
        emu = emulator(ebus, cfg, plant(robot))
        bring_up(old, emu, cfg)
        kill_master(ArmIO(old, cfg), emu, cfg.rpdo_timeout_cycles + 1)
        with (
            pytest.raises(BringUpError) as ei,
            emu.serving(),
            Master(open_on(ch, stack), cfg, sdo_timeout=SDO_TIMEOUT) as m,
        ):
            m.bring_up()
    assert str(ei.value) == (
        "node 1: statusword 0x6041: 0x020F (fault reaction active): the drive is still reacting "
        "to a fault; try again once it is in fault"
    )


def test_frames_waiting_before_the_master_starts_are_dispatched_before_it_returns(cfg):
    """An EMCY and a stale SDO answer (of a previous master) wait on the new master's bus:
    ``with Master`` dispatches both before its first request, in the calling thread, so the
    EMCY is known at once and the stale answer cannot be taken for a later request's (the
    race behind a rare 'Node returned a value for 0x6041:00 instead' at bring-up)."""
    with channel_buses() as (ch, stack):
        other, new = open_on(ch, stack), open_on(ch, stack)
        other.send(
            can.Message(
                arbitration_id=0x082, data=bytes([0x50, 0x82, 0x11, 0, 0, 0, 0, 0]), is_extended_id=False
            )
        )
        other.send(
            can.Message(
                arbitration_id=0x581,
                data=bytes([0x4B, 0x41, 0x60, 0x00, 0x37, 0x02, 0, 0]),
                is_extended_id=False,
            )
        )
        m = Master(new, cfg, sdo_timeout=SDO_TIMEOUT)
        seen: list[tuple[int, str]] = []

        class Spy(can.Listener):
            def on_message_received(self, msg: can.Message) -> None:
                seen.append((msg.arbitration_id, threading.current_thread().name))

        m.network.listeners.append(Spy())
        with m:
            active = m.ports[2].node.emcy.active
            assert [e.code for e in active] == [0x8250]
            me = threading.current_thread().name
            assert seen == [(0x082, me), (0x581, me)]  # in this thread, before __enter__ returned
