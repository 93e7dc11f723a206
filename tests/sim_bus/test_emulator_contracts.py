"""Contract tests of the emulator's devices, written to kill mutants (docs/mutation.md).

Three parts: the device-side CiA 402 state machine (:mod:`sim_bus.ds402_device`), the
emulated drive and load cell with their object dictionaries, SDO and PDOs
(:mod:`sim_bus.devices`), and the fault injector (:mod:`sim_bus.faults`).

Expected values are literals of CiA 301 (SDO frames, abort codes, dummy objects, PDO
mapping rules, little-endian encoding) and CiA 402 (statusword bits, controlword
commands, the state machine's transitions), or hand computations from the
configuration given in the test (counts per radian, N m per ‰), never values read back
from the code under test. The devices are built from literal configurations, not from
config/bus.yaml, so the expected numbers do not move when the shipped file changes; their
object dictionaries come from the shipped EDS files, the drive's with its rated torque,
encoder and gear set to this test's literals (:data:`DRIVE_EDS`).
"""

from __future__ import annotations

import math
import struct
import tempfile
from pathlib import Path

import pytest
from eds_edit import eds_with

from drivers import pdo as master_pdo
from drivers.bus_config import DriveConfig, LoadCellConfig
from drivers.cia402 import State
from hpfc_base.paths import default_config_dir
from sim_bus.devices import EmulatedDrive, EmulatedLoadCell
from sim_bus.ds402_device import Ds402Device
from sim_bus.faults import DriveFault, FaultInjector, FaultPlan, NodeWindow, Window

# --- literals from the standards -----------------------------------------------------------

#: CiA 402 statusword: state bits (mask 0x6F) | bit 4 voltage enabled | bit 9 remote,
#: every other bit 0 (no warning, no target reached)
SW = {
    State.SWITCH_ON_DISABLED: 0x0240,
    State.READY_TO_SWITCH_ON: 0x0231,
    State.SWITCHED_ON: 0x0233,
    State.OPERATION_ENABLED: 0x0237,
    State.QUICK_STOP_ACTIVE: 0x0207,
    State.FAULT_REACTION_ACTIVE: 0x020F,
    State.FAULT: 0x0208,
}
SW_WARNING = 0x0080  #: CiA 402 statusword bit 7

#: CiA 402 controlword commands
SHUTDOWN, SWITCH_ON, ENABLE_OPERATION, DISABLE_VOLTAGE, QUICK_STOP, FAULT_RESET = (
    0x06,
    0x07,
    0x0F,
    0x00,
    0x02,
    0x80,
)

#: the controlwords that walk a fresh device (switch on disabled) into each state
PATH = {
    State.SWITCH_ON_DISABLED: (),
    State.READY_TO_SWITCH_ON: (0x06,),
    State.SWITCHED_ON: (0x06, 0x07),
    State.OPERATION_ENABLED: (0x06, 0x07, 0x0F),
    State.QUICK_STOP_ACTIVE: (0x06, 0x07, 0x0F, 0x02),
}

#: CiA 402 state machine (transition numbers in the comments); a command that has no
#: transition from a state leaves the state as it is
CIA402 = {
    State.SWITCH_ON_DISABLED: {
        0x00: State.SWITCH_ON_DISABLED,
        0x02: State.SWITCH_ON_DISABLED,
        0x06: State.READY_TO_SWITCH_ON,  # 2
        0x07: State.SWITCH_ON_DISABLED,
        0x0F: State.SWITCH_ON_DISABLED,
    },
    State.READY_TO_SWITCH_ON: {
        0x00: State.SWITCH_ON_DISABLED,  # 7
        0x02: State.SWITCH_ON_DISABLED,  # 7
        0x06: State.READY_TO_SWITCH_ON,
        0x07: State.SWITCHED_ON,  # 3
        0x0F: State.OPERATION_ENABLED,  # 3 + 4
    },
    State.SWITCHED_ON: {
        0x00: State.SWITCH_ON_DISABLED,  # 10
        0x02: State.SWITCH_ON_DISABLED,  # 10
        0x06: State.READY_TO_SWITCH_ON,  # 6
        0x07: State.SWITCHED_ON,
        0x0F: State.OPERATION_ENABLED,  # 4
    },
    State.OPERATION_ENABLED: {
        0x00: State.SWITCH_ON_DISABLED,  # 9
        0x02: State.QUICK_STOP_ACTIVE,  # 11
        0x06: State.READY_TO_SWITCH_ON,  # 8
        0x07: State.SWITCHED_ON,  # 5
        0x0F: State.OPERATION_ENABLED,
    },
    State.QUICK_STOP_ACTIVE: {
        0x00: State.SWITCH_ON_DISABLED,  # 12
        0x02: State.QUICK_STOP_ACTIVE,
        0x06: State.QUICK_STOP_ACTIVE,
        0x07: State.QUICK_STOP_ACTIVE,
        0x0F: State.OPERATION_ENABLED,  # 16
    },
}

#: CiA 301 SDO abort codes
ABORT_READ_ONLY = 0x06010002  #: attempt to write a read only object
ABORT_NOT_IN_OD = 0x06020000  #: object does not exist in the object dictionary
ABORT_CANNOT_MAP = 0x06040041  #: object cannot be mapped to the PDO
ABORT_PDO_LENGTH = 0x06040042  #: number and length of mapped objects would exceed PDO length
ABORT_LENGTH = 0x06070010  #: data type does not match, length of service parameter does not match
ABORT_SUBINDEX = 0x06090011  #: sub-index does not exist
ABORT_RANGE = 0x06090030  #: invalid value for parameter
ABORT_STATE = 0x08000022  #: data cannot be transferred because of the present device state

#: CiA 301 data type codes
INTEGER8, INTEGER16, INTEGER32, UNSIGNED8, UNSIGNED16, UNSIGNED32 = 0x2, 0x3, 0x4, 0x5, 0x6, 0x7

#: CiA 301 dummy mapping objects: index -> bits (0x0002 INTEGER8 ... 0x0007 UNSIGNED32)
DUMMIES = {0x0002: 8, 0x0003: 16, 0x0004: 32, 0x0005: 8, 0x0006: 16, 0x0007: 32}

COB_INVALID = 0x80000000  #: CiA 301 PDO COB-ID bit 31: PDO does not exist / is not valid

# --- literal configurations ------------------------------------------------------------


SHIPPED_EDS = default_config_dir() / "eds"
_EDS_DIR = tempfile.TemporaryDirectory(prefix="hpfc-test-eds-")  # removed when the run ends
#: the shipped HDS-144 EDS with this test's rated torque (200 mN m), encoder (4000 counts
#: per motor revolution) and gear (50:1)
DRIVE_EDS = Path(_EDS_DIR.name) / "drive_200.eds"
DRIVE_EDS.write_text(
    eds_with(
        SHIPPED_EDS / "hds_servo_144.eds",
        {
            ("6076", "DefaultValue"): "200",
            ("608Fsub1", "DefaultValue"): "4000",
            ("6091sub1", "DefaultValue"): "50",
        },
    )
)
DRIVE_PRODUCT = 0x00010144  #: the shipped HDS-144 EDS's [DeviceInfo] ProductNumber

#: counts/rad = 4000 × 50 / 2π = 31830.988...; N m per ‰ = 200 mN m × 1e-3 × 50 / 1000 = 0.01
DRIVE = DriveConfig(
    node_id=5,
    encoder_counts_per_motor_rev=4000,
    gear_ratio=50.0,
    motor_rated_torque_mnm=200,
    max_torque_permille=1000,
    eds=str(DRIVE_EDS),
)
COUNTS_PER_RAD = 4000 * 50 / (2 * math.pi)
NM_PER_PERMILLE = 0.01
CELL = LoadCellConfig(node_id=12, newton_per_count=0.01, eds=str(SHIPPED_EDS / "load_cell_lc50.eds"))


# =====================================================================================
# sim_bus/ds402_device
# =====================================================================================


def _device_in(state: State) -> Ds402Device:
    dev = Ds402Device()
    for cw in PATH[state]:
        dev.on_controlword(cw)
    assert dev.state == state
    return dev


def _faulted(cause_persists: bool = False, code: int = 0x5000) -> Ds402Device:
    dev = _device_in(State.OPERATION_ENABLED)
    assert dev.fault(code, cause_persists) is True
    dev.tick()
    assert dev.state == State.FAULT
    return dev


def test_a_fresh_device_is_switch_on_disabled_with_no_fault_and_no_warning():
    """After power-on: statusword exactly 0x0240 (switch on disabled + remote, no warning
    bit 7, no voltage bit 4), error code 0, no fault cause. Catches an initial fault code
    of 1 or a fault cause present from the start (warning bit set)."""
    dev = Ds402Device()
    assert dev.state == State.SWITCH_ON_DISABLED
    assert dev.statusword == 0x0240
    assert dev.statusword & SW_WARNING == 0
    assert dev.fault_code == 0
    assert dev.fault_cause_present is False
    assert dev.torque_enabled is False


@pytest.mark.parametrize("start", list(CIA402))
@pytest.mark.parametrize("cw", [0x00, 0x02, 0x06, 0x07, 0x0F])
def test_every_command_from_every_state_follows_the_cia_402_state_machine(start, cw):
    """The whole table: each of the five commands from each non-fault state, including
    the commands that are not a transition there (state unchanged, e.g. enable operation
    0x0F from switch on disabled). Catches a missing or extra table entry and an invalid
    command that sets the state to None. The statusword is the literal one of the state."""
    dev = _device_in(start)
    dev.on_controlword(cw)
    end = CIA402[start][cw]
    assert dev.state == end
    assert dev.statusword == SW[end]
    assert dev.torque_enabled is (end == State.OPERATION_ENABLED)


@pytest.mark.parametrize("start", list(CIA402))
def test_a_controlword_that_is_no_command_leaves_the_state_unchanged(start):
    """0x0086 (fault reset with shutdown bits) and 0x0080 outside fault are no command of
    the CiA 402 table (bit 7 set): the state stays. Catches a decoder that ignores bit 7."""
    for cw in (0x0080, 0x0086, 0x0087, 0x008F):
        dev = _device_in(start)
        dev.on_controlword(cw)
        assert dev.state == start, hex(cw)


@pytest.mark.parametrize("cw", [0x0001, 0x0007, 0x000F, 0x0006, 0x0081, 0x0000, 0x007F])
def test_in_fault_with_the_cause_gone_only_a_rising_bit_7_leaves_fault(cw):
    """Safety: once in FAULT, no controlword without a 0→1 edge of bit 7 leaves it, not
    even switch on (0x07) or enable operation (0x0F), which have bit 0 set. Then 0x80
    resets (transition 15). Catches a reset edge detected on bit 0 (``cw & 0x81``)."""
    dev = _faulted()
    dev.on_controlword(cw)
    if cw & 0x80:
        assert dev.state == State.SWITCH_ON_DISABLED and dev.fault_code == 0
        return
    assert dev.state == State.FAULT and dev.statusword == 0x0208
    assert dev.fault_code == 0x5000
    assert dev.torque_enabled is False
    dev.on_controlword(0x80)
    assert dev.state == State.SWITCH_ON_DISABLED and dev.statusword == 0x0240


def test_a_fault_reset_as_the_first_controlword_a_device_ever_sees_is_a_rising_edge():
    """A drive that faults before any controlword reached it honours 0x0080 as its first
    controlword (the edge is from the power-on value 0)."""
    dev = Ds402Device()
    assert dev.fault(0x8130) is True
    dev.tick()
    dev.on_controlword(0x0080)
    assert dev.state == State.SWITCH_ON_DISABLED and dev.fault_code == 0


def test_a_fault_reset_during_fault_reaction_active_does_nothing():
    """Fault reaction active has no fault reset transition; the device stays there and
    reaches FAULT at the next tick; a held 0x80 is then no edge."""
    dev = _device_in(State.OPERATION_ENABLED)
    dev.fault(0x5000)
    assert dev.state == State.FAULT_REACTION_ACTIVE and dev.statusword == 0x020F
    dev.on_controlword(0x0F)
    assert dev.state == State.FAULT_REACTION_ACTIVE and dev.torque_enabled is False
    dev.on_controlword(0x00)
    dev.on_controlword(0x80)
    assert dev.state == State.FAULT_REACTION_ACTIVE
    dev.tick()
    assert dev.state == State.FAULT
    dev.on_controlword(0x80)
    assert dev.state == State.FAULT


def test_a_fault_reset_while_the_cause_persists_is_refused_and_a_new_edge_is_needed():
    """With the cause present, 0x00 → 0x80 stays in FAULT (with no warning bit: the fault
    bit says it); once the cause is gone, the 0x80 still held is no edge; 0x00 → 0x80 is."""
    dev = _faulted(cause_persists=True)
    assert dev.fault_cause_present is True
    assert dev.statusword == 0x0208
    dev.on_controlword(0x00)
    dev.on_controlword(0x80)
    assert dev.state == State.FAULT
    dev.clear_cause()
    assert dev.fault_cause_present is False
    dev.on_controlword(0x80)
    assert dev.state == State.FAULT
    dev.on_controlword(0x00)
    dev.on_controlword(0x80)
    assert dev.state == State.SWITCH_ON_DISABLED and dev.fault_code == 0


def test_the_warning_bit_is_set_while_a_cause_persists_outside_fault():
    """Statusword bit 7 (warning): set in fault reaction active while the cause persists,
    not in FAULT itself, clear once the cause is gone."""
    dev = _device_in(State.SWITCHED_ON)
    dev.fault(0x5000, cause_persists=True)
    assert dev.statusword == 0x020F | SW_WARNING
    dev.tick()
    assert dev.statusword == 0x0208
    dev.clear_cause()
    dev.on_controlword(0x80)
    assert dev.statusword == 0x0240


def test_a_second_fault_gives_no_second_emcy_and_keeps_the_first_code():
    """fault() is True only for a new fault: a second one in fault reaction active or in
    FAULT returns False (no second EMCY) and the error code stays the first fault's."""
    dev = _device_in(State.OPERATION_ENABLED)
    assert dev.fault(0x8250) is True
    assert dev.fault(0x8130) is False
    assert dev.state == State.FAULT_REACTION_ACTIVE and dev.fault_code == 0x8250
    dev.tick()
    assert dev.fault(0x5000) is False
    assert dev.state == State.FAULT and dev.fault_code == 0x8250


def test_a_second_fault_while_faulted_updates_whether_the_cause_persists():
    """The latest fault's cause decides whether a reset can succeed."""
    dev = _faulted(cause_persists=False)
    assert dev.fault(0x5000, cause_persists=True) is False
    assert dev.fault_cause_present is True
    dev.on_controlword(0x80)
    assert dev.state == State.FAULT


@pytest.mark.parametrize("start", list(CIA402))
def test_a_fault_from_any_state_goes_through_fault_reaction_active_to_fault(start):
    """Torque off at once (fault reaction active), FAULT after one tick; tick elsewhere
    changes nothing."""
    dev = _device_in(start)
    dev.tick()
    assert dev.state == start
    assert dev.fault(0x5000) is True
    assert dev.state == State.FAULT_REACTION_ACTIVE and dev.fault_code == 0x5000
    assert dev.torque_enabled is False
    dev.tick()
    assert dev.state == State.FAULT and dev.statusword == 0x0208
    dev.tick()
    assert dev.state == State.FAULT


# =====================================================================================
# sim_bus/devices: SDO
# =====================================================================================


class _Capture:
    """What canopen's SdoServer sends the response through."""

    def __init__(self):
        self.frames: list[tuple[int, bytes]] = []

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self.frames.append((can_id, bytes(data)))


def _sdo(dev, request: bytes) -> bytes:
    """One SDO request frame to ``dev`` (COB-ID 0x600 + node) and its one response frame
    (COB-ID 0x580 + node)."""
    node = dev.store.node_id
    cap = _Capture()
    dev.store.sdo.network = cap
    dev.store.sdo.on_request(0x600 + node, bytes(request), 0.0)
    assert len(cap.frames) == 1
    cob, data = cap.frames[0]
    assert cob == 0x580 + node
    return data


def _upload(dev, index: int, sub: int) -> bytes:
    """Expedited upload (ccs 2: 0x40): the response's data bytes, or raise on abort."""
    resp = _sdo(dev, bytes([0x40, index & 0xFF, index >> 8, sub, 0, 0, 0, 0]))
    assert resp[1:4] == bytes([index & 0xFF, index >> 8, sub])
    if resp[0] == 0x80:
        raise _AbortError(struct.unpack_from("<I", resp, 4)[0])
    assert resp[0] & 0xE3 == 0x43  # scs 2, expedited, size indicated
    n = 4 - ((resp[0] >> 2) & 3)
    return resp[4 : 4 + n]


def _download(dev, index: int, sub: int, data: bytes) -> None:
    """Expedited download (ccs 1, e = s = 1, n = 4 - len): raise _AbortError on abort."""
    cmd = 0x23 | (4 - len(data)) << 2
    resp = _sdo(dev, bytes([cmd, index & 0xFF, index >> 8, sub]) + data.ljust(4, b"\0"))
    assert resp[1:4] == bytes([index & 0xFF, index >> 8, sub])
    if resp[0] == 0x80:
        raise _AbortError(struct.unpack_from("<I", resp, 4)[0])
    assert resp[0] == 0x60  # scs 3: download response


class _AbortError(Exception):
    def __init__(self, code: int):
        super().__init__(hex(code))
        self.code = code


def _abort_code(fn, *args) -> int:
    with pytest.raises(_AbortError) as e:
        fn(*args)
    return e.value.code


def _u32(dev, index, sub) -> int:
    return struct.unpack("<I", _upload(dev, index, sub))[0]


def test_the_drive_answers_an_sdo_upload_of_0x1000_with_the_literal_cia_301_frame():
    """Request 40 00 10 00 …, response 43 00 10 00 92 01 02 00: scs 2, expedited, 4
    bytes, device type 0x00020192 (CiA 402 servo drive) little-endian."""
    drive = EmulatedDrive(DRIVE, serial=77)
    assert _sdo(drive, bytes.fromhex("4000100000000000")) == bytes.fromhex("4300100092010200")


def test_the_load_cell_answers_0x1000_as_a_cia_404_device():
    cell = EmulatedLoadCell(CELL, serial=3)
    assert _sdo(cell, bytes.fromhex("4000100000000000")) == bytes.fromhex("4300100094010000")


@pytest.mark.parametrize("kind", ["drive", "cell"])
def test_the_identity_object_0x1018_has_four_entries_and_the_serial_given(kind):
    """0x1018:0 = 4 (UNSIGNED8, 1 byte: response 4F), vendor id, product code (the EDS's:
    0x00010144 for the HDS-144 drive, 0x404 for the cell), revision 1.0 (0x00010000),
    serial number (the device's own, not the EDS's 0); all read-only (a download aborts
    0x06010002)."""
    dev = EmulatedDrive(DRIVE, serial=4242) if kind == "drive" else EmulatedLoadCell(CELL, serial=4242)
    resp = _sdo(dev, bytes.fromhex("4018100000000000"))
    assert resp == bytes.fromhex("4F18100004000000")
    # regression pin: the vendor id 0x4D2 is the emulator's own, CiA assigns none to it
    assert _u32(dev, 0x1018, 1) == 0x000004D2
    assert _u32(dev, 0x1018, 2) == (DRIVE_PRODUCT if kind == "drive" else 0x404)
    assert _u32(dev, 0x1018, 3) == 0x00010000
    assert _u32(dev, 0x1018, 4) == 4242
    for sub in range(5):
        assert (
            _abort_code(_download, dev, 0x1018, sub, b"\1\0\0\0"[: 1 if sub == 0 else 4]) == ABORT_READ_ONLY
        )


#: drive objects: (index, sub, bytes, writable, value after power-on)
DRIVE_OBJECTS = [
    (0x1000, 0, 4, False, 0x00020192),
    (0x1001, 0, 1, False, 0),
    (0x1017, 0, 2, True, 0),
    (0x1016, 0, 1, False, 1),
    (0x1016, 1, 4, True, 0),
    (0x1400, 1, 4, True, 0x205),
    (0x1400, 2, 1, True, 1),
    (0x1600, 0, 1, True, 2),
    (0x1600, 1, 4, True, 0x60400010),
    (0x1600, 2, 4, True, 0x60710010),
    (0x1600, 3, 4, True, 0),
    (0x1600, 8, 4, True, 0),
    (0x1800, 1, 4, True, 0x185),
    (0x1800, 2, 1, True, 1),
    (0x1A00, 0, 1, True, 2),
    (0x1A00, 1, 4, True, 0x60410010),
    (0x1A00, 2, 4, True, 0x60640020),
    (0x1A00, 8, 4, True, 0),
    (0x6040, 0, 2, True, 0),
    (0x6041, 0, 2, False, 0x0240),
    (0x603F, 0, 2, False, 0),
    (0x6060, 0, 1, True, 0),
    (0x6061, 0, 1, False, 0),
    (0x6064, 0, 4, False, 0),
    (0x6071, 0, 2, True, 0),
    (0x6072, 0, 2, True, 1000),
    (0x6076, 0, 4, False, 200),
    (0x6077, 0, 2, False, 0),
    (0x608F, 1, 4, False, 4000),
    (0x608F, 2, 4, False, 1),
    (0x6091, 1, 4, False, 50),
    (0x6091, 2, 4, False, 1),
    (0x6502, 0, 4, False, 0x00000200),  # CiA 402 bit 9: CST, the only mode
]


@pytest.mark.parametrize("index, sub, size, writable, value", DRIVE_OBJECTS)
def test_each_drive_object_uploads_its_power_on_value_with_its_size(index, sub, size, writable, value):
    """Expedited upload of every object: the size bits of the response (1, 2 or 4 bytes,
    CiA 301 n = 4 - size) and the value little-endian. Power-on values: factory PDOs
    (RPDO1 0x200 + 5 = controlword + target torque, TPDO1 0x180 + 5 = statusword +
    position, transmission type 1), heartbeat off, 0x6076 = 200 mN m, 4000 increments per
    motor revolution and gear 50:1 from the test's EDS, 0x6072 = 1000 ‰, supported modes
    CST only. Catches a wrong index or sub-index, a wrong data type or default."""
    drive = EmulatedDrive(DRIVE, serial=1)
    data = _upload(drive, index, sub)
    assert len(data) == size
    assert int.from_bytes(data, "little") == value


@pytest.mark.parametrize("index, sub, size, writable, value", DRIVE_OBJECTS)
def test_each_drive_object_is_writable_only_if_cia_says_so(index, sub, size, writable, value):
    """Read-only objects (device type, statusword, error code, modes display, position
    actual, torque actual, 0x6076 here) refuse a download with 0x06010002; a writable one
    accepts its own value back."""
    drive = EmulatedDrive(DRIVE, serial=1)
    raw = value.to_bytes(size, "little")
    if writable:
        if index == 0x6060:
            raw = bytes([10])  # the only mode this drive accepts
        if index in (0x1600, 0x1A00):  # mapping: only with the PDO disabled and, for entries, count 0
            _w32(drive, index - 0x200, 1, COB_INVALID | _u32(drive, index - 0x200, 1))
            if sub:
                _w8(drive, index, 0, 0)
                raw = raw if value else struct.pack("<I", 0x00050008)  # an unused entry: map a dummy
        _download(drive, index, sub, raw)
        assert _upload(drive, index, sub) == raw
    else:
        assert _abort_code(_download, drive, index, sub, raw) == ABORT_READ_ONLY


def test_sdo_aborts_name_the_cia_301_reason():
    """A missing object aborts 0x06020000, a missing sub-index of a record 0x06090011, a
    download of the wrong length 0x06070010."""
    drive = EmulatedDrive(DRIVE, serial=1)
    assert _abort_code(_upload, drive, 0x6073, 0) == ABORT_NOT_IN_OD
    assert _abort_code(_upload, drive, 0x1018, 5) == ABORT_SUBINDEX
    assert _abort_code(_download, drive, 0x6040, 0, b"\x06") == ABORT_LENGTH


def test_the_consumer_heartbeat_object_holds_one_entry():
    """0x1016:0 = 1 (one consumer entry), 0x1016:1 takes node 0x7F, 300 ms."""
    drive = EmulatedDrive(DRIVE, serial=1)
    _download(drive, 0x1016, 1, struct.pack("<I", 0x007F012C))
    assert _u32(drive, 0x1016, 1) == 0x007F012C
    _download(drive, 0x1017, 0, struct.pack("<H", 100))
    assert int.from_bytes(_upload(drive, 0x1017, 0), "little") == 100


@pytest.mark.parametrize("mode", [-1, 0, 1, 4, 8, 9, 11])
def test_a_mode_other_than_cst_10_is_refused_and_the_display_stays(mode):
    """The drive does only cyclic synchronous torque: 0x6060 = 8 (CSP), 9 (CSV), 11 …
    abort 0x06090030 and 0x6061 stays 0; 10 is accepted and shown in 0x6061."""
    drive = EmulatedDrive(DRIVE, serial=1)
    assert _abort_code(_download, drive, 0x6060, 0, struct.pack("<b", mode)) == ABORT_RANGE
    assert _upload(drive, 0x6061, 0) == b"\x00" and _upload(drive, 0x6060, 0) == b"\x00"
    _download(drive, 0x6060, 0, b"\x0a")
    assert _upload(drive, 0x6061, 0) == b"\x0a" and _upload(drive, 0x6060, 0) == b"\x0a"


@pytest.mark.parametrize("value, ok", [(0, True), (2999, True), (3000, True), (3001, False), (65535, False)])
def test_max_torque_accepts_up_to_3000_per_mille(value, ok):
    # regression pin: 3000 ‰ is the emulated drive's own limit of 0x6072 (vendor-specific)
    drive = EmulatedDrive(DRIVE, serial=1)
    raw = struct.pack("<H", value)
    if ok:
        _download(drive, 0x6072, 0, raw)
        assert _upload(drive, 0x6072, 0) == raw
    else:
        assert _abort_code(_download, drive, 0x6072, 0, raw) == ABORT_RANGE
        assert _upload(drive, 0x6072, 0) == struct.pack("<H", 1000)


def test_controlwords_by_sdo_walk_the_state_machine_and_the_statusword_follows():
    """0x6040 ← 0x06, 0x07, 0x0F by SDO: 0x6041 reads 0x0231, 0x0233, 0x0237 right after
    each write (not only at the next SYNC)."""
    drive = EmulatedDrive(DRIVE, serial=1)
    for cw, sw in ((0x06, 0x0231), (0x07, 0x0233), (0x0F, 0x0237), (0x02, 0x0207), (0x00, 0x0240)):
        _download(drive, 0x6040, 0, struct.pack("<H", cw))
        assert _upload(drive, 0x6041, 0) == struct.pack("<H", sw), hex(cw)


def test_the_error_code_0x603f_shows_the_active_fault_and_clears_on_reset():
    """After a fault, the next controlword write refreshes 0x603F with the fault's EMCY
    code (here 0x8250); after a successful fault reset it reads 0."""
    drive = EmulatedDrive(DRIVE, serial=1)
    drive.sm.fault(0x8250)
    drive.sm.tick()
    _download(drive, 0x6040, 0, struct.pack("<H", 0x00))
    assert _upload(drive, 0x603F, 0) == struct.pack("<H", 0x8250)
    assert _upload(drive, 0x6041, 0) == struct.pack("<H", 0x0208)
    _download(drive, 0x6040, 0, struct.pack("<H", 0x80))
    assert _upload(drive, 0x603F, 0) == b"\0\0"
    assert _upload(drive, 0x6041, 0) == struct.pack("<H", 0x0240)


# =====================================================================================
# sim_bus/devices: PDO configuration (CiA 301 procedure)
# =====================================================================================


def _w32(dev, index, sub, value):
    _download(dev, index, sub, struct.pack("<I", value))


def _w8(dev, index, sub, value):
    _download(dev, index, sub, bytes([value]))


def _map(dev, comm: int, mapping: int, cob: int, entries: list[int]) -> None:
    """CiA 301: disable (bit 31), count 0, entries, count, enable at ``cob``."""
    _w32(dev, comm, 1, COB_INVALID | cob)
    _w8(dev, mapping, 0, 0)
    for i, e in enumerate(entries):
        _w32(dev, mapping, i + 1, e)
    _w8(dev, mapping, 0, len(entries))
    _w32(dev, comm, 1, cob)


def test_the_factory_tpdo_packs_statusword_and_position_little_endian():
    """Factory TPDO1: 0x6041 (16) + 0x6064 (32): 6 bytes, 40 02 then the position as an
    INTEGER32 (two's complement): -2 counts → FE FF FF FF."""
    drive = EmulatedDrive(DRIVE, serial=1)
    assert drive.tpdo.cob_id == 0x185 and drive.tpdo.enabled and drive.tpdo.size == 6
    drive.store[0x6064, 0] = -2
    assert drive.tpdo.pack() == bytes.fromhex("4002FEFFFFFF")


def test_the_factory_rpdo_is_controlword_and_target_torque_and_the_drive_follows_its_controlword():
    """Factory RPDO1 at 0x205: 0x6040 (16) + 0x6071 (16), 4 bytes. The controlword in it
    walks the state machine: 06 00 …, 07 00 …, 0F 00 … → operation enabled; the target
    torque is signed: 9C FF = -100 ‰."""
    drive = EmulatedDrive(DRIVE, serial=1)
    assert drive.rpdo.cob_id == 0x205 and drive.rpdo.enabled and drive.rpdo.size == 4
    for cw, sw in ((0x06, 0x0231), (0x07, 0x0233), (0x0F, 0x0237)):
        assert drive.receive_rpdo(bytes([cw, 0x00, 0x9C, 0xFF])) is True
        assert drive.store[0x6040, 0] == cw and drive.store[0x6041, 0] == sw
    assert drive.sm.state == State.OPERATION_ENABLED
    assert drive.store[0x6071, 0] == -100


def test_an_rpdo_of_the_wrong_length_is_rejected_and_changes_nothing():
    """3 or 5 bytes for a 4-byte RPDO: False, the store and the RPDO age unchanged, the
    state machine not driven."""
    drive = EmulatedDrive(DRIVE, serial=1)
    drive.rpdo_age = 7
    before = dict(drive.store.values)
    for data in (bytes([0x06, 0x00, 0x10]), bytes([0x06, 0x00, 0x10, 0x00, 0x00]), b""):
        assert drive.receive_rpdo(data) is False
        assert drive.store.values == before
        assert drive.rpdo_age == 7
        assert drive.sm.state == State.SWITCH_ON_DISABLED
    assert drive.receive_rpdo(bytes([0x06, 0x00, 0x10, 0x00])) is True
    assert drive.rpdo_age == 0
    assert drive.store[0x6071, 0] == 16


def test_an_rpdo_without_the_controlword_does_not_drive_the_state_machine():
    """With RPDO1 = target torque only (the project's layout), the RPDO carries no
    controlword: a torque whose low byte is 0x06 is no shutdown command."""
    drive = EmulatedDrive(DRIVE, serial=1)
    _map(drive, 0x1400, 0x1600, 0x200, [0x60710010])
    assert drive.rpdo.cob_id == 0x200 and drive.rpdo.size == 2
    assert drive.receive_rpdo(b"\x06\x00") is True
    assert drive.store[0x6071, 0] == 6
    assert drive.sm.state == State.SWITCH_ON_DISABLED
    assert drive.store[0x6040, 0] == 0


def test_the_project_mapping_gives_the_literal_frames_the_master_expects():
    """TPDO1 = 0x6041, 0x6064, 0x6077 (8 bytes) at 0x185; RPDO1 = dummy INTEGER16 +
    0x6071 + dummy at 0x200 (the shared frame, this drive's slot 2). A raw RPDO
    00 00 2C 01 FF FF sets the target to 300 ‰, ignoring the dummy bytes."""
    drive = EmulatedDrive(DRIVE, serial=1)
    _map(drive, 0x1800, 0x1A00, 0x185, [0x60410010, 0x60640020, 0x60770010])
    _map(drive, 0x1400, 0x1600, 0x200, [0x00030010, 0x60710010, 0x00030010])
    assert drive.tpdo.size == 8 and drive.rpdo.size == 6
    assert drive.rpdo.objects == ((0x6071, 0),)
    assert drive.receive_rpdo(bytes.fromhex("00002C01FFFF")) is True
    assert drive.store[0x6071, 0] == 300
    drive.store[0x6064, 0] = 0x01020304
    drive.store[0x6077, 0] = -1
    assert drive.tpdo.pack() == bytes.fromhex("4002" + "04030201" + "FFFF")


@pytest.mark.parametrize("index, bits", sorted(DUMMIES.items()))
def test_each_cia_301_dummy_object_maps_with_its_own_length_only(index, bits):
    """0x0002-0x0007 are INTEGER8/16/32 and UNSIGNED8/16/32: mapped with their length
    they pad the frame by bits / 8 bytes; with another length the entry is refused
    (0x06040041)."""
    drive = EmulatedDrive(DRIVE, serial=1)
    _w32(drive, 0x1400, 1, COB_INVALID | 0x205)
    _w8(drive, 0x1600, 0, 0)
    for wrong in (8, 16, 32):
        if wrong != bits:
            assert _abort_code(_w32, drive, 0x1600, 1, index << 16 | wrong) == ABORT_CANNOT_MAP
    _w32(drive, 0x1600, 1, index << 16 | bits)
    _w32(drive, 0x1600, 2, 0x60710010)
    _w8(drive, 0x1600, 0, 2)
    _w32(drive, 0x1400, 1, 0x205)
    assert drive.rpdo.size == bits // 8 + 2
    assert drive.receive_rpdo(b"\xaa" * (bits // 8) + b"\x34\x12") is True
    assert drive.store[0x6071, 0] == 0x1234


def test_objects_map_with_their_own_data_type_signed_or_unsigned():
    """TPDOs of 0x6060 INTEGER8, 0x6041 UNSIGNED16, 0x6071 INTEGER16, 0x1016:0 UNSIGNED8,
    then 0x6064 INTEGER32 and 0x1016:1 UNSIGNED32: the pack is little-endian, two's
    complement for the signed ones. An RPDO of 0x6060, 0x6040, 0x6071, 0x1017 decodes FF
    as -1 for the signed ones and as 255 / 65535 for the unsigned ones."""
    drive = EmulatedDrive(DRIVE, serial=1)
    s = drive.store
    s[0x6060, 0], s[0x6071, 0], s[0x6064, 0], s[0x1016, 1] = -3, -2, -5, 0xDEADBEEF
    _map(drive, 0x1800, 0x1A00, 0x185, [0x60600008, 0x60410010, 0x60710010, 0x10160008])
    assert drive.tpdo.pack() == bytes.fromhex("FD" + "4002" + "FEFF" + "01")
    _map(drive, 0x1800, 0x1A00, 0x185, [0x60640020, 0x10160120])
    assert drive.tpdo.pack() == bytes.fromhex("FBFFFFFF" + "EFBEADDE")
    _map(drive, 0x1400, 0x1600, 0x205, [0x60600008, 0x60400010, 0x60710010, 0x10170010])
    assert drive.receive_rpdo(bytes.fromhex("FF" + "0000" + "FFFF" + "FFFF")) is True
    assert (s[0x6060, 0], s[0x6040, 0], s[0x6071, 0], s[0x1017, 0]) == (-1, 0, -1, 0xFFFF)
    _map(drive, 0x1400, 0x1600, 0x205, [0x10160120])
    assert drive.receive_rpdo(bytes.fromhex("FFFFFFFF")) is True
    assert s[0x1016, 1] == 0xFFFFFFFF
    cell = EmulatedLoadCell(CELL, serial=1)
    _map(cell, 0x1800, 0x1A00, 0x18C, [0x20010008, 0x10170010, 0x20000020])
    cell.store[0x2001, 0], cell.store[0x1017, 0], cell.store[0x2000, 0] = 0xFF, 0xFFFE, -1
    assert cell.tpdo.pack() == bytes.fromhex("FF" + "FEFF" + "FFFFFFFF")


@pytest.mark.parametrize("entry", [0x60410010, 0x60640020, 0x60770010, 0x603F0010, 0x10000020, 0x60610008])
def test_a_read_only_object_cannot_be_mapped_into_an_rpdo(entry):
    """An RPDO writes its objects: statusword, position actual, torque actual, error
    code, device type, modes display are refused (0x06040041) as a real drive refuses
    them, so a master that maps one is caught here and not first on the hardware. The
    same objects map into a TPDO."""
    drive = EmulatedDrive(DRIVE, serial=1)
    _w32(drive, 0x1400, 1, COB_INVALID | 0x205)
    _w8(drive, 0x1600, 0, 0)
    assert _abort_code(_w32, drive, 0x1600, 1, entry) == ABORT_CANNOT_MAP
    assert _u32(drive, 0x1600, 1) == 0x60400010
    _w32(drive, 0x1800, 1, COB_INVALID | 0x185)
    _w8(drive, 0x1A00, 0, 0)
    _w32(drive, 0x1A00, 1, entry)
    assert _u32(drive, 0x1A00, 1) == entry


def test_a_pdo_mapping_entry_is_refused_while_the_pdo_is_enabled_or_its_count_is_not_zero():
    """CiA 301: entries may be written only with the PDO disabled (bit 31) and sub 0 = 0:
    otherwise 0x08000022, and the entry keeps its value."""
    drive = EmulatedDrive(DRIVE, serial=1)
    assert _abort_code(_w32, drive, 0x1A00, 1, 0x60770010) == ABORT_STATE  # enabled, count 2
    _w32(drive, 0x1800, 1, COB_INVALID | 0x185)
    assert _abort_code(_w32, drive, 0x1A00, 1, 0x60770010) == ABORT_STATE  # disabled, count 2
    _w8(drive, 0x1A00, 0, 0)
    _w32(drive, 0x1A00, 1, 0x60770010)  # disabled, count 0
    assert _u32(drive, 0x1A00, 1) == 0x60770010
    _w8(drive, 0x1A00, 0, 1)
    _w32(drive, 0x1800, 1, 0x185)
    assert _abort_code(_w32, drive, 0x1A00, 1, 0x60410010) == ABORT_STATE  # enabled, count 1
    assert _u32(drive, 0x1A00, 1) == 0x60770010
    assert drive.tpdo.size == 2


def test_the_enabled_check_on_entries_holds_even_with_count_zero():
    """A PDO that is enabled with 0 mapped objects still refuses an entry (0x08000022)."""
    drive = EmulatedDrive(DRIVE, serial=1)
    _w32(drive, 0x1800, 1, COB_INVALID | 0x185)
    _w8(drive, 0x1A00, 0, 0)
    _w32(drive, 0x1800, 1, 0x185)
    assert drive.tpdo.enabled and drive.tpdo.size == 0
    assert _abort_code(_w32, drive, 0x1A00, 1, 0x60410010) == ABORT_STATE


@pytest.mark.parametrize(
    "entry",
    [
        0x60730010,  # 0x6073 does not exist
        0x60410008,  # statusword with 8 bits
        0x60410020,  # statusword with 32 bits
        0x60640010,  # position with 16 bits
        0x60410110,  # statusword sub-index 1
        0x00080010,  # 0x0008 is no dummy (REAL32 type)
        0x00010008,  # 0x0001 BOOLEAN is no dummy here
    ],
)
def test_a_mapping_entry_of_a_missing_object_or_the_wrong_length_is_refused(entry):
    """0x06040041 "object cannot be mapped", and the entry stays 0."""
    drive = EmulatedDrive(DRIVE, serial=1)
    _w32(drive, 0x1800, 1, COB_INVALID | 0x185)
    _w8(drive, 0x1A00, 0, 0)
    assert _abort_code(_w32, drive, 0x1A00, 3, entry) == ABORT_CANNOT_MAP
    assert _u32(drive, 0x1A00, 3) == 0


def test_the_mapping_count_is_refused_while_enabled_above_8_and_beyond_64_bits():
    """Sub 0 while the PDO is valid: 0x08000022; 9 entries: 0x06090030; 8 entries of 8
    bits = 64 bits is accepted, 2 × 32 + 8 = 72 bits is refused (0x06040042) and the
    codec stays the one before."""
    drive = EmulatedDrive(DRIVE, serial=1)
    assert _abort_code(_w8, drive, 0x1A00, 0, 2) == ABORT_STATE
    _w32(drive, 0x1800, 1, COB_INVALID | 0x185)
    _w8(drive, 0x1A00, 0, 0)
    assert _abort_code(_w8, drive, 0x1A00, 0, 9) == ABORT_RANGE
    for i in range(8):
        _w32(drive, 0x1A00, i + 1, 0x60600008)
    _w8(drive, 0x1A00, 0, 8)
    assert drive.tpdo.size == 8
    _w8(drive, 0x1A00, 0, 0)
    _w32(drive, 0x1A00, 1, 0x60640020)
    _w32(drive, 0x1A00, 2, 0x60640020)
    _w32(drive, 0x1A00, 3, 0x60600008)
    assert _abort_code(_w8, drive, 0x1A00, 0, 3) == ABORT_PDO_LENGTH
    assert drive.tpdo.size == 0
    _w8(drive, 0x1A00, 0, 2)
    assert drive.tpdo.size == 8


def test_the_cob_id_changes_only_while_the_pdo_is_disabled():
    """CiA 301: a new COB-ID with bit 31 clear on a valid PDO aborts 0x06090030; the same
    COB-ID again is fine, setting bit 31 is fine, and while disabled any COB-ID is."""
    drive = EmulatedDrive(DRIVE, serial=1)
    assert _abort_code(_w32, drive, 0x1800, 1, 0x186) == ABORT_RANGE
    assert drive.tpdo.cob_id == 0x185 and drive.tpdo.enabled
    _w32(drive, 0x1800, 1, 0x185)
    _w32(drive, 0x1800, 1, COB_INVALID | 0x186)
    assert drive.tpdo.enabled is False and drive.tpdo.cob_id == 0x186
    _w32(drive, 0x1800, 1, COB_INVALID | 0x187)
    _w32(drive, 0x1800, 1, 0x187)
    assert drive.tpdo.enabled is True and drive.tpdo.cob_id == 0x187
    assert _u32(drive, 0x1800, 1) == 0x187


def test_the_cob_id_is_the_low_11_bits_of_the_entry():
    """Bits 29/30 (frame, RTR) are not part of the CAN-ID: 0x40000185 → 0x185."""
    drive = EmulatedDrive(DRIVE, serial=1)
    _w32(drive, 0x1800, 1, 0x40000185)
    assert drive.tpdo.cob_id == 0x185 and drive.tpdo.enabled


# =====================================================================================
# sim_bus/devices: cyclic behaviour of the drive
# =====================================================================================


def _enabled_drive() -> EmulatedDrive:
    """Factory RPDO (controlword + target), CST by SDO, enabled by RPDO."""
    drive = EmulatedDrive(DRIVE, serial=1)
    _download(drive, 0x6060, 0, b"\x0a")
    for cw in (0x06, 0x07, 0x0F):
        assert drive.receive_rpdo(struct.pack("<Hh", cw, 0))
    return drive


@pytest.mark.parametrize(
    "target, applied", [(1000, 1000), (1001, 1000), (999, 999), (-1000, -1000), (-1001, -1000), (-999, -999)]
)
def test_latch_clamps_at_the_power_on_max_torque_of_1000_per_mille(target, applied):
    """Before the master writes 0x6072 it is 1000 ‰ (its power-on value above): the
    applied torque is clamped there, both sides, and reported in 0x6077."""
    drive = _enabled_drive()
    assert drive.receive_rpdo(struct.pack("<Hh", 0x0F, target))
    assert drive.latch() == applied
    assert drive.applied_permille == applied
    assert drive.store[0x6077, 0] == applied


def test_latch_clamps_at_a_written_max_torque():
    drive = _enabled_drive()
    _download(drive, 0x6072, 0, struct.pack("<H", 250))
    assert drive.receive_rpdo(struct.pack("<Hh", 0x0F, -400))
    assert drive.latch() == -250
    _download(drive, 0x6072, 0, struct.pack("<H", 0))
    assert drive.latch() == 0


def test_joint_torque_is_applied_per_mille_times_rated_torque_times_gear():
    """0x6076 = 200 mN m at the motor, gear 50: one ‰ = 0.2 mN m × 50 = 0.01 N m at the
    joint; 640 ‰ → 6.4 N m, -1000 ‰ → -10 N m."""
    drive = _enabled_drive()
    assert drive.receive_rpdo(struct.pack("<Hh", 0x0F, 640))
    drive.latch()
    assert drive.joint_torque() == pytest.approx(640 * NM_PER_PERMILLE, rel=1e-12)
    assert drive.joint_torque() == pytest.approx(6.4, rel=1e-12)
    assert drive.receive_rpdo(struct.pack("<Hh", 0x0F, -1000))
    drive.latch()
    assert drive.joint_torque() == pytest.approx(-10.0, rel=1e-12)


def test_latch_is_zero_outside_cst_or_outside_operation_enabled():
    """Enabled but 0x6061 not 10 (mode never set): 0; after quick stop: 0; and 0x6077
    reads 0 then."""
    drive = EmulatedDrive(DRIVE, serial=1)
    for cw in (0x06, 0x07, 0x0F):
        drive.receive_rpdo(struct.pack("<Hh", cw, 500))
    assert drive.sm.torque_enabled
    assert drive.latch() == 0 and drive.store[0x6077, 0] == 0
    _download(drive, 0x6060, 0, b"\x0a")
    assert drive.latch() == 500 and drive.store[0x6077, 0] == 500
    drive.receive_rpdo(struct.pack("<Hh", 0x02, 500))
    assert drive.sm.state == State.QUICK_STOP_ACTIVE
    assert drive.latch() == 0 and drive.store[0x6077, 0] == 0
    assert drive.joint_torque() == 0.0


@pytest.mark.parametrize(
    "q, counts",
    [
        (0.0, 0),
        (1.0, 31831),  # 31830.99 rounds up
        (-1.0, -31831),
        (0.5, 15915),  # 15915.49 rounds down
        (math.pi, 100000),  # half a joint turn = 50 motor turns × 4000 / 2
        (2 * math.pi, 200000),
        (-2 * math.pi, -200000),
    ],
)
def test_sample_quantises_the_position_to_encoder_counts(q, counts):
    """0x6064 = round(q × 4000 × 50 / 2π): 200000 counts per joint turn."""
    drive = EmulatedDrive(DRIVE, serial=1)
    drive.sample(q)
    assert drive.store[0x6064, 0] == counts
    assert round(q * COUNTS_PER_RAD) == counts


def test_sample_refreshes_statusword_and_error_code():
    """A fault that came from the emulator (not through a controlword) shows at the next
    sample: 0x6041 = 0x020F then 0x0208, 0x603F = the EMCY code."""
    drive = _enabled_drive()
    drive.sample(0.0)
    assert drive.store[0x6041, 0] == 0x0237 and drive.store[0x603F, 0] == 0
    drive.sm.fault(0x8130)
    assert drive.store[0x6041, 0] == 0x0237
    drive.sample(0.0)
    assert drive.store[0x6041, 0] == 0x020F and drive.store[0x603F, 0] == 0x8130
    drive.sm.tick()
    drive.sample(0.0)
    assert drive.store[0x6041, 0] == 0x0208
    assert drive.tpdo.pack()[:2] == b"\x08\x02"


def test_a_fresh_drive_reports_switch_on_disabled_in_its_store():
    drive = EmulatedDrive(DRIVE, serial=1)
    assert drive.store[0x6041, 0] == 0x0240 and drive.store[0x603F, 0] == 0
    assert drive.applied_permille == 0 and drive.rpdo_age == 0
    assert drive.latch() == 0


# =====================================================================================
# sim_bus/devices: the load cell
# =====================================================================================


def test_the_load_cell_factory_tpdo_is_the_force_only():
    """Factory TPDO1 at 0x180 + 12 = 0x18C: 0x2000 INTEGER32, 4 bytes; 1.5 N at 0.01 N per
    count = 150 = 96 00 00 00; -1.5 N = 6A FF FF FF."""
    cell = EmulatedLoadCell(CELL, serial=1)
    assert _u32(cell, 0x1800, 1) == 0x18C and _u32(cell, 0x1A00, 1) == 0x20000020
    assert _upload(cell, 0x1A00, 0) == b"\x01"
    assert cell.tpdo.cob_id == 0x18C and cell.tpdo.size == 4
    cell.sample(1.5)
    assert cell.tpdo.pack() == bytes.fromhex("96000000")
    cell.sample(-1.5)
    assert cell.tpdo.pack() == bytes.fromhex("6AFFFFFF")


def _cell_with_project_mapping() -> EmulatedLoadCell:
    cell = EmulatedLoadCell(CELL, serial=1)
    _map(cell, 0x1800, 0x1A00, 0x18C, [0x20000020, 0x20010008, 0x20020008])
    return cell


def test_the_load_cell_frame_is_force_counter_status_as_the_master_decodes_it():
    """0x2000 INTEGER32, 0x2001 UNSIGNED8, 0x2002 UNSIGNED8 = 6 bytes; the counter counts
    samples from 1; status 0 = ok."""
    cell = _cell_with_project_mapping()
    assert cell.tpdo.size == 6
    cell.sample(2.0)
    assert cell.tpdo.pack() == bytes.fromhex("C8000000" + "01" + "00")
    cell.sample(-0.03)
    assert cell.tpdo.pack() == bytes.fromhex("FDFFFFFF" + "02" + "00")


@pytest.mark.parametrize("force, counts", [(0.004, 0), (0.006, 1), (-0.006, -1), (123.456, 12346)])
def test_the_load_cell_rounds_to_the_nearest_count(force, counts):
    cell = EmulatedLoadCell(CELL, serial=1)
    cell.sample(force)
    assert cell.store[0x2000, 0] == counts


@pytest.mark.parametrize(
    "force, counts",
    [
        (2**31 * 0.01, 2**31 - 1),
        ((2**31 - 1) * 0.01, 2**31 - 1),
        (-(2**31) * 0.01, -(2**31)),
        (-(2**31 + 1) * 0.01, -(2**31)),
        (1e12, 2**31 - 1),
        (-1e12, -(2**31)),
    ],
)
def test_the_load_cell_saturates_at_the_integer32_range(force, counts):
    """A force beyond INTEGER32 counts is clamped to 0x7FFFFFFF / 0x80000000 and still
    packs (no struct error)."""
    cell = EmulatedLoadCell(CELL, serial=1)
    cell.sample(force)
    assert cell.store[0x2000, 0] == counts
    assert cell.tpdo.pack() == struct.pack("<i", counts)


def test_the_load_cell_counter_wraps_from_255_to_0():
    cell = _cell_with_project_mapping()
    for i in range(1, 258):
        cell.sample(0.0)
        assert cell.store[0x2001, 0] == i % 256
    assert cell.tpdo.pack()[4] == 1


def test_a_frozen_load_cell_keeps_force_and_counter_and_flags_the_master_bit():
    """Frozen: force and counter stay, status gets the bit the master reads as frozen
    (drivers.pdo.CELL_FROZEN = 0x02); unfrozen, the next sample clears it."""
    cell = _cell_with_project_mapping()
    cell.sample(1.0)
    cell.store[0x2002, 0] = 0x01  # a status bit already set stays set while frozen
    cell.frozen = True
    cell.sample(5.0)
    assert cell.tpdo.pack() == bytes.fromhex("64000000" + "01" + "03")
    assert cell.store[0x2002, 0] & master_pdo.CELL_FROZEN
    cell.sample(6.0)
    assert cell.tpdo.pack() == bytes.fromhex("64000000" + "01" + "03")
    cell.frozen = False
    cell.sample(5.0)
    assert cell.tpdo.pack() == bytes.fromhex("F4010000" + "02" + "00")


def test_a_fresh_load_cell_is_not_frozen_and_reads_zero():
    cell = EmulatedLoadCell(CELL, serial=1)
    assert cell.frozen is False
    assert (cell.store[0x2000, 0], cell.store[0x2001, 0], cell.store[0x2002, 0]) == (0, 0, 0)
    assert _upload(cell, 0x1017, 0) == b"\0\0"
    _download(cell, 0x1017, 0, struct.pack("<H", 50))
    for index in (0x2000, 0x2001, 0x2002, 0x1000):
        assert _abort_code(_download, cell, index, 0, b"\0" * (4 if index in (0x2000, 0x1000) else 1)) == (
            ABORT_READ_ONLY
        )


# =====================================================================================
# sim_bus/faults
# =====================================================================================

FRAME = bytes.fromhex("4002000000000000")


def test_a_window_is_start_inclusive_stop_exclusive_and_open_without_stop():
    w = Window(5, 8)
    assert [c in w for c in (4, 5, 6, 7, 8, 9)] == [False, True, True, True, False, False]
    open_ = Window(5)
    assert 4 not in open_ and 5 in open_ and 10**9 in open_


def test_a_fresh_injector_is_idle_with_zero_counters():
    inj = FaultInjector()
    assert inj.idle is True and inj.dropped == 0 and inj.corrupted == 0
    assert FaultInjector(FaultPlan(seed=42)).idle is True
    assert inj.tpdo(1, 0, 0x181, FRAME) == [(0x181, FRAME)]
    assert inj.due(0) == [] and inj.due(10**6) == []


@pytest.mark.parametrize(
    "plan",
    [
        FaultPlan(drop_rate=0.1),
        FaultPlan(drop=(NodeWindow(1, Window(0, 1)),)),
        FaultPlan(delay=((1, 1),)),
        FaultPlan(corrupt_rate=0.1),
        FaultPlan(silence=(NodeWindow(1, Window(0)),)),
        FaultPlan(drive_faults=(DriveFault(1, 3),)),
        FaultPlan(freeze_load_cell=(Window(0, 1),)),
    ],
)
def test_an_injector_with_anything_to_inject_is_not_idle(plan):
    inj = FaultInjector(plan)
    assert inj.idle is False and inj.dropped == 0 and inj.corrupted == 0


def test_a_drop_window_drops_only_that_nodes_tpdos_inside_it():
    """drop node 2 over [10, 12): node 2's TPDOs at 10 and 11 are dropped (counted), at 9
    and 12 they pass; node 1 passes throughout."""
    inj = FaultInjector(FaultPlan(drop=(NodeWindow(2, Window(10, 12)),)))
    seen = {}
    for cycle in range(8, 14):
        for node in (1, 2):
            seen[node, cycle] = inj.tpdo(node, cycle, 0x180 + node, FRAME)
    for cycle in range(8, 14):
        assert seen[1, cycle] == [(0x181, FRAME)]
        assert seen[2, cycle] == ([] if cycle in (10, 11) else [(0x182, FRAME)])
    assert inj.dropped == 2 and inj.corrupted == 0


def test_a_drop_rate_of_one_drops_everything_and_counts_it():
    inj = FaultInjector(FaultPlan(drop_rate=1.0))
    for cycle in range(20):
        assert inj.tpdo(1 + cycle % 3, cycle, 0x181, FRAME) == []
    assert inj.dropped == 20 and inj.corrupted == 0


def test_a_drop_rate_drops_about_that_share():
    """Seeded, 2000 frames at 0.25: between 400 and 600 dropped (binomial sd ≈ 19)."""
    inj = FaultInjector(FaultPlan(seed=1, drop_rate=0.25))
    passed = sum(len(inj.tpdo(1, c, 0x181, FRAME)) for c in range(2000))
    assert 400 < inj.dropped < 600 and passed == 2000 - inj.dropped


def test_corrupt_rate_one_flips_exactly_one_bit_of_every_frame_covering_every_bit():
    """Each corrupted TPDO differs from the original in exactly one bit (XOR has one bit
    set), the counter counts them, the length stays; over 3000 frames every one of the 64
    bit positions is hit. Catches a flip in the wrong byte or bit, of two bits, or none."""
    inj = FaultInjector(FaultPlan(seed=7, corrupt_rate=1.0))
    data = bytes.fromhex("0123456789ABCDEF")
    hits = set()
    for cycle in range(3000):
        out = inj.tpdo(3, cycle, 0x183, data)
        assert len(out) == 1 and out[0][0] == 0x183
        got = out[0][1]
        assert len(got) == 8
        diff = int.from_bytes(got, "little") ^ int.from_bytes(data, "little")
        assert bin(diff).count("1") == 1
        hits.add(diff.bit_length() - 1)
    assert hits == set(range(64))
    assert inj.corrupted == 3000 and inj.dropped == 0


def test_a_corrupted_two_byte_frame_flips_one_of_its_16_bits():
    inj = FaultInjector(FaultPlan(seed=2, corrupt_rate=1.0))
    hits = set()
    for cycle in range(400):
        ((_, got),) = inj.tpdo(1, cycle, 0x181, b"\x00\x00")
        hits.add(int.from_bytes(got, "little").bit_length() - 1)
        assert bin(int.from_bytes(got, "little")).count("1") == 1
    assert hits == set(range(16))


def test_an_empty_frame_is_not_corrupted():
    inj = FaultInjector(FaultPlan(corrupt_rate=1.0))
    assert inj.tpdo(1, 0, 0x181, b"") == [(0x181, b"")]
    assert inj.corrupted == 0


def test_no_corruption_at_rate_zero():
    inj = FaultInjector(FaultPlan(seed=3, drop_rate=0.5))
    for c in range(200):
        for _, d in inj.tpdo(1, c, 0x181, FRAME):
            assert d == FRAME
    assert inj.corrupted == 0


def test_a_delayed_frame_is_delivered_exactly_once_at_its_due_cycle():
    """delay node 2 by 3: its TPDO of cycle 10 is held (nothing at 10), not due at 11 or
    12, due at 13 once; node 1 is not delayed."""
    inj = FaultInjector(FaultPlan(delay=((2, 3),)))
    assert inj.tpdo(2, 10, 0x182, b"\x0a") == []
    assert inj.tpdo(1, 10, 0x181, b"\x01") == [(0x181, b"\x01")]
    assert inj.due(10) == [] and inj.due(11) == [] and inj.due(12) == []
    assert inj.due(13) == [(0x182, b"\x0a")]
    assert inj.due(13) == [] and inj.due(14) == [] and inj.due(1000) == []
    assert inj.dropped == 0


def test_delayed_frames_come_out_in_order_and_an_overdue_one_is_not_lost():
    inj = FaultInjector(FaultPlan(delay=((2, 1),)))
    assert inj.tpdo(2, 5, 0x182, b"\x05") == []
    assert inj.tpdo(2, 6, 0x182, b"\x06") == []
    assert inj.tpdo(2, 7, 0x182, b"\x07") == []
    assert inj.due(6) == [(0x182, b"\x05")]
    assert inj.due(8) == [(0x182, b"\x06"), (0x182, b"\x07")]
    assert inj.due(9) == []


def test_a_delayed_frame_is_the_corrupted_one_and_a_dropped_one_is_not_delayed():
    inj = FaultInjector(FaultPlan(seed=4, corrupt_rate=1.0, delay=((1, 2),)))
    assert inj.tpdo(1, 0, 0x181, b"\x00") == []
    ((cob, d),) = inj.due(2)
    assert cob == 0x181 and bin(d[0]).count("1") == 1
    inj = FaultInjector(FaultPlan(drop=(NodeWindow(1, Window(0, 1)),), delay=((1, 2),)))
    assert inj.tpdo(1, 0, 0x181, b"\x00") == []
    assert inj.due(2) == [] and inj.dropped == 1


def test_silence_covers_only_its_node_and_window():
    inj = FaultInjector(FaultPlan(silence=(NodeWindow(2, Window(10, 20)), NodeWindow(3, Window(5)))))
    assert [inj.silenced(2, c) for c in (9, 10, 19, 20)] == [False, True, True, False]
    assert not any(inj.silenced(1, c) for c in range(30))
    assert [inj.silenced(3, c) for c in (4, 5, 10**6)] == [False, True, True]


def test_the_load_cell_freezes_over_each_window():
    inj = FaultInjector(FaultPlan(freeze_load_cell=(Window(3, 5), Window(8, 9))))
    assert [inj.load_cell_frozen(c) for c in range(10)] == [c in (3, 4, 8) for c in range(10)]


def test_drive_faults_are_raised_at_exactly_their_cycle():
    a, b, c = DriveFault(1, 5), DriveFault(2, 5, 3), DriveFault(3, 6)
    inj = FaultInjector(FaultPlan(drive_faults=(a, b, c)))
    assert inj.drive_faults_at(4) == []
    assert inj.drive_faults_at(5) == [a, b]
    assert inj.drive_faults_at(6) == [c]
    assert inj.drive_faults_at(7) == []


def test_a_fault_cause_lasts_exactly_cause_cycles_from_at_cycle():
    """DriveFault(2, at 10, cause 5): present at 10 … 14, gone at exactly 15; never before
    10, never for another node; a fault without cause cycles has no lasting cause."""
    inj = FaultInjector(FaultPlan(drive_faults=(DriveFault(2, 10, 5), DriveFault(1, 10))))
    assert [inj.fault_cause_present(2, c) for c in (9, 10, 14, 15, 16)] == [False, True, True, False, False]
    assert not any(inj.fault_cause_present(1, c) for c in range(30))
    assert not any(inj.fault_cause_present(3, c) for c in range(30))


# =====================================================================================
# sim_bus/devices: object names an SDO client browsing the object dictionary sees
# =====================================================================================

#: CiA 301 / 402 object names, as the shipped EDS files spell them (the standards' names)
CIA_NAMES = {
    (0x1000, 0): "Device type",
    (0x1001, 0): "Error register",
    (0x1017, 0): "Producer heartbeat time",
    (0x1016, 0): "Highest sub-index supported",
    (0x1016, 1): "Consumer heartbeat time",
    (0x1018, 0): "Highest sub-index supported",
    (0x1018, 1): "Vendor-ID",
    (0x1018, 2): "Product code",
    (0x1018, 3): "Revision number",
    (0x1018, 4): "Serial number",
    (0x6040, 0): "Controlword",
    (0x6041, 0): "Statusword",
    (0x603F, 0): "Error code",
    (0x6060, 0): "Modes of operation",
    (0x6061, 0): "Modes of operation display",
    (0x6064, 0): "Position actual value",
    (0x6071, 0): "Target torque",
    (0x6072, 0): "Max torque",
    (0x6076, 0): "Motor rated torque",
    (0x6077, 0): "Torque actual value",
    (0x608F, 1): "Encoder increments",
    (0x608F, 2): "Motor revolutions",
    (0x6091, 1): "Motor revolutions",
    (0x6091, 2): "Shaft revolutions",
    (0x6502, 0): "Supported drive modes",
}
#: CiA 301 PDO parameter names: communication (0x1400 RPDO, 0x1800 TPDO) and mapping
PDO_NAMES = {
    **{
        k: v
        for c, pdo in ((0x1400, "RPDO"), (0x1800, "TPDO"))
        for k, v in (
            ((c, 0), "Highest sub-index supported"),
            ((c, 1), f"COB-ID used by {pdo}"),
            ((c, 2), "Transmission type"),
        )
    },
    **{(m, 0): "Number of mapped application objects in PDO" for m in (0x1600, 0x1A00)},
    **{(m, i): f"Application object {i}" for m in (0x1600, 0x1A00) for i in range(1, 9)},
}
# regression pin: manufacturer-specific objects of the load cell (0x2000-0x2002)
CELL_NAMES = {(0x2000, 0): "Force", (0x2001, 0): "Counter", (0x2002, 0): "Status"}


def _names(dev, keys) -> dict:
    od = dev.store.object_dictionary
    return {k: od.get_variable(*k).name for k in keys}


def test_the_drive_names_its_cia_objects_by_their_standard_names():
    names = {**CIA_NAMES, **PDO_NAMES}
    assert _names(EmulatedDrive(DRIVE, serial=1), names) == names


def test_the_load_cell_names_its_objects():
    cell_keys = ((0x1000, 0), (0x1001, 0), (0x1017, 0), *((0x1018, s) for s in range(5)))
    names = {
        **{k: CIA_NAMES[k] for k in cell_keys},
        **{k: v for k, v in PDO_NAMES.items() if k[0] in (0x1800, 0x1A00)},
        **CELL_NAMES,
    }
    cell = EmulatedLoadCell(CELL, serial=1)
    assert _names(cell, names) == names
    assert not cell.store.has(0x1400, 1) and not cell.store.has(0x6040, 0)


#: load cell objects: (index, sub, bytes, writable, value after power-on)
CELL_OBJECTS = [
    (0x1000, 0, 4, False, 0x00000194),
    (0x1017, 0, 2, True, 0),
    (0x1800, 1, 4, True, 0x18C),
    (0x1800, 2, 1, True, 1),
    (0x1A00, 0, 1, True, 1),
    (0x1A00, 1, 4, True, 0x20000020),
    (0x1A00, 2, 4, True, 0),
    (0x2000, 0, 4, False, 0),
    (0x2001, 0, 1, False, 0),
    (0x2002, 0, 1, False, 0),
]


@pytest.mark.parametrize("index, sub, size, writable, value", CELL_OBJECTS)
def test_each_load_cell_object_uploads_with_its_size_and_is_writable_only_if_meant_to(
    index, sub, size, writable, value
):
    """The cell's force, counter and status are read-only INTEGER32 / UNSIGNED8 /
    UNSIGNED8; its heartbeat and PDO parameters are writable (mapping entries with the
    PDO disabled)."""
    cell = EmulatedLoadCell(CELL, serial=1)
    cell.store[0x2000, 0], cell.store[0x2001, 0], cell.store[0x2002, 0] = -7, 200, 2
    if index == 0x2000:
        value = -7 & 0xFFFFFFFF
    elif index in (0x2001, 0x2002):
        value = {0x2001: 200, 0x2002: 2}[index]
    data = _upload(cell, index, sub)
    assert len(data) == size and int.from_bytes(data, "little") == value
    raw = data
    if not writable:
        assert _abort_code(_download, cell, index, sub, raw) == ABORT_READ_ONLY
        return
    if index == 0x1A00:
        _w32(cell, 0x1800, 1, COB_INVALID | 0x18C)
        if sub:
            _w8(cell, 0x1A00, 0, 0)
            raw = raw if value else struct.pack("<I", 0x20010008)
    _download(cell, index, sub, raw)
    assert _upload(cell, index, sub) == raw


def test_a_frozen_load_cell_sets_exactly_the_frozen_bit_on_an_ok_status():
    """Status 0 (ok) before the freeze: 0x02 (drivers.pdo.CELL_FROZEN) during it, not 0x03
    (which would also say overload, CELL_OVERLOAD = 0x01)."""
    cell = _cell_with_project_mapping()
    cell.sample(0.5)
    cell.frozen = True
    cell.sample(0.7)
    assert cell.store[0x2002, 0] == master_pdo.CELL_FROZEN == 0x02
    assert cell.tpdo.pack() == bytes.fromhex("32000000" + "01" + "02")


def test_a_pdo_mapping_record_has_exactly_8_entries():
    """Sub-indices 1 … 8 exist (0x1600:8 reads 0), 0x1600:9 and 0x1A00:9 abort 0x06090011."""
    drive = EmulatedDrive(DRIVE, serial=1)
    assert _u32(drive, 0x1600, 8) == 0 and _u32(drive, 0x1A00, 8) == 0
    assert _abort_code(_upload, drive, 0x1600, 9) == ABORT_SUBINDEX
    assert _abort_code(_upload, drive, 0x1A00, 9) == ABORT_SUBINDEX


@pytest.mark.parametrize(
    ("force", "status"), [(50.0, 0x00), (50.0001, 0x01), (-50.0, 0x00), (-50.0001, 0x01), (0.0, 0x00)]
)
def test_the_load_cell_reports_overload_beyond_its_rated_force(force, status):
    """Status bit 0x01 (docs/bus.md) when |F| exceeds rated_force (default 50 N); the value
    itself is still sent."""
    cell = EmulatedLoadCell(CELL, serial=1)
    assert CELL.rated_force == 50.0
    cell.sample(force)
    assert cell.store.values[0x2002, 0] == status
    assert cell.store.values[0x2000, 0] == round(force / 0.01)
