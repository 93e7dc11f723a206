"""Contract tests of the driver layer (``drivers/``), written against the surviving mutants
listed in docs/mutation.md: exact boundaries, literal CiA 301/402 values (COB-IDs 0x180 + n,
0x200 + n, 0x580 + n, 0x600 + n, 0x700 + n, 0x080 + n; statusword and controlword patterns;
EMCY codes), hand-derived frame lengths, the frames on a python-can ``virtual`` bus and the
texts and log lines an operator reads. The standards' values are written out here as
literals, never taken from the constants of the code under test."""

from __future__ import annotations

import dataclasses
import logging
import math
import shutil
import struct
import threading
from contextlib import contextmanager

import can
import pytest
from bus_helpers import brought_up, buses, emulator
from canopen.sdo.exceptions import SdoAbortedError

from drivers.arm_io import ArmIO
from drivers.bring_up import BringUpError, Master, enable_drive, error_code_name, reset_restart_fault
from drivers.bus_config import load_bus
from drivers.bus_load import frame_bits, stuff_count
from drivers.cia402 import State
from drivers.pdo import MappedObject, PdoLayout, drive_tpdo, encode_torques, layouts_for, load_cell_tpdo
from drivers.shutdown import disable_drives
from hpfc_hil.config import ConfigError, default_config_dir
from sim_bus.faults import FaultPlan, NodeWindow, Window
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant

# --- literals from the standards ----------------------------------------------------------

#: CiA 301 SDO frames: initiate upload request (ccs 2), expedited download of 2 bytes (0x2B)
READ_SW = struct.pack("<BHB4x", 0x40, 0x6041, 0)
DISABLE_VOLTAGE = struct.pack("<BHBH2x", 0x2B, 0x6040, 0, 0x0000)
NMT_STOP_ALL = (0x000, bytes([0x02, 0x00]))  #: NMT "stop remote node" (cs 0x02) to all nodes


@pytest.fixture
def cfg():
    return load_bus()


# --- drivers/bus_load: frame lengths at the edges of the accepted range --------------------
#
# Hand-derived: a base data frame with identifier 0 and no data is SOF, 11 identifier bits,
# RTR, IDE, r0 and a DLC of 0000: 19 dominant (0) bits. The CRC-15 of an all-zero message
# is 0 (the shift register starts at 0 and never sees a 1): 15 more zeros. 34 equal bits
# get a stuff bit after every fifth one, each stuff bit (1) starting a new run: 34 // 5 = 6
# stuff bits. Then 13 bits that are never stuffed (CRC delimiter, ACK slot and delimiter,
# EOF, IFS): 34 + 6 + 13 = 53.


def test_identifier_0_with_no_data_is_a_valid_frame_of_53_bits():
    assert frame_bits(0x000, b"") == 53


def test_the_highest_11_bit_identifier_0x7ff_is_accepted():
    # 47 bits unstuffed (SOF … IFS with DLC 0), at most 55 with the textbook stuffing bound
    assert 47 <= frame_bits(0x7FF, b"") <= 55


@pytest.mark.parametrize("can_id", [-1, 0x800])
def test_an_identifier_outside_0_to_0x7ff_is_refused_naming_the_accepted_range(can_id):
    with pytest.raises(ValueError, match=r"accepted: 11-bit id, 0-8 bytes"):
        frame_bits(can_id, b"")


def test_nine_data_bytes_are_refused_and_the_message_names_the_length():
    with pytest.raises(ValueError) as ei:
        frame_bits(0x123, bytes(9))
    assert str(ei.value) == "can_id = 0x123, 9 bytes; accepted: 11-bit id, 0-8 bytes"


@pytest.mark.parametrize(
    "bits, n",
    [
        # five 0s: a stuff bit (1); it and three 1s are a run of four: no second stuff bit
        ([0] * 5 + [1] * 3, 1),
        # it and four 1s are a run of five: a second stuff bit
        ([0] * 5 + [1] * 4, 2),
        # after the stuff bit (1) a 0 starts a new run: four 0s need no stuff bit
        ([0] * 5 + [0] * 4, 1),
    ],
)
def test_a_stuff_bit_counts_as_the_first_bit_of_the_next_run(bits, n):
    assert stuff_count(bits) == n


# --- drivers/pdo --------------------------------------------------------------------------


def test_a_drive_tpdo_decodes_the_literal_frame_of_cia_301_little_endian_fields():
    """TPDO1 of drive 1 (COB-ID 0x181): statusword 0x0237 (37 02), position 8000 counts
    (40 1F 00 00), torque actual −10 ‰ (F6 FF)."""
    lay = drive_tpdo(1)
    assert lay.cob_id == 0x181
    frame = bytes.fromhex("3702401f0000f6ff")
    assert lay.unpack(frame) == (0x0237, 8000, -10)
    assert lay.pack(0x0237, 8000, -10) == frame


def test_a_load_cell_tpdo_decodes_the_literal_frame():
    """Load cell node 10 (0x18A): force −20000 counts (E0 B1 FF FF), counter 0x11, status 0x02."""
    lay = load_cell_tpdo(10)
    assert lay.cob_id == 0x18A
    assert lay.unpack(bytes.fromhex("e0b1ffff1102")) == (-20000, 0x11, 0x02)


def test_a_tpdo_of_the_wrong_length_is_not_decoded():
    with pytest.raises(struct.error):
        drive_tpdo(1).unpack(bytes(7))


def test_a_pdo_of_exactly_64_bits_is_accepted_and_one_bit_more_is_refused():
    """CiA 301: a PDO carries at most 8 bytes (64 bits). A 1-bit object (BOOLEAN) makes the
    65-bit case possible."""
    i32 = MappedObject("a", 0x2000, 0, 32, True)
    flag = MappedObject("flag", 0x2003, 0, 1, False)
    assert PdoLayout(0x181, (i32, i32)).dlc == 8
    with pytest.raises(ValueError, match=r"PDO 0x181 maps more than 64 bits"):
        PdoLayout(0x181, (i32, i32, flag))


def test_the_shared_layout_says_so_and_sends_one_frame_on_the_shared_cob_id(cfg):
    lay = layouts_for(cfg)
    assert lay.shared is True
    assert encode_torques(lay, (1, -2, 3)) == [(0x200, bytes.fromhex("0100feff0300"))]


def test_the_shared_frame_goes_out_on_the_configured_shared_cob_id(cfg):
    moved = dataclasses.replace(cfg, shared_rpdo_cob_id=0x210)
    lay = layouts_for(moved)
    assert lay.shared_frame is not None and lay.shared_frame.cob_id == 0x210
    assert [p.cob_id for p in lay.drive_rpdo] == [0x210] * 3
    assert encode_torques(lay, (0, 0, 0)) == [(0x210, bytes(6))]


def test_the_per_drive_layout_is_not_shared_and_sends_one_frame_per_drive_at_0x200_plus_n(cfg):
    lay = layouts_for(dataclasses.replace(cfg, rpdo_layout="per_drive"))
    assert lay.shared is False and lay.shared_frame is None
    assert encode_torques(lay, (1, -2, 3)) == [
        (0x201, bytes.fromhex("0100")),
        (0x202, bytes.fromhex("feff")),
        (0x203, bytes.fromhex("0300")),
    ]


@pytest.mark.parametrize("permille", [(1, 2), (1, 2, 3, 4)])
def test_per_drive_packing_with_a_torque_count_other_than_three_raises(cfg, permille):
    lay = layouts_for(dataclasses.replace(cfg, rpdo_layout="per_drive"))
    with pytest.raises(ValueError):
        encode_torques(lay, permille)  # type: ignore[arg-type]


# --- drivers/shutdown ---------------------------------------------------------------------


def _plant(robot) -> RigidArmPlant:
    return RigidArmPlant(robot, PlantOptions(wall_x=None))


def _frames(sniff: can.BusABC) -> list[tuple[int, bytes]]:
    out = []
    while (m := sniff.recv(0)) is not None:
        out.append((m.arbitration_id, bytes(m.data)))
    return out


def test_all_drives_off_logs_the_shutdown_line_at_info(robot, cfg, caplog):
    with (
        brought_up(robot, cfg) as (master, emu, _),
        caplog.at_level(logging.DEBUG, "drivers.shutdown"),
        emu.serving(),
    ):
        disable_drives(master, cfg)
    (rec,) = [r for r in caplog.records if r.getMessage().startswith("drive states at shutdown")]
    assert rec.levelno == logging.INFO
    assert [r for r in caplog.records if r.levelno > logging.INFO] == []


def test_a_drive_that_never_answered_is_reported_no_answer_last_known_none(cfg, caplog):
    """No device on the bus and no bring-up before: nothing was ever read from any drive."""
    with buses(2) as (mbus, sniff), caplog.at_level(logging.DEBUG, "drivers.shutdown"):
        master = Master(mbus, cfg, sdo_timeout=0.02)
        states = disable_drives(master, cfg, retries=1)
        frames = _frames(sniff)
    assert states == {1: None, 2: None, 3: None}
    rec = caplog.records[-1]
    assert rec.levelno == logging.WARNING
    assert rec.getMessage() == (
        "drive states at shutdown: 1: NO ANSWER (last known: none), 2: NO ANSWER (last known: none), "
        "3: NO ANSWER (last known: none)"
    )
    requests = [f for f in frames if f[0] == 0x000 or (0x600 < f[0] < 0x680 and f[1][0] != 0x80)]
    assert requests == [
        *((0x600 + n, x) for n in (1, 2, 3) for x in (DISABLE_VOLTAGE, READ_SW)),
        NMT_STOP_ALL,
    ]


def test_the_default_is_three_attempts_per_drive(robot, cfg):
    """A silent drive 3: three times disable voltage and statusword read, nothing more."""
    plan = FaultPlan(silence=(NodeWindow(3, Window(1)),))
    with brought_up(robot, cfg, plan, sdo_timeout=0.05) as (master, emu, sniff):
        with emu.serving():
            states = disable_drives(master, cfg)
        to3 = [d for c, d in _frames(sniff) if c == 0x603 and d[0] != 0x80]  # 0x80: SDO abort
    assert states[3] is None
    assert to3 == [DISABLE_VOLTAGE, READ_SW] * 3


WHAT_OBJ = (("disable voltage", "0x6040"), ("statusword", "0x6041"))


def test_each_failed_attempt_is_logged_at_debug_with_node_attempt_and_cause(robot, cfg, caplog):
    plan = FaultPlan(silence=(NodeWindow(3, Window(1)),))
    with (
        brought_up(robot, cfg, plan, sdo_timeout=0.05) as (master, emu, _),
        caplog.at_level(logging.DEBUG, "drivers.shutdown"),
        emu.serving(),
    ):
        disable_drives(master, cfg, retries=2)
    debug = [r.getMessage() for r in caplog.records if r.levelno == logging.DEBUG]
    assert len(debug) == 4
    for text, (what, attempt, obj) in zip(
        debug,
        [(what, attempt, obj) for attempt in (1, 2) for what, obj in WHAT_OBJ],
        strict=True,
    ):
        prefix = f"node 3: {what}, attempt {attempt}: node 3: object {obj}:00: no SDO response ("
        assert text.startswith(prefix), text
        assert text.endswith("): is the node on the bus?"), text


def test_an_nmt_stop_that_cannot_be_sent_is_logged_as_an_error_and_the_states_still_returned(
    robot, cfg, caplog, monkeypatch
):
    with brought_up(robot, cfg) as (master, emu, _), caplog.at_level(logging.DEBUG, "drivers.shutdown"):

        def nmt(command: int, node: int = 0) -> None:
            raise can.CanOperationError("transmit buffer full")

        monkeypatch.setattr(master, "nmt", nmt)
        with emu.serving():
            states = disable_drives(master, cfg)
    assert states == {n: State.SWITCH_ON_DISABLED for n in (1, 2, 3)}
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert [r.getMessage() for r in errors] == ["NMT stop not sent: transmit buffer full"]


# --- drivers/bring_up ---------------------------------------------------------------------


#: SDO requests to a drive (CiA 301 expedited download of 2 bytes to 0x6040)
def _cw(value: int) -> bytes:
    return struct.pack("<BHBH2x", 0x2B, 0x6040, 0, value)


def _up(index: int, sub: int = 0) -> bytes:
    return struct.pack("<BHB4x", 0x40, index, sub)


ACCEPTED_CODES = "0x8130 (heartbeat / life guard error), 0x8250 (RPDO timeout)"


@contextmanager
def pre_operational(robot, cfg, sdo_timeout: float = 1.0):
    """(master, emulator, third bus): the devices powered on (pre-operational, nothing
    configured yet), the master not yet listening; the caller enters ``emu.serving()`` and
    the master. Frames sent on the third bus before that are waiting for the master."""
    with buses(3) as (mbus, ebus, dev):
        emu = emulator(ebus, cfg, _plant(robot))
        emu.power_on()
        yield Master(mbus, cfg, sdo_timeout=sdo_timeout), emu, dev


def _to(frames: list[tuple[int, bytes]], cob: int) -> list[bytes]:
    return [d for c, d in frames if c == cob]


def _in_fault(drive, code: int) -> None:
    """An emulated drive in *fault* with ``code`` (fault reaction, one cycle, sampled)."""
    assert drive.sm.fault(code)
    drive.sm.tick()
    drive.sample(0.0)


def _emcy(dev: can.BusABC, node: int, code: int) -> None:
    data = struct.pack("<HB5x", code, 0x01)  # CiA 301 EMCY: code LSB first, error register
    dev.send(can.Message(arbitration_id=0x080 + node, data=data, is_extended_id=False))


@pytest.mark.parametrize(
    "code, name",
    [
        (0x8250, "RPDO timeout"),  # the code itself
        (0x8251, "protocol error"),  # its sub-class 0x82xx
        (0x2311, "current, device output side"),  # sub-class 0x23xx
        (0x5123, "device hardware"),  # no sub-class 0x51xx: the class 0x5xxx
        (0x4A00, "temperature"),  # class 0x4xxx
        (0xFF12, "device specific"),
        (0xA000, "unknown code"),  # CiA 301 defines no class 0xAxxx
    ],
)
def test_an_error_code_is_named_by_itself_else_its_sub_class_else_its_class(code, name):
    assert error_code_name(code) == name


def test_an_sdo_abort_with_a_code_outside_cia_301_says_unknown_abort_code(robot, cfg):
    with pre_operational(robot, cfg) as (master, emu, _):

        def refuse(_v: int) -> None:
            raise SdoAbortedError(0x06FF0000)

        emu.drives[1].store.on_write(0x6072, 0, refuse)
        with emu.serving(), master, pytest.raises(BringUpError) as ei:
            master.ports[2].write(0x6072, 0, "H", 1440)
    assert str(ei.value) == "node 2: object 0x6072:00: SDO abort 0x06FF0000 (unknown abort code)"
    assert (ei.value.node_id, ei.value.what) == (2, "object 0x6072:00")


def test_an_answer_of_the_wrong_size_names_node_object_and_both_sizes(robot, cfg):
    """0x6076 is UNSIGNED32 (4 bytes); a drive answering 2 bytes is refused."""
    with pre_operational(robot, cfg) as (master, emu, _):
        store = emu.drives[0].store
        served = store.get_data

        def get_data(index, subindex, check_readable=False):
            if (index, subindex) == (0x6076, 0):
                return b"\x90\x00"
            return served(index, subindex, check_readable)

        store.get_data = get_data  # type: ignore[method-assign]
        with emu.serving(), master, pytest.raises(BringUpError) as ei:
            master.ports[1].read(0x6076, 0, "I")
    e = ei.value
    assert (e.node_id, e.what, e.cause) == (1, "object 0x6076:00", "2 bytes, expected 4")
    assert str(e) == "node 1: object 0x6076:00: 2 bytes, expected 4"


def test_read_optional_gives_the_value_and_an_empty_reason_or_none_and_the_abort(robot, cfg):
    with pre_operational(robot, cfg) as (master, emu, _), emu.serving(), master:
        port = master.ports[3]
        assert port.read_optional(0x6076, 0, "I") == (88, "")  # bus.yaml: drive 3 rated 88 mN m
        value, why = port.read_optional(0x6078, 0, "H")  # not in the emulated drive's dictionary
    assert value is None and why.startswith("SDO abort 0x06020000 (")


def test_a_statusword_with_bit_15_set_reads_as_unsigned16(robot, cfg):
    """0x6041 is UNSIGNED16; bit 15 is manufacturer specific. 0x8001 has no CiA 402 state."""
    with pre_operational(robot, cfg) as (master, emu, _):
        emu.drives[0].store[0x6041, 0] = 0x8001
        with emu.serving(), master:
            assert master.ports[1].read_state() == (0x8001, None)
            with pytest.raises(BringUpError) as ei:
                enable_drive(master.ports[1])
    assert ei.value.node_id == 1
    assert str(ei.value) == (
        "node 1: statusword 0x6041: 0x8001 (undefined); clear the cause and send a fault reset"
    )


def test_enable_drive_refuses_a_drive_in_fault_and_does_not_reset_it(robot, cfg):
    with pre_operational(robot, cfg) as (master, emu, dev):
        _in_fault(emu.drives[1], 0x5000)
        with emu.serving(), master, pytest.raises(BringUpError) as ei:
            enable_drive(master.ports[2])
        frames = _frames(dev)
    assert ei.value.node_id == 2
    assert str(ei.value) == (
        "node 2: statusword 0x6041: 0x0208 (fault); clear the cause and send a fault reset"
    )
    assert _to(frames, 0x602) == [READ_SW]  # no controlword at all


@pytest.mark.parametrize("max_steps", [None, 2])
def test_a_drive_that_ignores_its_controlword_is_given_up_after_max_steps_default_6(robot, cfg, max_steps):
    with pre_operational(robot, cfg) as (master, emu, dev):
        emu.drives[2].store.on_write(0x6040, 0, lambda _cw: None)  # accepted, no transition
        with emu.serving(), master, pytest.raises(BringUpError) as ei:
            if max_steps is None:
                enable_drive(master.ports[3])
            else:
                enable_drive(master.ports[3], max_steps=max_steps)
        frames = _frames(dev)
    assert ei.value.node_id == 3
    assert str(ei.value) == "node 3: statusword 0x6041: did not reach operation enabled"
    # switch on disabled each time: statusword read, shutdown (0x0006), max_steps times
    assert _to(frames, 0x603) == [READ_SW, _cw(0x0006)] * (max_steps or 6)


def test_the_error_code_comes_from_0x603f_when_the_drive_serves_it(robot, cfg):
    with pre_operational(robot, cfg) as (master, emu, _):
        _in_fault(emu.drives[0], 0x8250)
        with emu.serving(), master:
            assert master.ports[1].fault_code() == (0x8250, "0x603F")


def test_the_error_code_comes_from_the_emcy_when_0x603f_reads_0(robot, cfg):
    with pre_operational(robot, cfg) as (master, emu, dev):
        _in_fault(emu.drives[0], 0x8130)
        emu.drives[0].store[0x603F, 0] = 0x0000
        _emcy(dev, 1, 0x8130)  # waiting for the master before any SDO answer
        with emu.serving(), master:
            assert master.ports[1].fault_code() == (0x8130, "its EMCY (0x603F reads 0)")


def test_without_0x603f_and_without_an_emcy_the_error_code_is_unknown(robot, cfg):
    with pre_operational(robot, cfg) as (master, emu, _):
        _in_fault(emu.drives[0], 0x8130)
        emu.drives[0].store[0x603F, 0] = 0x0000
        with emu.serving(), master:
            assert master.ports[1].fault_code() == (
                None,
                "0x603F reads 0; no EMCY received from it since this master started",
            )


def test_a_statusword_out_of_fault_forgets_the_emcys_seen_before_and_one_in_fault_keeps_them(robot, cfg):
    with pre_operational(robot, cfg) as (master, emu, dev):
        _in_fault(emu.drives[1], 0x8250)
        _emcy(dev, 1, 0x8250)
        _emcy(dev, 2, 0x8250)
        with emu.serving(), master:
            assert master.ports[1].read_state() == (0x0240, State.SWITCH_ON_DISABLED)
            assert master.ports[2].read_state() == (0x0208, State.FAULT)
            assert [e.code for e in master.ports[1].node.emcy.active] == []
            assert [e.code for e in master.ports[2].node.emcy.active] == [0x8250]
            assert master.ports[2].last_state == State.FAULT


def test_a_drive_out_of_fault_is_left_alone_by_the_fault_step(robot, cfg):
    with pre_operational(robot, cfg) as (master, emu, dev):
        with emu.serving(), master:
            assert reset_restart_fault(master.ports[1]) is None
        frames = _frames(dev)
    assert _to(frames, 0x601) == [READ_SW]


def test_a_restart_fault_read_from_0x603f_is_reset_with_one_warning_line(robot, cfg, caplog):
    with (
        pre_operational(robot, cfg) as (master, emu, dev),
        caplog.at_level(logging.DEBUG, "drivers.bring_up"),
    ):
        _in_fault(emu.drives[0], 0x8250)
        with emu.serving(), master:
            assert reset_restart_fault(master.ports[1]) == 0x8250
        frames = _frames(dev)
    assert emu.drives[0].sm.state == State.SWITCH_ON_DISABLED
    assert [(r.levelno, r.getMessage()) for r in caplog.records] == [
        (logging.WARNING, "node 1: fault 0x8250 (RPDO timeout) from before this master started: reset")
    ]
    assert _to(frames, 0x601) == [READ_SW, _up(0x603F), _cw(0x0000), _cw(0x0080), READ_SW]


def test_a_restart_fault_known_from_its_emcy_logs_where_the_code_came_from(robot, cfg, caplog):
    with (
        pre_operational(robot, cfg) as (master, emu, dev),
        caplog.at_level(logging.DEBUG, "drivers.bring_up"),
    ):
        _in_fault(emu.drives[0], 0x8130)
        emu.drives[0].store[0x603F, 0] = 0x0000
        _emcy(dev, 1, 0x8130)
        with emu.serving(), master:
            assert reset_restart_fault(master.ports[1]) == 0x8130
    assert [(r.levelno, r.getMessage()) for r in caplog.records] == [
        (
            logging.WARNING,
            "node 1: fault 0x8130 (heartbeat / life guard error) from before this master started: reset",
        ),
        (logging.INFO, "node 1: error code from its EMCY (0x603F reads 0)"),
    ]


def test_a_fault_with_an_unknown_code_is_refused_with_the_whole_explanation(robot, cfg):
    with pre_operational(robot, cfg) as (master, emu, _):
        _in_fault(emu.drives[0], 0x8250)
        emu.drives[0].store[0x603F, 0] = 0x0000
        with emu.serving(), master, pytest.raises(BringUpError) as ei:
            reset_restart_fault(master.ports[1])
    assert str(ei.value) == (
        "node 1: statusword 0x6041: 0x0208: in fault with an unknown error code (0x603F reads 0; no EMCY "
        "received from it since this master started); bring-up resets only communication faults that a "
        f"master restart explains ({ACCEPTED_CODES}); check the drive and reset it there"
    )


def test_a_reset_that_leaves_an_undefined_statusword_refuses_the_bring_up(robot, cfg):
    with pre_operational(robot, cfg) as (master, emu, _):
        drive = emu.drives[0]
        _in_fault(drive, 0x8250)

        def garble(_cw: int) -> None:
            drive.store[0x6041, 0] = 0x0001  # no CiA 402 state has this pattern

        drive.store.on_write(0x6040, 0, garble)
        with emu.serving(), master, pytest.raises(BringUpError) as ei:
            reset_restart_fault(master.ports[1])
    assert str(ei.value) == (
        "node 1: statusword 0x6041: fault 0x8250 (RPDO timeout) still there after a fault reset "
        "(undefined state): its cause persists"
    )


@pytest.mark.parametrize(
    "node, device_type, message",
    [
        (2, 0x00020194, "node 2: device type 0x1000: profile 404, expected 402"),
        (10, 0x00000192, "node 10: device type 0x1000: profile 402, expected 404"),
    ],
)
def test_a_device_of_the_wrong_profile_is_refused(robot, cfg, node, device_type, message):
    with pre_operational(robot, cfg) as (master, emu, _):
        dev = emu.load_cell if node == 10 else emu.drives[node - 1]
        dev.store[0x1000, 0] = device_type
        with emu.serving(), master, pytest.raises(BringUpError) as ei:
            master.bring_up()
    assert ei.value.node_id == node and str(ei.value) == message


def test_a_mode_display_other_than_cst_is_refused_and_read_as_integer8(robot, cfg):
    """CiA 402 0x6061 is INTEGER8; negative modes are manufacturer specific."""
    with pre_operational(robot, cfg) as (master, emu, _):
        store = emu.drives[0].store

        def mode(_m: int) -> None:
            store[0x6061, 0] = -1

        store.on_write(0x6060, 0, mode)
        with emu.serving(), master, pytest.raises(BringUpError) as ei:
            master.bring_up()
    assert str(ei.value) == "node 1: modes of operation display 0x6061: -1, expected 10 (CST)"


def test_bring_up_with_values_at_the_top_of_their_unsigned_ranges(robot, cfg, caplog):
    """0x1017 producer heartbeat (UNSIGNED16) of 40000 ms; 0x1016:1 consumer time saturated
    at 0xFFFF ms (40000 × 3 does not fit 16 bits): node 127 in bits 16-23, 0xFFFF in 0-15;
    an identity entry (0x1018, UNSIGNED32) with bit 31 set (the revision: vendor id and
    product code are checked against the EDS)."""
    wide = dataclasses.replace(cfg, heartbeat_period_ms=40000, heartbeat_misses=3)
    with pre_operational(robot, wide) as (master, emu, _), caplog.at_level(logging.INFO, "drivers.bring_up"):
        emu.drives[0].store[0x1018, 4] = 0xDEADBEEF
        emu.drives[1].store[0x1018, 3] = 0x80000001
        with emu.serving(), master:
            report = master.bring_up()
    assert report.identities[1].serial == 0xDEADBEEF
    assert report.identities[2].revision == 0x80000001
    for d in emu.drives:
        assert d.store[0x1017, 0] == 40000
        assert d.store[0x1016, 1] == 0x007FFFFF
    assert emu.load_cell.store[0x1017, 0] == 40000
    assert caplog.messages[-1] == "bring-up done: 3 drives in operation enabled, load cell started"


@pytest.mark.parametrize(
    "period, misses, consumer",
    [
        (32767, 2, 0x007FFFFE),  # 65534 ms: fits
        (21845, 3, 0x007FFFFF),  # 65535 ms exactly: the largest UNSIGNED16 time
        (32768, 2, 0x007FFFFF),  # 65536 ms: saturated at 0xFFFF
    ],
)
def test_the_consumer_time_is_period_times_misses_saturated_at_0xffff(robot, cfg, period, misses, consumer):
    """0x1016:1: consumer node id 127 (0x7F) in bits 16-23, the time in ms in bits 0-15."""
    c = dataclasses.replace(cfg, heartbeat_period_ms=period, heartbeat_misses=misses)
    with pre_operational(robot, c) as (master, emu, _), emu.serving(), master:
        master.bring_up()
    assert [d.store[0x1016, 1] for d in emu.drives] == [consumer] * 3


def test_a_rated_torque_beyond_2_31_is_reported_as_the_unsigned32_the_drive_sent(robot, cfg):
    """0x6076 is UNSIGNED32: a drive answering 0x80000000 is refused with that value."""
    with pre_operational(robot, cfg) as (master, emu, _):
        emu.drives[0].store[0x6076, 0] = 0x80000000
        with emu.serving(), master, pytest.raises(BringUpError) as ei:
            master.bring_up()
    assert str(ei.value) == "node 1: rated torque 0x6076: 2147483648 mN m, bus.yaml says 144 mN m"


# --- drivers/arm_io -----------------------------------------------------------------------

TPDO_D1 = bytes.fromhex("3702401f0000f6ff")  #: drive 1: 0x0237, 8000 counts, −10 ‰


def _send(dev: can.BusABC, cob: int, data: bytes = b"", **kw) -> None:
    dev.send(can.Message(arbitration_id=cob, data=data, is_extended_id=kw.pop("is_extended_id", False), **kw))


def test_frames_that_are_not_base_data_frames_are_counted_unknown_and_never_decoded(cfg):
    """An extended-format frame with identifier 0x181 and a valid TPDO payload, a remote
    frame 0x181 and an error frame: none is drive 1's TPDO1 (CiA 301 PDOs are base data
    frames), each is one 'unknown', and drive 1's values stay as they were."""
    with buses(2) as (mbus, dev):
        io = ArmIO(mbus, cfg)
        io.sync()
        _send(dev, 0x181, TPDO_D1, is_extended_id=True)
        _send(dev, 0x181, is_remote_frame=True, dlc=8)
        _send(dev, 0x181, is_error_frame=True)
        r = io.read(0.0)
    assert (io.counters.unknown, io.counters.malformed, io.counters.frames_in) == (3, 0, 3)
    assert r.fresh == (False, False, False, False) and r.statusword == (0, 0, 0) and r.q[0] == 0.0


def test_each_frame_in_and_out_is_counted_once_and_each_malformed_one_once(cfg):
    with buses(2) as (mbus, dev):
        io = ArmIO(mbus, cfg)
        io.sync()
        io.heartbeat()
        io.write((0.0, 0.0, 0.0))
        io.sync()
        assert io.counters.frames_out == 4  # SYNC, heartbeat, one shared RPDO, SYNC
        for _ in range(2):  # each kind twice, after other malformed ones
            _send(dev, 0x181, TPDO_D1[:7])  # TPDO1 one byte short
            _send(dev, 0x18A, bytes(5))  # load cell TPDO one byte short
            _send(dev, 0x082, bytes(7))  # EMCY is 8 bytes
        _send(dev, 0x701, b"\x05\x00")  # heartbeat is 1 byte: not a heartbeat
        _send(dev, 0x123, b"\x05")  # nobody's COB-ID, one byte like a heartbeat
        _send(dev, 0x702, b"\x05")  # drive 2 operational
        _send(dev, 0x70A, b"\x7f")  # load cell pre-operational
        _send(dev, 0x081, bytes.fromhex("5082010000000000"))  # EMCY 0x8250 of node 1
        _send(dev, 0x08A, bytes.fromhex("0050010000000000"))  # EMCY 0x5000 of node 10
        _send(dev, 0x181, TPDO_D1)
        r = io.read(0.0)
    c = io.counters
    assert (c.frames_in, c.malformed, c.unknown, c.heartbeats, c.emcy) == (13, 6, 2, 2, 2)
    assert r.fresh == (True, False, False, False) and r.statusword[0] == 0x0237
    assert io.last_heartbeat == {2: (2, 0x05), 10: (2, 0x7F)}
    assert [(e.node_id, e.code) for e in r.emcy] == [(1, 0x8250), (10, 0x5000)]


def test_per_drive_rpdos_count_three_frames_out(cfg):
    with buses(2) as (mbus, dev):
        io = ArmIO(mbus, dataclasses.replace(cfg, rpdo_layout="per_drive"))
        io.write((0.0, 0.0, 0.0))
        got = _frames(dev)
    assert io.counters.frames_out == 3
    assert [c for c, _ in got] == [0x201, 0x202, 0x203]


def _heartbeat_cycles(cfg, cycle_s: float, cycles: int) -> list[int]:
    """The cycles in which ArmIO sends the master heartbeat (0x700 + 127 = 0x77F, 05)."""
    out = []
    with buses(2) as (mbus, dev):
        io = ArmIO(mbus, cfg)
        for _ in range(cycles):
            io.sync()
            io.heartbeat_if_due(cycle_s)
            for cob, data in _frames(dev):
                if cob == 0x77F:
                    assert data == b"\x05"
                    out.append(io.cycle)
    return out


@pytest.mark.parametrize(
    "period_ms, cycle_s, cycles, beats",
    [
        (100, 1e-3, 250, [50, 150, 250]),  # every 100 cycles, at phase 50
        (7, 1e-3, 20, [3, 10, 17]),  # every 7 cycles, at phase 7 // 2 = 3
        (100, 2e-3, 120, [25, 75]),  # 2 ms cycles: every 50, at phase 25
        (1, 1e-3, 3, [1, 2, 3]),  # a period of one cycle: every cycle
        (1, 2e-3, 3, [1, 2, 3]),  # a period shorter than a cycle: still every cycle
    ],
)
def test_the_master_heartbeat_is_sent_every_period_half_a_period_off_the_cycle_count(
    cfg, period_ms, cycle_s, cycles, beats
):
    c = dataclasses.replace(cfg, heartbeat_period_ms=period_ms)
    assert _heartbeat_cycles(c, cycle_s, cycles) == beats


# --- drivers/bus_config -------------------------------------------------------------------


def test_a_repeated_node_id_is_refused_naming_every_id():
    cfg = load_bus()
    with pytest.raises(ConfigError) as ei:
        dataclasses.replace(
            cfg, drives=(cfg.drives[0], dataclasses.replace(cfg.drives[1], node_id=1), cfg.drives[2])
        )
    e = ei.value
    assert (e.path, e.value) == ("drives", [1, 1, 3, 10, 127])
    assert str(e) == (
        "drives = [1, 1, 3, 10, 127] repeats a node id; "
        "accepted: distinct node ids for drives, load cell and master"
    )


@pytest.mark.parametrize(
    "change, message",
    [
        (
            {"sync_cob_id": 0x200},  # the shared RPDO's COB-ID
            "shared_rpdo_cob_id = '0x200' collides; accepted: a COB-ID not already used by sync_cob_id",
        ),
        (
            {"rpdo_layout": "per_drive", "sync_cob_id": 0x202},  # 0x200 + node 2
            "RPDO 0x202 = '0x202' collides; accepted: a COB-ID not already used by sync_cob_id",
        ),
        (
            {"shared_rpdo_cob_id": 0x77F},  # 0x700 + master node 127
            "master heartbeat = '0x77f' collides; accepted: a COB-ID not already used by shared_rpdo_cob_id",
        ),
        (
            {"sync_cob_id": 0x181},  # 0x180 + node 1
            "TPDO1 of node 1 = '0x181' collides; accepted: a COB-ID not already used by sync_cob_id",
        ),
        (
            {"shared_rpdo_cob_id": 0x58A},  # 0x580 + node 10
            "SDO tx of node 10 = '0x58a' collides; accepted: a COB-ID not already used by shared_rpdo_cob_id",
        ),
        (
            {"sync_cob_id": 0x603},  # 0x600 + node 3
            "SDO rx of node 3 = '0x603' collides; accepted: a COB-ID not already used by sync_cob_id",
        ),
        (
            {"shared_rpdo_cob_id": 0x702},  # 0x700 + node 2
            "heartbeat of node 2 = '0x702' collides; "
            "accepted: a COB-ID not already used by shared_rpdo_cob_id",
        ),
        (
            {"sync_cob_id": 0x08A},  # 0x080 + node 10
            "EMCY of node 10 = '0x8a' collides; accepted: a COB-ID not already used by sync_cob_id",
        ),
    ],
)
def test_a_cob_id_used_twice_is_refused_naming_both_users(change, message):
    with pytest.raises(ConfigError) as ei:
        dataclasses.replace(load_bus(), **change)
    assert str(ei.value) == message


def test_per_drive_rpdos_sit_at_0x200_plus_n_and_leave_the_shared_cob_id_unused():
    cfg = dataclasses.replace(load_bus(), rpdo_layout="per_drive", shared_rpdo_cob_id=0x201)  # unused
    assert cfg.rpdo_cob_ids() == (0x201, 0x202, 0x203)
    assert load_bus().rpdo_cob_ids() == (0x200, 0x200, 0x200)


def test_the_joint_scaling_of_the_shipped_drives():
    """bus.yaml: 8000 counts per motor turn, gear 100: 8000 × 100 / 2π counts per rad; one
    per mille of 144 mN m at the motor is 0.144 × 100 / 1000 N m at the joint; the clamps
    1440 ‰ are 20.736 N m (q1, q2) and 12.672 N m (q3), as bus.yaml's comments say."""
    d1, _, d3 = load_bus().drives
    assert d1.counts_per_rad == pytest.approx(800000 / (2 * math.pi), rel=1e-15)
    assert d1.joint_torque_per_permille == pytest.approx(0.0144, rel=1e-15)
    assert d3.joint_torque_per_permille == pytest.approx(0.0088, rel=1e-15)
    assert d1.max_joint_torque == pytest.approx(20.736, rel=1e-15)
    assert d3.max_joint_torque == pytest.approx(12.672, rel=1e-15)
    assert (d1.tpdo_cob_id, d3.tpdo_cob_id, load_bus().load_cell.tpdo_cob_id) == (0x181, 0x183, 0x18A)


def test_load_bus_reads_the_given_file(tmp_path):
    text = (default_config_dir() / "bus.yaml").read_text()
    p = tmp_path / "bus.yaml"
    p.write_text(text.replace("channel: hpfc ", "channel: other"))
    shutil.copytree(default_config_dir() / "eds", tmp_path / "eds")  # bus.yaml names its EDS files
    assert load_bus(p).channel == "other"
    assert load_bus(str(p)).channel == "other"
    assert load_bus(p).eds_for(1) == tmp_path / "eds" / "hds_servo_144.eds"  # relative to the file
    assert load_bus().channel == "hpfc"


def test_every_node_s_sdo_client_waits_the_master_s_sdo_timeout(cfg):
    """Bounded waits: each SDO request of bring-up and shutdown gives up after the master's
    ``sdo_timeout`` (default 0.3 s); a node that never answers cannot hang the master."""
    with buses(1) as (mbus,):
        for master, timeout in ((Master(mbus, cfg, sdo_timeout=0.25), 0.25), (Master(mbus, cfg), 0.3)):
            assert sorted(master.ports) == [1, 2, 3, 10]
            for n, port in master.ports.items():
                assert port.node_id == n and port.node.id == n
                assert timeout == port.node.sdo.RESPONSE_TIMEOUT
                assert port.last_state is None


def test_after_the_master_s_context_the_bus_has_one_reader_again(cfg):
    """The notifier has stopped when ``with master`` ends: a frame sent afterwards reaches
    the caller (the cyclic path), not the stopped notifier."""
    with buses(2) as (mbus, dev):
        master = Master(mbus, cfg)
        assert not master.listening
        with master:
            assert master.listening
        assert not master.listening
        _send(dev, 0x123, b"\x01")
        msg = mbus.recv(1.0)
    assert msg is not None and (msg.arbitration_id, bytes(msg.data)) == (0x123, b"\x01")


def test_bring_up_resets_the_drives_in_a_restart_fault_and_says_so_in_its_last_line(robot, cfg, caplog):
    with (
        pre_operational(robot, cfg) as (master, emu, _),
        caplog.at_level(logging.INFO, "drivers.bring_up"),
    ):
        _in_fault(emu.drives[0], 0x8250)
        _in_fault(emu.drives[2], 0x8130)
        with emu.serving(), master:
            report = master.bring_up()
    assert report.fault_resets == {1: 0x8250, 3: 0x8130}
    assert [d.sm.state for d in emu.drives] == [State.OPERATION_ENABLED] * 3
    assert caplog.messages[-1] == (
        "bring-up done: 3 drives in operation enabled (2 reset from a restart fault: [1, 3]), "
        "load cell started"
    )


ALL_TPDOS = (
    (0x181, TPDO_D1),
    (0x182, bytes.fromhex("3702c0e0ffff0a00")),
    (0x183, bytes(8)),
    (0x18A, bytes.fromhex("e0b1ffff1100")),
)


def test_read_with_a_timeout_waits_for_tpdos_that_arrive_later_and_stops_once_all_four_are_in(cfg):
    """The drives answer the SYNC a little later (here: from another thread after 20 ms);
    ``read(timeout)`` waits for them and returns once the fourth TPDO is in (it does not
    wait out the 5 s). A frame sent after that is taken by the next cycle's read."""
    with buses(2) as (mbus, dev):
        io = ArmIO(mbus, cfg)
        io.sync()

        def answer() -> None:
            for cob, data in ALL_TPDOS:
                _send(dev, cob, data)

        t = threading.Timer(0.02, answer)
        t.start()
        try:
            r = io.read(timeout=5.0)
        finally:
            t.join()
        assert r.complete and r.age == (0, 0, 0, 0)
        assert r.statusword == (0x0237, 0x0237, 0x0000) and r.cell_counter == 0x11
        _send(dev, 0x702, b"\x05")  # arrives between the cycles: taken by the next read
        io.sync()
        r2 = io.read(0.0)
    assert io.counters.heartbeats == 1 and r2.fresh == (False, False, False, False)
    assert r2.age == (1, 1, 1, 1) and r2.cycle == 2


def test_read_without_a_timeout_takes_only_what_is_waiting(cfg):
    with buses(2) as (mbus, dev):
        io = ArmIO(mbus, cfg)
        io.sync()
        _send(dev, 0x181, TPDO_D1)
        first = io.read(0.0)
        second = io.read(0.0)
    assert first.fresh == (True, False, False, False)
    assert second.fresh == (False, False, False, False)
    assert (first.age[0], second.age[0]) == (0, 1)
    assert second.statusword[0] == 0x0237  # the last value is kept


class _RecvSpy:
    """The master's bus, recording the timeout of every ``recv``; with ``limit`` it fails
    a ``recv`` that could block longer than that (None: forever)."""

    def __init__(self, bus: can.BusABC, limit: float):
        self._bus, self.limit, self.timeouts = bus, limit, []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.timeouts.append(timeout)
        if timeout is None or not 0.0 <= timeout <= self.limit:
            raise AssertionError(f"recv({timeout}) may block beyond {self.limit} s")
        return self._bus.recv(timeout)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout)


def test_read_0_and_read_by_default_never_block_on_the_bus(cfg):
    """read(0.0), and read() whose default timeout is 0: "only what is already waiting" —
    every recv it makes is non-blocking, with frames waiting and without."""
    with buses(2) as (mbus, dev):
        spy = _RecvSpy(mbus, limit=0.0)
        io = ArmIO(spy, cfg)  # type: ignore[arg-type]
        io.sync()
        _send(dev, 0x181, TPDO_D1)
        _send(dev, 0x702, b"\x05")
        r = io.read(0.0)
        empty = io.read()  # the default timeout is 0
    assert r.fresh == (True, False, False, False) and io.counters.heartbeats == 1
    assert empty.fresh == (False, False, False, False)
    assert spy.timeouts and set(spy.timeouts) == {0.0}


def test_read_with_a_timeout_never_waits_longer_than_it(cfg):
    with buses(2) as (mbus, dev):
        spy = _RecvSpy(mbus, limit=0.05)
        io = ArmIO(spy, cfg)  # type: ignore[arg-type]
        io.sync()
        _send(dev, 0x181, TPDO_D1)
        r = io.read(0.05)  # three TPDOs never come: it gives up after 0.05 s
    assert r.fresh == (True, False, False, False)
    assert all(0.0 <= t <= 0.05 for t in spy.timeouts) and max(spy.timeouts) > 0.0


@pytest.mark.parametrize(
    "tau, sent",
    [
        ((math.nan, 0.0144, math.inf), (0, 1, 0)),  # non-finite: 0 for that joint only
        ((-math.inf, math.nan, 0.0088), (0, 0, 1)),
        ((0.02016, -0.02304, 0.0), (1, -2, 0)),  # 1.4 ‰ and −1.6 ‰: rounded to the nearest
    ],
)
def test_a_non_finite_torque_is_sent_as_0_for_its_joint_and_the_others_rounded(cfg, tau, sent):
    """One ‰ is 0.0144 N m on q1, q2 and 0.0088 N m on q3 (bus.yaml)."""
    with buses(2) as (mbus, dev):
        io = ArmIO(mbus, cfg)
        assert io.write(tau) == sent
        msg = dev.recv(1.0)
    assert msg is not None and msg.arbitration_id == 0x200
    assert struct.unpack("<hhh", msg.data) == sent


def test_before_any_tpdo_the_reading_is_all_zero_and_nothing_fresh(cfg):
    """A fresh ArmIO with nothing on the bus: zero angles, torques, force and words, no
    EMCY, nothing fresh. No value from anywhere but a TPDO reaches the controller."""
    with buses(1) as (mbus,):
        io = ArmIO(mbus, cfg)
        io.sync()
        r = io.read(0.0)
    assert (r.q, r.torque_actual, r.force) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    assert (r.statusword, r.cell_counter, r.cell_status, r.emcy) == ((0, 0, 0), 0, 0, ())
    assert r.fresh == (False, False, False, False) and not r.complete and r.cycle == 1
    # never received: older than any missing_cycles service.yaml accepts (<= 1000)
    assert min(r.age) > 10_000


def test_each_node_s_age_counts_its_own_cycles_since_its_last_tpdo(cfg):
    """All four TPDOs in cycle 1; in cycle 2 only drive 3's; in cycle 3 only the load cell's."""
    with buses(2) as (mbus, dev):
        io = ArmIO(mbus, cfg)
        io.sync()
        for cob, data in ALL_TPDOS:
            _send(dev, cob, data)
        assert io.read(0.0).age == (0, 0, 0, 0)
        io.sync()
        _send(dev, 0x183, bytes(8))
        assert io.read(0.0).age == (1, 1, 0, 1)
        io.sync()
        _send(dev, 0x18A, bytes(6))
        r = io.read(0.0)
    assert r.age == (2, 2, 1, 0) and r.fresh == (False, False, False, True)
