"""Independent oracles: expected values that do not come from the code under test.

Every expected value here is a literal taken from a standard (CiA 301 predefined
connection set and EMCY codes, CiA 402 statusword/controlword tables and object
dictionary, CAN 2.0 frame format), from the paper (eq. 29, T_s = 1 ms, the 0.05 s force
low-pass, τ_limit) or from a computation done by hand or by an implementation written
here, independently of the project's (CAN CRC by polynomial long division, bit stuffing
on a bit string). Each test's docstring names the one-line bug it catches.
"""

from __future__ import annotations

import dataclasses
import math
import struct

import can
import pytest
from bus_helpers import bring_up, buses, emulator, supervised_lockstep

from drivers import bus_config, cia402
from drivers.arm_io import ArmIO
from drivers.bring_up import RESTART_FAULT_CODES, error_code_name
from drivers.bus_config import load_bus
from drivers.bus_load import bus_load, crc15, frame_bits, worst_case_frame_bits
from drivers.pdo import layouts_for
from hpfc_hil.control import Measurement, References, RefMode, make_controller
from hpfc_hil.control.force_law import ForceLowPass
from hpfc_hil.control.pfc import coincidence_points, design_pfc, forced_response
from hpfc_hil.loop.supervisor import Mode, Request
from hpfc_hil.paper import q0_reference
from sim_bus import devices
from sim_bus.devices import EmulatedDrive
from sim_bus.ds402_device import Ds402Device
from sim_bus.emulator import NMT_BOOT, NMT_OPERATIONAL, NMT_PREOP, NMT_STOPPED
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant

# --- literals from the standards -----------------------------------------------------------

#: CiA 301 predefined connection set: function code bases of the 11-bit COB-ID
CIA301_SYNC = 0x080
CIA301_EMCY = 0x080  #: + node id (0x081-0x0FF)
CIA301_TPDO1 = 0x180
CIA301_RPDO1 = 0x200
CIA301_SDO_SERVER_TX = 0x580  #: server → client (responses)
CIA301_SDO_SERVER_RX = 0x600  #: client → server (requests)
CIA301_HEARTBEAT = 0x700
CIA301_NMT = 0x000

#: CiA 301 EMCY error codes
EMCY_HEARTBEAT_LIFE_GUARD = 0x8130
EMCY_RPDO_TIMEOUT = 0x8250
EMCY_DEVICE_HARDWARE = 0x5000
EMCY_ERROR_RESET = 0x0000  #: "error reset or no error"

#: CiA 301 data type codes (the index of the type's definition object)
INTEGER8, INTEGER16, INTEGER32, UNSIGNED8, UNSIGNED16, UNSIGNED32 = 0x2, 0x3, 0x4, 0x5, 0x6, 0x7

#: CiA 402 objects: (index, data type)
CIA402_OBJECTS = {
    "controlword": (0x6040, UNSIGNED16),
    "statusword": (0x6041, UNSIGNED16),
    "modes of operation": (0x6060, INTEGER8),
    "modes of operation display": (0x6061, INTEGER8),
    "position actual value": (0x6064, INTEGER32),
    "target torque": (0x6071, INTEGER16),
    "max torque": (0x6072, UNSIGNED16),
    "motor rated torque": (0x6076, UNSIGNED32),
    "torque actual value": (0x6077, INTEGER16),
    "error code": (0x603F, UNSIGNED16),
}
CIA402_MODE_CST = 10  #: cyclic synchronous torque

#: CiA 402 statusword, bits 7..0 as printed in the standard's table (x: don't care)
STATUSWORD_PATTERNS = {
    cia402.State.NOT_READY_TO_SWITCH_ON: "x0xx0000",
    cia402.State.SWITCH_ON_DISABLED: "x1xx0000",
    cia402.State.READY_TO_SWITCH_ON: "x01x0001",
    cia402.State.SWITCHED_ON: "x01x0011",
    cia402.State.OPERATION_ENABLED: "x01x0111",
    cia402.State.QUICK_STOP_ACTIVE: "x00x0111",
    cia402.State.FAULT_REACTION_ACTIVE: "x0xx1111",
    cia402.State.FAULT: "x0xx1000",
}


def _matches(pattern: str, sw: int) -> bool:
    bits = f"{sw & 0xFF:08b}"
    return all(p in ("x", b) for p, b in zip(pattern, bits, strict=True))


def _cfg():
    return load_bus()


def _plant(robot):
    return RigidArmPlant(robot, PlantOptions(wall_x=None))


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    msg = bus.recv(0.0)
    while msg is not None:
        out.append(msg)
        msg = bus.recv(0.0)
    return out


@pytest.fixture(scope="module")
def sniffed_bring_up(robot):
    """One in-process bring-up with a third bus that records every frame; the emulator
    (devices brought up) and the frames, for read-only checks."""
    cfg = _cfg()
    with buses(3) as (mbus, ebus, sniffer):
        emu = emulator(ebus, cfg, _plant(robot))
        bring_up(mbus, emu, cfg)
        yield emu, _drain(sniffer)


# --- CiA 301: COB-IDs ---------------------------------------------------------------------


def test_the_function_code_bases_are_those_of_the_cia_301_predefined_connection_set():
    """Catches a swapped or mistyped base (e.g. SDO tx/rx exchanged, EMCY at 0x100)."""
    assert bus_config.TPDO1_BASE == CIA301_TPDO1
    assert bus_config.RPDO1_BASE == CIA301_RPDO1
    assert bus_config.SDO_TX_BASE == CIA301_SDO_SERVER_TX
    assert bus_config.SDO_RX_BASE == CIA301_SDO_SERVER_RX
    assert bus_config.HEARTBEAT_BASE == CIA301_HEARTBEAT
    assert bus_config.EMCY_BASE == CIA301_EMCY


def test_the_configured_pdos_sit_at_the_cia_301_cob_ids_of_their_nodes():
    """Drives 1-3 TPDO1 at 0x181-0x183, the load cell (node 10) at 0x18A, the shared RPDO
    at 0x200, per-drive RPDOs at 0x201-0x203, SYNC at 0x080. Catches an offset bug in
    the layout builder (e.g. node id added twice, or 0x180 used for RPDOs)."""
    cfg = _cfg()
    lay = layouts_for(cfg)
    assert cfg.sync_cob_id == CIA301_SYNC
    assert [p.cob_id for p in lay.drive_tpdo] == [0x181, 0x182, 0x183]
    assert [d.tpdo_cob_id for d in cfg.drives] == [0x181, 0x182, 0x183]
    assert lay.load_cell_tpdo.cob_id == cfg.load_cell.tpdo_cob_id == 0x18A
    assert [p.cob_id for p in lay.drive_rpdo] == [0x200] * 3
    assert lay.shared_frame is not None and lay.shared_frame.cob_id == 0x200
    per = layouts_for(dataclasses.replace(cfg, rpdo_layout="per_drive"))
    assert [p.cob_id for p in per.drive_rpdo] == [0x201, 0x202, 0x203]


def test_the_emulated_devices_serve_sdo_at_0x600_and_answer_at_0x580_plus_node_id():
    """Catches an SDO server built with the COB-IDs exchanged (the master would never get
    an answer from a real-looking bus trace)."""
    cfg = _cfg()
    for dcfg, node in zip(cfg.drives, (1, 2, 3), strict=True):
        sdo = EmulatedDrive(dcfg, serial=1).store.sdo
        assert (sdo.rx_cobid, sdo.tx_cobid) == (0x600 + node, 0x580 + node)


def test_bring_up_frames_use_the_nmt_sdo_and_heartbeat_cob_ids_of_cia_301(sniffed_bring_up):
    """Boot-up heartbeats 0x700 + id with state 0x00, NMT (COB-ID 0) "enter
    pre-operational" (0x80) then "start" (0x01) to all nodes, SDO requests on 0x600 + id
    and responses on 0x580 + id. Catches a wrong NMT command specifier or COB-ID."""
    _, frames = sniffed_bring_up
    nodes = {1, 2, 3, 10}
    boot = [(m.arbitration_id, bytes(m.data)) for m in frames if m.arbitration_id & 0x780 == 0x700]
    assert boot[:4] == [(0x700 + n, b"\x00") for n in (1, 2, 3, 10)]
    nmt = [bytes(m.data) for m in frames if m.arbitration_id == CIA301_NMT]
    assert nmt == [b"\x80\x00", b"\x01\x00"]
    ids = {m.arbitration_id for m in frames}
    assert {i for i in ids if 0x600 < i < 0x680} == {0x600 + n for n in nodes}
    assert {i for i in ids if 0x580 < i < 0x600} == {0x580 + n for n in nodes}


def test_nmt_states_in_heartbeats_are_the_cia_301_codes():
    """Boot-up 0x00, stopped 0x04, operational 0x05, pre-operational 0x7F. Catches a
    pre-operational coded as 0x7E or operational as 0x01 (the NMT command, not the state)."""
    assert (NMT_BOOT, NMT_STOPPED, NMT_OPERATIONAL, NMT_PREOP) == (0x00, 0x04, 0x05, 0x7F)


# --- CiA 301: EMCY ---------------------------------------------------------------------------


def test_emcy_codes_are_the_cia_301_ones():
    """Catches a mistyped code (0x8120 'error passive' for 0x8130, 0x8220 'PDO length
    exceeded' for 0x8250) — the master's restart logic keys on them."""
    assert devices.EMCY_HEARTBEAT == EMCY_HEARTBEAT_LIFE_GUARD
    assert devices.EMCY_RPDO_TIMEOUT == EMCY_RPDO_TIMEOUT
    assert devices.EMCY_INJECTED == EMCY_DEVICE_HARDWARE
    assert frozenset({EMCY_HEARTBEAT_LIFE_GUARD, EMCY_RPDO_TIMEOUT}) == RESTART_FAULT_CODES
    assert error_code_name(0x8130) == "heartbeat / life guard error"
    assert error_code_name(0x8250) == "RPDO timeout"
    assert error_code_name(0x5000) == "device hardware"
    assert error_code_name(0x8110) == "CAN overrun (objects lost)"
    assert error_code_name(0x0000) == "no error"


def test_an_rpdo_timeout_emcy_is_the_cia_301_frame_0x080_plus_node_with_the_code_lsb_first(robot):
    """EMCY frame: COB-ID 0x080 + node, 8 bytes: error code (UNSIGNED16, little endian),
    error register (0x01: generic error), 5 bytes manufacturer specific. Catches a
    big-endian code (82 50 …), a missing error register or a short frame."""
    cfg = _cfg()
    with buses(3) as (mbus, ebus, sniffer):
        emu = emulator(ebus, cfg, _plant(robot))
        bring_up(mbus, emu, cfg)
        io = ArmIO(mbus, cfg)
        _drain(sniffer)
        for k in range(1, 21):
            io.sync()
            emu.service()
            io.read()
            if k <= 2:
                io.write((0.0, 0.0, 0.0))
            io.heartbeat()
        emcy = [
            (m.arbitration_id, bytes(m.data)) for m in _drain(sniffer) if 0x080 < m.arbitration_id < 0x100
        ]
    frame = bytes.fromhex("5082010000000000")
    assert emcy == [(0x081, frame), (0x082, frame), (0x083, frame)]


def test_the_master_decodes_an_emcy_frame_code_lsb_first_and_the_error_register():
    """Raw EMCY 0x083 = 30 81 11 00 00 00 00 00 → node 3, code 0x8130, register 0x11.
    Catches a '>H' decode (0x3081) or the node taken from the wrong COB-ID base."""
    cfg = _cfg()
    with buses(2) as (mbus, dev):
        io = ArmIO(mbus, cfg)
        io.sync()
        dev.send(
            can.Message(arbitration_id=0x083, data=bytes.fromhex("3081110000000000"), is_extended_id=False)
        )
        r = io.read(0.05)
    assert [(e.node_id, e.code, e.register) for e in r.emcy] == [(3, 0x8130, 0x11)]


def test_an_emcy_error_reset_0x0000_from_an_enabled_drive_does_not_fault_the_loop(robot, ctrl_cfg):
    """CiA 301: EMCY error code 0x0000 means 'error reset or no error' — the end of an
    error, not a fault. The loop used to fault on it with 'drive 1 in fault' (every EMCY
    counted as a drive fault in hpfc_hil/loop/control_loop.py); found by this test, fixed."""
    with buses(3) as (mbus, ebus, dev):
        loop, sup, _ = supervised_lockstep(robot, ctrl_cfg, mbus, ebus)
        loop.run(5)
        assert sup.submit(Request("position")).ok
        loop.run(5)
        assert sup.mode == Mode.POSITION
        dev.send(can.Message(arbitration_id=0x081, data=bytes(8), is_extended_id=False))
        loop.run(1)
        assert [e.code for e in loop.last_reading.emcy] == [EMCY_ERROR_RESET]  # it did arrive
        assert sup.mode == Mode.POSITION, sup.fault_reason


# --- CiA 402: objects, controlword, statusword ----------------------------------------------


def test_cia_402_object_indices_and_the_cst_mode_number():
    """Catches a mistyped index (0x6073 max current for 0x6072, 0x6074 for 0x6077) or CST
    coded as 8 (cyclic synchronous position)."""
    assert cia402.CONTROLWORD == 0x6040 and cia402.STATUSWORD == 0x6041
    assert cia402.MODES_OF_OPERATION == 0x6060 and cia402.MODES_DISPLAY == 0x6061
    assert cia402.TARGET_TORQUE == 0x6071 and cia402.MAX_TORQUE == 0x6072
    assert cia402.RATED_TORQUE == 0x6076 and cia402.TORQUE_ACTUAL == 0x6077
    assert cia402.POSITION_ACTUAL == 0x6064 and cia402.ERROR_CODE == 0x603F
    assert cia402.MODE_CST == CIA402_MODE_CST
    assert (cia402.DEVICE_TYPE, cia402.IDENTITY) == (0x1000, 0x1018)
    assert (cia402.CONSUMER_HEARTBEAT, cia402.PRODUCER_HEARTBEAT) == (0x1016, 0x1017)


@pytest.mark.parametrize("name", list(CIA402_OBJECTS))
def test_each_cia_402_object_of_the_emulated_drive_has_its_standard_data_type(name):
    """Catches e.g. 0x6071 declared UNSIGNED16 (negative torques would wrap) or 0x6064
    as INTEGER16 (the position would overflow at 4 motor turns)."""
    index, dtype = CIA402_OBJECTS[name]
    store = EmulatedDrive(_cfg().drives[0], serial=1).store
    assert store.data_type(index, 0) == dtype


def test_the_device_type_objects_say_cia_402_servo_drive_and_cia_404():
    """0x1000: bits 0-15 the profile number (402 = 0x0192, 404 = 0x0194), bits 16-23 the
    CiA 402 device kind (0x02 servo drive). Catches 402 written as 0x402."""
    assert devices.DRIVE_DEVICE_TYPE & 0xFFFF == 402 and devices.DRIVE_DEVICE_TYPE >> 16 == 0x02
    assert devices.LOAD_CELL_DEVICE_TYPE & 0xFFFF == 404


def test_controlword_commands_are_the_cia_402_ones():
    """Catches e.g. enable operation coded 0x07 or fault reset 0x08."""
    assert cia402.CW_SHUTDOWN == 0x06
    assert cia402.CW_SWITCH_ON == 0x07
    assert cia402.CW_ENABLE_OPERATION == 0x0F
    assert cia402.CW_DISABLE_VOLTAGE == 0x00
    assert cia402.CW_QUICK_STOP == 0x02
    assert cia402.CW_FAULT_RESET == 0x80


@pytest.mark.parametrize("state", list(STATUSWORD_PATTERNS))
def test_each_state_reports_the_statusword_bits_of_the_cia_402_table(state):
    """STATE_BITS (what the emulated drive reports) matches the table's pattern with every
    don't-care bit 0. Catches e.g. quick stop active reported as 0x27 (bit 5 set)."""
    bits = cia402.STATE_BITS[state]
    assert _matches(STATUSWORD_PATTERNS[state], bits)
    assert (
        bits
        == {
            cia402.State.NOT_READY_TO_SWITCH_ON: 0x00,
            cia402.State.SWITCH_ON_DISABLED: 0x40,
            cia402.State.READY_TO_SWITCH_ON: 0x21,
            cia402.State.SWITCHED_ON: 0x23,
            cia402.State.OPERATION_ENABLED: 0x27,
            cia402.State.QUICK_STOP_ACTIVE: 0x07,
            cia402.State.FAULT_REACTION_ACTIVE: 0x0F,
            cia402.State.FAULT: 0x08,
        }[state]
    )


@pytest.mark.parametrize("high", [0x00, 0x02, 0xFF])
def test_every_statusword_decodes_as_the_cia_402_table_says_and_undefined_ones_to_none(high):
    """All 256 low bytes (with three different high bytes, which are don't-care): the
    state whose table pattern matches, or None where no pattern matches (e.g. 0x01,
    0x41, 0x48). Catches a mask 0x4F used where the table needs 0x6F (quick stop active
    would read as operation enabled), a decoder that falls back to a state instead of
    None, or a wrong order of the checks."""
    for low in range(256):
        sw = high << 8 | low
        want = [s for s, p in STATUSWORD_PATTERNS.items() if _matches(p, sw)]
        assert len(want) <= 1  # the table's patterns are disjoint
        assert cia402.decode_statusword(sw) == (want[0] if want else None), hex(sw)


def test_some_undefined_statuswords_decode_to_none():
    """Explicit literals (bit 6 with a non-zero low nibble; fault with bit 6; bit 0 only)."""
    for sw in (0x0001, 0x0041, 0x0048, 0x004F, 0x0061, 0x0003, 0x0013):
        assert cia402.decode_statusword(sw) is None, hex(sw)


def test_the_emulated_drive_walks_to_operation_enabled_with_the_literal_controlwords():
    """0x06, 0x07, 0x0F (CiA 402 transitions 2, 3, 4), then quick stop 0x02 (11) and
    disable voltage 0x00 (12): the statusword's state bits (mask 0x6F) and remote (bit 9)
    after each are 0x0240, 0x0221, 0x0223, 0x0227, 0x0207, 0x0240. Catches a wrong
    command mask in the device or a state reported with the wrong bits."""
    dev = Ds402Device()
    seen = [dev.statusword & 0x026F]
    for cw in (0x06, 0x07, 0x0F, 0x02, 0x00):
        dev.on_controlword(cw)
        seen.append(dev.statusword & 0x026F)
    assert seen == [0x0240, 0x0221, 0x0223, 0x0227, 0x0207, 0x0240]


@pytest.mark.parametrize(
    "start, cw, end",
    [
        # don't-care bits set: the command is the same (CiA 402 command coding table)
        ((), 0x0E, cia402.State.READY_TO_SWITCH_ON),  # shutdown 0xxx x110 with bit 3
        ((0x06,), 0x77, cia402.State.SWITCHED_ON),  # switch on 0xxx 0111 with bits 4-6
        ((0x06, 0x07), 0x7F, cia402.State.OPERATION_ENABLED),  # enable operation 0xxx 1111
        ((0x06, 0x07, 0x0F), 0x0D, cia402.State.SWITCH_ON_DISABLED),  # disable voltage 0xxx xx0x
        ((0x06, 0x07, 0x0F), 0x0B, cia402.State.QUICK_STOP_ACTIVE),  # quick stop 0xxx x01x
        ((0x06, 0x07, 0x0F), 0x07, cia402.State.SWITCHED_ON),  # disable operation (5)
        ((0x06, 0x07, 0x0F), 0x06, cia402.State.READY_TO_SWITCH_ON),  # shutdown (8)
        ((0x06, 0x07, 0x0F, 0x02), 0x0F, cia402.State.OPERATION_ENABLED),  # (16)
        ((0x06,), 0x02, cia402.State.SWITCH_ON_DISABLED),  # quick stop from ready (7)
        ((0x06, 0x07), 0x02, cia402.State.SWITCH_ON_DISABLED),  # quick stop from switched on (10)
    ],
)
def test_controlwords_with_dont_care_bits_take_the_cia_402_transition(start, cw, end):
    """Catches a command decoder that compares the whole word (0x0E would not be a
    shutdown) or masks out a significant bit."""
    dev = Ds402Device()
    for c in start:
        dev.on_controlword(c)
    dev.on_controlword(cw)
    assert dev.state == end


def test_switch_on_and_enable_operation_from_ready_to_switch_on_takes_transitions_3_and_4():
    """CiA 402 command table: 'Switch on + enable operation', bits 0xxx 1111, transitions
    3 + 4, note: automatic transition to operation enabled after switched on. The project's
    master walks 0x06, 0x07, 0x0F one step at a time, so only a master that relies on the
    combined command sees the difference."""
    dev = Ds402Device()
    dev.on_controlword(0x06)
    dev.on_controlword(0x0F)
    assert dev.state == cia402.State.OPERATION_ENABLED


def test_a_fault_reset_is_a_rising_edge_of_bit_7_only():
    """Fault → switch on disabled on 0x00 then 0x80 (transition 15); 0x80 held does not
    reset a second fault. Catches a level-triggered reset."""
    dev = Ds402Device()
    dev.fault(EMCY_DEVICE_HARDWARE)
    dev.tick()
    assert dev.statusword & 0x4F == 0x08
    dev.on_controlword(0x00)
    dev.on_controlword(0x80)
    assert dev.state == cia402.State.SWITCH_ON_DISABLED and dev.fault_code == 0
    dev.fault(EMCY_DEVICE_HARDWARE)
    dev.tick()
    dev.on_controlword(0x80)  # bit 7 still high: no edge
    assert dev.state == cia402.State.FAULT


# --- PDO mapping and the values on the wire ------------------------------------------------


def test_pdo_mapping_entries_are_index_subindex_bit_length_as_cia_301_codes_them():
    """Mapping entry = index << 16 | subindex << 8 | length in bits. Drive TPDO1 0x6041
    (16), 0x6064 (32), 0x6077 (16); drive n's shared RPDO 0x6071 in slot n and dummy
    INTEGER16 (object 0x0003) in the others; load cell 0x2000 (32), 0x2001 (8), 0x2002 (8).
    Catches bytes where CiA 301 wants bits (0x60410002) or a dummy of the wrong type."""
    lay = layouts_for(_cfg())
    assert [o.entry for o in lay.drive_tpdo[0].objects] == [0x60410010, 0x60640020, 0x60770010]
    assert [[o.entry for o in p.objects] for p in lay.drive_rpdo] == [
        [0x60710010, 0x00030010, 0x00030010],
        [0x00030010, 0x60710010, 0x00030010],
        [0x00030010, 0x00030010, 0x60710010],
    ]
    assert [o.entry for o in lay.load_cell_tpdo.objects] == [0x20000020, 0x20010008, 0x20020008]
    assert [p.dlc for p in (lay.drive_tpdo[0], lay.drive_rpdo[0], lay.load_cell_tpdo)] == [8, 6, 6]


def test_after_bring_up_the_devices_hold_the_literal_cia_301_and_402_settings(sniffed_bring_up):
    """What the drives' object dictionaries contain once the master is done: RPDO1 at
    0x200 and TPDO1 at 0x180 + id (bit 31 clear: valid), the mapping entries above,
    transmission type 1 (synchronous, every SYNC), 0x1017 = 100 ms, 0x1016:1 =
    0x007F012C (consumer of node 127 in bits 16-23, 300 ms in bits 0-15), 0x6060 = 0x6061
    = 10 (CST), 0x6072 = 1440 ‰. Catches a consumer entry with node and time swapped,
    or the master forgetting to re-enable a PDO."""
    emu, _ = sniffed_bring_up
    for node, drive in zip((1, 2, 3), emu.drives, strict=True):
        s = drive.store
        assert s[0x1400, 1] == 0x200 and s[0x1800, 1] == 0x180 + node
        assert s[0x1400, 2] == 1 and s[0x1800, 2] == 1
        assert [s[0x1A00, i] for i in range(4)] == [3, 0x60410010, 0x60640020, 0x60770010]
        slots = [0x00030010] * 3
        slots[node - 1] = 0x60710010
        assert [s[0x1600, i] for i in range(4)] == [3, *slots]
        assert s[0x1017, 0] == 100 and s[0x1016, 1] == 0x007F012C
        assert s[0x6060, 0] == s[0x6061, 0] == CIA402_MODE_CST and s[0x6072, 0] == 1440
    cell = emu.load_cell.store
    assert cell[0x1800, 1] == 0x18A
    assert [cell[0x1A00, i] for i in range(4)] == [3, 0x20000020, 0x20010008, 0x20020008]


def test_the_master_sends_sync_heartbeat_and_rpdo_as_literal_frames():
    """SYNC: 0x080, no data. Master heartbeat: 0x77F (0x700 + 127), one byte 0x05
    (operational). RPDO 0x200 for (0.0144, −0.0288, 0.0264) N m = (1, −2, 3) ‰ (one ‰ is
    0.144 N m × 100 / 1000 on q1, q2 and 0.088 × 100 / 1000 on q3): 01 00 FE FF 03 00.
    Catches a big-endian RPDO, a scaling by the wrong drive's rated torque, or a heartbeat
    reporting pre-operational."""
    cfg = _cfg()
    with buses(2) as (mbus, dev):
        io = ArmIO(mbus, cfg)
        io.sync()
        io.heartbeat()
        assert io.write((0.0144, -0.0288, 0.0264)) == (1, -2, 3)
        got = [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in _drain(dev)]
    assert got == [
        (0x080, b"", False),
        (0x77F, b"\x05", False),
        (0x200, bytes.fromhex("0100feff0300"), False),
    ]


def test_the_master_decodes_literal_tpdo_frames_into_si_units():
    """Drive 1 TPDO 0x181 = 37 02 | 40 1F 00 00 | F6 FF: statusword 0x0237, 8000 counts =
    one motor turn = 2π/100 rad at the joint (gear 100), −10 ‰ = −0.144 N m. Load cell
    0x18A = E0 B1 FF FF | 11 | 00: −20000 counts × 1e-4 N = −2 N, counter 0x11. Catches a
    '>' byte order, an unsigned position, or counts per rad without the gear ratio."""
    cfg = _cfg()
    with buses(2) as (mbus, dev):
        io = ArmIO(mbus, cfg)
        io.sync()
        for cob, data in (
            (0x181, "3702401f0000f6ff"),
            (0x182, "3702c0e0ffff0a00"),
            (0x183, "3702000000000000"),
            (0x18A, "e0b1ffff1100"),
        ):
            dev.send(can.Message(arbitration_id=cob, data=bytes.fromhex(data), is_extended_id=False))
        r = io.read(0.5)
    assert r.complete
    assert r.statusword == (0x0237, 0x0237, 0x0237)
    assert r.q[0] == pytest.approx(2 * math.pi / 100, rel=1e-12)
    assert r.q[1] == pytest.approx(-2 * math.pi / 100, rel=1e-12)
    assert r.q[2] == 0.0
    assert r.torque_actual[0] == pytest.approx(-0.144, rel=1e-12)
    assert r.torque_actual[1] == pytest.approx(0.144, rel=1e-12)
    assert r.force == pytest.approx(-2.0, rel=1e-12)
    assert (r.cell_counter, r.cell_status) == (0x11, 0x00)


# --- CAN 2.0: CRC and bit stuffing, computed here ------------------------------------------

#: x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1 (CAN 2.0 part A, §3.1.1 "CRC field")
CAN_CRC_GENERATOR = (1 << 15) | 0x4599


def _crc15_by_division(bits: str) -> int:
    """Remainder of M(x)·x^15 divided by the generator: polynomial long division on an
    integer (not the shift register of drivers/bus_load.py). The initial value is 0, so
    leading zeros of M do not matter."""
    m = int(bits, 2) << 15 if bits else 0
    for i in range(m.bit_length() - 1, 14, -1):
        if (m >> i) & 1:
            m ^= CAN_CRC_GENERATOR << (i - 15)
    return m


def _base_frame_to_crc(can_id: int, data: bytes) -> str:
    """SOF, 11-bit identifier, RTR, IDE, r0 (all dominant 0), DLC, data: the bits the CRC
    covers, as a string."""
    return "0" + f"{can_id:011b}" + "000" + f"{len(data):04b}" + "".join(f"{b:08b}" for b in data)


def _stuff(bits: str) -> str:
    """CAN 2.0 bit stuffing: after five equal bits the transmitter inserts one of the
    opposite value, which counts as the first bit of the next run."""
    out, run, last = [], 0, ""
    for b in bits:
        out.append(b)
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            last = "1" if b == "0" else "0"
            out.append(last)
            run = 1
    return "".join(out)


def _wire_bits(can_id: int, data: bytes) -> int:
    head = _base_frame_to_crc(can_id, data)
    stuffed = _stuff(head + f"{_crc15_by_division(head):015b}")  # SOF..CRC stuffed
    assert "000000" not in stuffed and "111111" not in stuffed
    return len(stuffed) + 1 + 2 + 7 + 3  # CRC delimiter, ACK slot + delimiter, EOF, IFS: not stuffed


#: frames of one cycle with known content, and their hand-checked bit counts
KNOWN_FRAMES = [
    ("SYNC", 0x080, b"", 51),
    ("TPDO1 drive 1", 0x181, struct.pack("<Hih", 0x0237, 12345, -10), 121),
    ("TPDO1 load cell", 0x18A, struct.pack("<iBB", 20000, 0x11, 0), 103),
    ("shared RPDO", 0x200, struct.pack("<hhh", 1440, -1440, 700), 102),
]

#: the SYNC frame stuffed by hand: SOF 0, id 000 1000 0000, RTR/IDE/r0 000, DLC 0000,
#: CRC 001 1100 0000 0101 (0x1C05) — 34 bits: 0000 1, then 16 zeros (id, RTR/IDE/r0,
#: DLC, CRC's first two), 111, 0000000, 101. Stuff bits (the lone 1s below) after each
#: run of five zeros: three in the 16 zeros, one in the CRC's seven zeros.
SYNC_STUFFED = "".join(("00001", "00000", "1", "00000", "1", "00000", "1", "0111", "00000", "1", "00101"))


def test_the_crc_of_the_catalogue_check_string_by_long_division_is_0x059e():
    """Validates the test's own CRC: CRC-15/CAN of ASCII '123456789' is 0x059E."""
    assert _crc15_by_division("".join(f"{b:08b}" for b in b"123456789")) == 0x059E


@pytest.mark.parametrize("name, can_id, data, _n", KNOWN_FRAMES, ids=[f[0] for f in KNOWN_FRAMES])
def test_the_project_crc15_equals_polynomial_long_division(name, can_id, data, _n):
    """Catches a wrong polynomial or a reflected (LSB-first) register."""
    head = _base_frame_to_crc(can_id, data)
    assert crc15(int(c) for c in head) == _crc15_by_division(head)


def test_the_sync_frame_stuffs_to_the_hand_stuffed_bit_string():
    """The reference stuffing reproduces the frame stuffed by hand (4 stuff bits)."""
    head = _base_frame_to_crc(0x080, b"")
    assert _crc15_by_division(head) == 0x1C05
    assert _stuff(head + f"{0x1C05:015b}") == SYNC_STUFFED
    assert len(SYNC_STUFFED) == 34 + 4


@pytest.mark.parametrize("name, can_id, data, n_bits", KNOWN_FRAMES, ids=[f[0] for f in KNOWN_FRAMES])
def test_bit_stuffed_frame_length_equals_the_reference_stuffing(name, can_id, data, n_bits):
    """frame_bits against stuffing done here. The SYNC and load-cell frames need a stuff
    bit inside the CRC (CRC left out of stuffing: 49 and 102 bits); the drive TPDO needs
    the stuff bit to start the next run (a stuff bit not counted: 120 bits); every frame
    ends in 13 unstuffed bits (tail stuffed or IFS left out: ±2-3 bits)."""
    assert _wire_bits(can_id, data) == n_bits
    assert frame_bits(can_id, data) == n_bits


@pytest.mark.parametrize("n", range(9))
def test_worst_case_frame_length_is_55_plus_10_bits_per_byte(n):
    """Davis, Burns, Bril, Lukkien (2007), 11-bit identifiers: C = (55 + 10 s) τ_bit.
    Catches a worst case without the IFS or with ⌊…/5⌋ instead of ⌊…/4⌋."""
    assert worst_case_frame_bits(n) == 55 + 10 * n


def test_the_default_cycle_worst_case_bus_load_is_69_percent():
    """SYNC (55) + RPDO 6 bytes (115) + 3 TPDO 8 bytes (3 × 135) + load cell 6 bytes (115)
    = 690 bits per 1 ms at 1 Mbit/s; with the known contents above, their real lengths."""
    frames = [(c, d) for _, c, d, _ in KNOWN_FRAMES]
    frames += [(0x182, KNOWN_FRAMES[1][2]), (0x183, KNOWN_FRAMES[1][2])]
    load = bus_load(frames, 1e-3, 1_000_000)
    assert load.worst_case_bits == 690
    assert load.worst_case_load == pytest.approx(0.690, abs=1e-12)
    assert load.bits == sum(_wire_bits(c, d) for c, d in frames)


# --- PFC coincidence points, eq. (29) ------------------------------------------------------


@pytest.mark.parametrize(
    "T_ref, h",
    [
        (0.5, (167, 250, 500)),  # 166.67 rounds up (a floor would give 166)
        (0.7, (233, 350, 700)),  # 233.33 rounds down; 0.7 / 0.002 = 349.99999999999994 (int() gives 349)
        (1.0, (333, 500, 1000)),  # docs/method.md
        (1.2, (400, 600, 1200)),
    ],
)
def test_coincidence_points_are_t_ref_over_t_s_n_minus_j_plus_1_rounded(T_ref, h):
    """h_j = T_ref / (T_s (n − j + 1)), j = 1..3, T_s = 1 ms, to the nearest sample.
    Catches floor, ceil or int() truncation, and j counted from 0 (h = 125, 167, 250 for
    T_ref = 0.5)."""
    assert coincidence_points(T_ref, 1e-3, 3) == h
    assert design_pfc(T_ref, 1e-3, 3).h == h


def test_alpha_is_exp_minus_3_t_s_over_t_ref():
    """Eq. (28): α = exp(−3 T_s / T_ref); for T_ref = 0.5 s, exp(−0.006). Catches T_s/T_ref
    without the 3."""
    assert design_pfc(0.5, 1e-3, 3).alpha == pytest.approx(math.exp(-0.006), rel=1e-15)


@pytest.mark.parametrize(
    "h, sums",
    [
        (2, (1, 0, 0)),  # i = 0: (1)·1; ramp and parabola are 0 at i = 0
        (3, (3, 1, 1)),  # step 2+1; ramp 1·1; parabola 1·1
        (4, (6, 4, 6)),  # step 3+2+1; ramp 2·1+1·2; parabola 2·1+1·4
        (5, (10, 10, 20)),  # step 4+3+2+1; ramp 3·1+2·2+1·3; parabola 3·1+2·4+1·9
    ],
)
def test_forced_responses_equal_the_sums_done_by_hand(h, sums):
    """y_b(h) = Σ_{i=0}^{h−1} (h−1−i) T_s² (i T_s)^b for step, ramp, parabola, summed by
    hand: T_s² (step), T_s³ (ramp), T_s⁴ (parabola) times the integers. Catches an index
    range off by one (the paper's printed eq. 32) or the ZOH B_q."""
    Ts = 1e-3
    want = [sums[0] * Ts**2, sums[1] * Ts**3, sums[2] * Ts**4]
    assert list(forced_response(h, Ts, 3)) == pytest.approx(want, rel=1e-12, abs=0.0)


# --- the load-cell low-pass -----------------------------------------------------------------

TAU_F, TS = 0.05, 1e-3  #: the paper's 0.05 s filter at 1 kHz


def test_the_low_pass_coefficients_are_those_of_the_exact_discretisation():
    """F_f(k) = a F_f(k−1) + (1 − a) F(k), a = exp(−T_s/T_f) = exp(−0.02) (docs/method.md).
    Backward Euler would give a = T_f/(T_f + T_s) = 0.98039…, forward Euler 0.98; swapped
    coefficients a = 0.0198…."""
    lp = ForceLowPass(TAU_F, TS)
    assert lp.a == pytest.approx(math.exp(-0.02), abs=1e-15)
    assert lp.b == pytest.approx(1.0 - math.exp(-0.02), abs=1e-15)


@pytest.mark.parametrize("k", [1, 2, 10, 50, 150, 1000])
def test_the_low_pass_step_response_is_the_analytic_one_sampled(k):
    """Unit step from rest: after k updates F_f = 1 − a^k = 1 − exp(−k T_s / T_f), the
    continuous response at t = k T_s (k = 50: one time constant, 1 − 1/e). To 1e-12, which
    backward/forward Euler miss by 2e-4 at k = 1, and swapped a, b by 0.96."""
    lp = ForceLowPass(TAU_F, TS)
    y = 0.0
    for _ in range(k):
        y = lp.update(1.0)
    assert y == pytest.approx(1.0 - math.exp(-k * TS / TAU_F), abs=1e-12)


def test_the_controller_filters_the_load_cell_with_the_papers_005_s_low_pass(robot, ctrl_cfg):
    """Through the proposed controller (config/controller.yaml, robot.yaml): a 2 N step of
    the load cell reads 2 (1 − exp(−k/50)) in ``force_filtered`` after k cycles. Catches
    the controller building its filter with T_s and T_f exchanged or another period."""
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    ctrl = make_controller("proposed", robot, ctrl_cfg)
    ctrl.reset(q0)
    refs = References(RefMode.JOINT, q=q0)
    got = {}
    for k in range(1, 101):
        got[k] = ctrl.update(Measurement(q0, 2.0), refs).internals.force_filtered
    for k in (1, 25, 50, 100):
        assert got[k] == pytest.approx(2.0 * (1.0 - math.exp(-k / 50)), abs=1e-12)
