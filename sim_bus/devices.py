"""Emulated CANopen devices: a CiA 402 drive and the load cell.

Each device has an :class:`~sim_bus.object_store.ObjectStore` served over SDO, a PDO
configuration that the master programs through the standard objects (0x1400/0x1600 for
the RPDO, 0x1800/0x1A00 for the TPDO) following CiA 301's procedure (disable the PDO
with bit 31 of its COB-ID, set the mapping count to 0, write the entries, write the
count, enable), and the device-side state it needs. The emulator (:mod:`sim_bus.emulator`)
moves frames and time; the devices decide what the frames mean.

Factory defaults differ from the project's layout on purpose (a vendor default of
controlword + target torque in RPDO1, statusword + position in TPDO1), so that bring-up
has to program the mapping for the loop to work.
"""

from __future__ import annotations

import struct

from canopen.objectdictionary import INTEGER8, INTEGER16, INTEGER32, UNSIGNED8, UNSIGNED16, UNSIGNED32
from canopen.sdo.exceptions import SdoAbortedError

from drivers import cia402 as ds
from drivers.bus_config import DriveConfig, LoadCellConfig
from sim_bus.ds402_device import Ds402Device
from sim_bus.object_store import (
    ABORT_CANNOT_MAP,
    ABORT_PDO_LENGTH,
    ABORT_RANGE,
    ABORT_STATE,
    Entry,
    ObjectStore,
)

COB_INVALID = 1 << 31
EMCY_RPDO_TIMEOUT = 0x8250
EMCY_HEARTBEAT = 0x8130
EMCY_INJECTED = 0x5000  #: "device hardware" — a fault raised by a scenario
VENDOR_ID = 0x000004D2

_DUMMIES = {0x0002: 8, 0x0003: 16, 0x0004: 32, 0x0005: 8, 0x0006: 16, 0x0007: 32}
_SIGNED = {INTEGER8, INTEGER16, INTEGER32}
_CODES = {
    (8, True): "b",
    (16, True): "h",
    (32, True): "i",
    (8, False): "B",
    (16, False): "H",
    (32, False): "I",
}


def _comm_and_mapping(comm: int, mapping: int, cob_id: int, entries: list[int], name: str) -> list[Entry]:
    out = [
        Entry(comm, 1, f"{name} COB-ID", UNSIGNED32, "rw", cob_id),
        Entry(comm, 2, f"{name} transmission type", UNSIGNED8, "rw", 1),
        Entry(mapping, 0, f"{name} mapped objects", UNSIGNED8, "rw", len(entries)),
    ]
    out += [
        Entry(
            mapping, i + 1, f"{name} entry {i + 1}", UNSIGNED32, "rw", entries[i] if i < len(entries) else 0
        )
        for i in range(8)
    ]
    return out


class PdoChannel:
    """One PDO's communication and mapping parameters, and the codec they imply."""

    _struct: struct.Struct  #: set by _rebuild, from __init__ on
    objects: tuple[tuple[int, int], ...]  #: the mapped objects, dummies left out

    def __init__(self, store: ObjectStore, comm: int, mapping: int):
        self.store, self.comm, self.mapping = store, comm, mapping
        self.receives = comm < 0x1800  #: an RPDO (0x1400-0x15FF), not a TPDO (0x1800-0x19FF)
        store.on_write(comm, 1, self._on_cob_id)
        store.on_write(mapping, 0, self._on_count)
        for i in range(1, 9):
            store.on_write(mapping, i, self._on_entry)
        self._rebuild(self._entries(store[mapping, 0]))

    @property
    def cob_id(self) -> int:
        return self.store[self.comm, 1] & 0x7FF

    @property
    def enabled(self) -> bool:
        return not self.store[self.comm, 1] & COB_INVALID

    def _on_cob_id(self, value: int) -> None:
        if self.enabled and not value & COB_INVALID and (value & 0x7FF) != self.cob_id:
            raise SdoAbortedError(ABORT_RANGE)  # change the COB-ID only while disabled

    def _on_entry(self, value: int) -> None:
        if self.enabled or self.store[self.mapping, 0] != 0:
            raise SdoAbortedError(ABORT_STATE)
        index, sub, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
        if index in _DUMMIES:
            if bits != _DUMMIES[index]:
                raise SdoAbortedError(ABORT_CANNOT_MAP)
        elif not self.store.has(index, sub) or self.store.bits(index, sub) != bits:
            raise SdoAbortedError(ABORT_CANNOT_MAP)
        elif self.receives and not self.store.object_dictionary.get_variable(index, sub).writable:
            raise SdoAbortedError(ABORT_CANNOT_MAP)  # an RPDO writes its objects: read-only ones refused

    def _on_count(self, n: int) -> None:
        if self.enabled:
            raise SdoAbortedError(ABORT_STATE)
        if n > 8:
            raise SdoAbortedError(ABORT_RANGE)
        entries = self._entries(n)
        if sum(e & 0xFF for e in entries) > 64:
            raise SdoAbortedError(ABORT_PDO_LENGTH)
        self._rebuild(entries)

    def _entries(self, n: int) -> list[int]:
        """The first ``n`` mapping entries (sub-indices 1 … n)."""
        return [self.store[self.mapping, i + 1] for i in range(n)]

    def _rebuild(self, entries: list[int]) -> None:
        fmt, objs = "<", []
        for e in entries:
            index, sub, bits = e >> 16, (e >> 8) & 0xFF, e & 0xFF
            if index in _DUMMIES:
                fmt += "x" * (bits // 8)
            else:
                signed = self.store.data_type(index, sub) in _SIGNED
                fmt += _CODES[bits, signed]
                objs.append((index, sub))
        self._struct = struct.Struct(fmt)
        self.objects = tuple(objs)

    @property
    def size(self) -> int:
        return self._struct.size

    def pack(self) -> bytes:
        v = self.store.values
        return self._struct.pack(*[v[o] for o in self.objects])

    def unpack_into_store(self, data: bytes) -> bool:
        """Write an RPDO's values into the mapped objects; False if the length is wrong."""
        if len(data) != self._struct.size:
            return False
        values = self.store.values
        for obj, v in zip(self.objects, self._struct.unpack(data), strict=True):
            values[obj] = v
        return True


def _identity(product: int, serial: int) -> list[Entry]:
    return [
        Entry(ds.IDENTITY, 0, "identity count", UNSIGNED8, "const", 4),
        Entry(ds.IDENTITY, 1, "vendor id", UNSIGNED32, "const", VENDOR_ID),
        Entry(ds.IDENTITY, 2, "product code", UNSIGNED32, "const", product),
        Entry(ds.IDENTITY, 3, "revision", UNSIGNED32, "const", 0x00010000),
        Entry(ds.IDENTITY, 4, "serial", UNSIGNED32, "const", serial),
    ]


DRIVE_DEVICE_TYPE = 0x00020192  #: CiA 402, servo drive
LOAD_CELL_DEVICE_TYPE = 0x00000194  #: CiA 404 measuring device
DRIVE_PRODUCT, LOAD_CELL_PRODUCT = 0x00000402, 0x00000404


class EmulatedDrive:
    """A CiA 402 drive in cyclic synchronous torque mode (0x6060 = 10)."""

    def __init__(self, cfg: DriveConfig, serial: int):
        self.cfg = cfg
        n = cfg.node_id
        rated_mnm = cfg.motor_rated_torque_mnm
        entries = [
            Entry(ds.DEVICE_TYPE, 0, "device type", UNSIGNED32, "const", DRIVE_DEVICE_TYPE),
            *_identity(DRIVE_PRODUCT, serial),
            Entry(ds.PRODUCER_HEARTBEAT, 0, "producer heartbeat time", UNSIGNED16, "rw"),
            Entry(ds.CONSUMER_HEARTBEAT, 0, "consumer heartbeat count", UNSIGNED8, "const", 1),
            Entry(ds.CONSUMER_HEARTBEAT, 1, "consumer heartbeat time", UNSIGNED32, "rw"),
            *_comm_and_mapping(0x1400, 0x1600, 0x200 + n, [0x60400010, 0x60710010], "RPDO1"),
            *_comm_and_mapping(0x1800, 0x1A00, 0x180 + n, [0x60410010, 0x60640020], "TPDO1"),
            Entry(ds.CONTROLWORD, 0, "controlword", UNSIGNED16, "rw"),
            Entry(ds.STATUSWORD, 0, "statusword", UNSIGNED16, "ro"),
            Entry(ds.ERROR_CODE, 0, "error code", UNSIGNED16, "ro"),  # CiA 402: the active fault's code
            Entry(ds.MODES_OF_OPERATION, 0, "modes of operation", INTEGER8, "rw"),
            Entry(ds.MODES_DISPLAY, 0, "modes of operation display", INTEGER8, "ro"),
            Entry(ds.POSITION_ACTUAL, 0, "position actual value", INTEGER32, "ro"),
            Entry(ds.TARGET_TORQUE, 0, "target torque", INTEGER16, "rw"),
            Entry(ds.MAX_TORQUE, 0, "max torque", UNSIGNED16, "rw", 1000),
            Entry(ds.RATED_TORQUE, 0, "motor rated torque", UNSIGNED32, "ro", rated_mnm),
            Entry(ds.TORQUE_ACTUAL, 0, "torque actual value", INTEGER16, "ro"),
        ]
        self.store = ObjectStore(n, entries)
        self.rpdo = PdoChannel(self.store, 0x1400, 0x1600)
        self.tpdo = PdoChannel(self.store, 0x1800, 0x1A00)
        self.sm = Ds402Device()
        self.store.on_write(ds.CONTROLWORD, 0, self._on_controlword)
        self.store.on_write(ds.MODES_OF_OPERATION, 0, self._on_mode)
        self.store.on_write(ds.MAX_TORQUE, 0, self._on_max_torque)
        self.applied_permille = 0
        self.rpdo_age = 0  #: SYNC cycles since the last RPDO
        self._counts_per_rad = cfg.counts_per_rad
        self._sync_statusword()

    def _on_controlword(self, cw: int) -> None:
        self.sm.on_controlword(cw)
        self._sync_statusword()

    def _on_mode(self, mode: int) -> None:
        if mode != ds.MODE_CST:
            raise SdoAbortedError(ABORT_RANGE)  # this emulated drive only does CST
        self.store[ds.MODES_DISPLAY, 0] = mode

    def _on_max_torque(self, v: int) -> None:
        if v > 3000:
            raise SdoAbortedError(ABORT_RANGE)

    def _sync_statusword(self) -> None:
        self.store[ds.STATUSWORD, 0] = self.sm.statusword
        self.store[ds.ERROR_CODE, 0] = self.sm.fault_code

    def receive_rpdo(self, data: bytes) -> bool:
        ok = self.rpdo.unpack_into_store(data)
        if ok:
            self.rpdo_age = 0
            if (ds.CONTROLWORD, 0) in self.rpdo.objects:
                self._on_controlword(self.store[ds.CONTROLWORD, 0])
        return ok

    def latch(self) -> int:
        """At SYNC: the target received since the last SYNC becomes the applied torque,
        clamped at 0x6072; zero unless operation is enabled."""
        v = self.store.values
        if not self.sm.torque_enabled or v[ds.MODES_DISPLAY, 0] != ds.MODE_CST:
            self.applied_permille = 0
        else:
            lim = v[ds.MAX_TORQUE, 0]
            self.applied_permille = max(-lim, min(lim, v[ds.TARGET_TORQUE, 0]))
        v[ds.TORQUE_ACTUAL, 0] = self.applied_permille
        return self.applied_permille

    def joint_torque(self) -> float:
        return self.applied_permille * self.cfg.joint_torque_per_permille

    def sample(self, q: float) -> None:
        """At SYNC: position actual (encoder quantisation) and statusword."""
        v = self.store.values
        v[ds.POSITION_ACTUAL, 0] = round(q * self._counts_per_rad)
        v[ds.STATUSWORD, 0] = self.sm.statusword
        v[ds.ERROR_CODE, 0] = self.sm.fault_code


class EmulatedLoadCell:
    """A one-axis load cell: force INTEGER32 in counts, a counter and a status byte."""

    def __init__(self, cfg: LoadCellConfig, serial: int):
        self.cfg = cfg
        entries = [
            Entry(ds.DEVICE_TYPE, 0, "device type", UNSIGNED32, "const", LOAD_CELL_DEVICE_TYPE),
            *_identity(LOAD_CELL_PRODUCT, serial),
            Entry(ds.PRODUCER_HEARTBEAT, 0, "producer heartbeat time", UNSIGNED16, "rw"),
            *_comm_and_mapping(0x1800, 0x1A00, 0x180 + cfg.node_id, [0x20000020], "TPDO1"),
            Entry(0x2000, 0, "force", INTEGER32, "ro"),
            Entry(0x2001, 0, "counter", UNSIGNED8, "ro"),
            Entry(0x2002, 0, "status", UNSIGNED8, "ro"),
        ]
        self.store = ObjectStore(cfg.node_id, entries)
        self.tpdo = PdoChannel(self.store, 0x1800, 0x1A00)
        self.frozen = False

    def sample(self, force: float) -> None:
        v = self.store.values
        if self.frozen:
            v[0x2002, 0] |= 0x02
            return
        counts = round(force / self.cfg.newton_per_count)
        v[0x2000, 0] = max(-(2**31), min(2**31 - 1, counts))
        v[0x2001, 0] = (v[0x2001, 0] + 1) & 0xFF
        v[0x2002, 0] = 0x01 if abs(force) > self.cfg.rated_force else 0  # overload (docs/bus.md)
