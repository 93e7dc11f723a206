"""Emulated CANopen devices: a CiA 402 drive and the load cell.

Each device's object dictionary is imported from its EDS (the file ``config/bus.yaml``
names, :meth:`drivers.bus_config.BusConfig.eds_for`) into an
:class:`~sim_bus.object_store.ObjectStore` served over SDO: objects, data types, access
types, limits (0x6072: 0-3000 ‰ in the shipped EDS) and power-on values are the EDS's.
What the device reports about itself — identity 0x1018 (the serial number is set per
device after the import), device type 0x1000, supported drive modes 0x6502, motor rated
torque 0x6076, encoder resolution 0x608F, gear ratio 0x6091 — is therefore the EDS's too,
and the drive's physics follows it (counts per radian from 0x608F × 0x6091, N m per ‰
from 0x6076 × 0x6091): an EDS that disagrees with ``bus.yaml`` gives a device that
bring-up refuses.

Each device has a PDO configuration that the master programs through the standard
objects (0x1400/0x1600 for the RPDO, 0x1800/0x1A00 for the TPDO) following CiA 301's
procedure (disable the PDO with bit 31 of its COB-ID, set the mapping count to 0, write
the entries, write the count, enable), and the device-side state it needs. The emulator
(:mod:`sim_bus.emulator`) moves frames and time; the devices decide what the frames mean.

Factory defaults (the EDS's DefaultValues) differ from the project's layout on purpose (a
vendor default of controlword + target torque in RPDO1, statusword + position in TPDO1),
so that bring-up has to program the mapping for the loop to work. Dummy mapping is
offered for the dummy objects the EDS declares in ``[DummyUsage]``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from operator import itemgetter
from pathlib import Path

from canopen.objectdictionary import INTEGER8, INTEGER16, INTEGER32
from canopen.sdo.exceptions import SdoAbortedError

from drivers import cia402 as ds
from drivers.bus_config import DriveConfig, LoadCellConfig, load_eds, resolve_eds
from hpfc_base.schema import NO_VALUE, ConfigError
from sim_bus.ds402_device import Ds402Device
from sim_bus.object_store import (
    ABORT_CANNOT_MAP,
    ABORT_PDO_LENGTH,
    ABORT_RANGE,
    ABORT_STATE,
    FIRST_OBJECT_INDEX,
    ObjectStore,
)

COB_INVALID = 1 << 31
EMCY_RPDO_TIMEOUT = 0x8250
EMCY_HEARTBEAT = 0x8130
EMCY_INJECTED = 0x5000  #: "device hardware" — a fault raised by a scenario

ERROR_REGISTER = 0x1001  #: CiA 301 error register; bit 0: generic error (any fault)

#: the device types the shipped EDS files declare (tests/drivers/test_eds.py checks them)
DRIVE_DEVICE_TYPE = 0x00020192  #: CiA 402, servo drive
LOAD_CELL_DEVICE_TYPE = 0x00000194  #: CiA 404 measuring device

_SIGNED = {INTEGER8, INTEGER16, INTEGER32}
_CODES = {
    (8, True): "b",
    (16, True): "h",
    (32, True): "i",
    (8, False): "B",
    (16, False): "H",
    (32, False): "I",
}

# the keys of the value table the cyclic path reads and writes
_STATUSWORD = (ds.STATUSWORD, 0)
_ERROR_CODE = (ds.ERROR_CODE, 0)
_ERROR_REGISTER = (ERROR_REGISTER, 0)
_MODES_DISPLAY = (ds.MODES_DISPLAY, 0)
_MAX_TORQUE = (ds.MAX_TORQUE, 0)
_TARGET_TORQUE = (ds.TARGET_TORQUE, 0)
_TORQUE_ACTUAL = (ds.TORQUE_ACTUAL, 0)
_POSITION_ACTUAL = (ds.POSITION_ACTUAL, 0)
_CONTROLWORD = (ds.CONTROLWORD, 0)
_FORCE, _COUNTER, _CELL_STATUS = (0x2000, 0), (0x2001, 0), (0x2002, 0)

_PDO_OBJECTS = [(c, s) for c in (0x1400, 0x1800) for s in (1, 2)] + [
    (m, s) for m in (0x1600, 0x1A00) for s in range(9)
]
#: the objects the emulated drive works with; an EDS without one of them is refused
DRIVE_NEEDS = [
    (ds.DEVICE_TYPE, 0),
    (ERROR_REGISTER, 0),
    *((ds.IDENTITY, s) for s in range(1, 5)),
    (ds.PRODUCER_HEARTBEAT, 0),
    (ds.CONSUMER_HEARTBEAT, 1),
    *_PDO_OBJECTS,
    *(
        (i, 0)
        for i in (
            ds.ERROR_CODE,
            ds.CONTROLWORD,
            ds.STATUSWORD,
            ds.MODES_OF_OPERATION,
            ds.MODES_DISPLAY,
            ds.POSITION_ACTUAL,
            ds.TARGET_TORQUE,
            ds.MAX_TORQUE,
            ds.RATED_TORQUE,
            ds.TORQUE_ACTUAL,
        )
    ),
]
LOAD_CELL_NEEDS = [
    (ds.DEVICE_TYPE, 0),
    *((ds.IDENTITY, s) for s in range(1, 5)),
    (ds.PRODUCER_HEARTBEAT, 0),
    *(k for k in _PDO_OBJECTS if k[0] in (0x1800, 0x1A00)),
    (0x2000, 0),
    (0x2001, 0),
    (0x2002, 0),
]


def _store_from_eds(
    eds: Path, node_id: int, serial: int, needs: list[tuple[int, int]], kind: str
) -> ObjectStore:
    """The device's store from its EDS, with its own serial number in 0x1018:4."""
    store = ObjectStore.from_od(load_eds(eds, node_id), node_id)
    missing = [f"0x{i:04X}:{s:02X}" for i, s in needs if not store.has(i, s)]
    if missing:
        raise ConfigError(
            str(eds),
            NO_VALUE,
            f"an EDS that declares every object the emulated {kind} serves",
            f"lacks {', '.join(missing)}",
        )
    store[ds.IDENTITY, 4] = serial
    return store


class PdoChannel:
    """One PDO's communication and mapping parameters, and the codec they imply."""

    _struct: struct.Struct  #: set by _rebuild, from __init__ on
    objects: tuple[tuple[int, int], ...]  #: the mapped objects, dummies left out
    maps_controlword: bool  #: 0x6040 is one of :attr:`objects`
    #: the mapped objects' values from the value table, as a tuple
    _values_of: Callable[[dict[tuple[int, int], object]], tuple]

    def __init__(self, store: ObjectStore, comm: int, mapping: int):
        self.store, self.comm, self.mapping = store, comm, mapping
        self._values = store.values  # the table itself: read on every cycle
        self._cob_key = (comm, 1)
        self.receives = comm < 0x1800  #: an RPDO (0x1400-0x15FF), not a TPDO (0x1800-0x19FF)
        store.on_write(comm, 1, self._on_cob_id)
        store.on_write(mapping, 0, self._on_count)
        for i in range(1, 9):
            store.on_write(mapping, i, self._on_entry)
        factory = self._entries(store[mapping, 0])
        for e in factory:
            index, sub, bits = e >> 16, (e >> 8) & 0xFF, e & 0xFF
            if index < FIRST_OBJECT_INDEX:
                known = store.dummy_bits(index)
            else:
                known = store.bits(index, sub) if store.has(index, sub) else None
            if known != bits:
                raise ConfigError(
                    f"node {store.node_id}: the EDS's factory mapping 0x{mapping:04X}",
                    f"0x{e:08X}",
                    "an entry that maps an object of the EDS with that length",
                    "maps no such object",
                )
        self._rebuild(factory)

    @property
    def cob_id(self) -> int:
        return self._values[self._cob_key] & 0x7FF  # type: ignore[operator]

    @property
    def enabled(self) -> bool:
        return not self._values[self._cob_key] & COB_INVALID  # type: ignore[operator]

    def takes(self, cob: int) -> bool:
        """Enabled, and on COB-ID ``cob`` (:attr:`enabled` and :attr:`cob_id` in one read)."""
        v: int = self._values[self._cob_key]  # type: ignore[assignment]
        return not v & COB_INVALID and v & 0x7FF == cob

    def sends_on(self) -> int | None:
        """The COB-ID if the PDO is enabled, else None (one read of 0x1800:1)."""
        v: int = self._values[self._cob_key]  # type: ignore[assignment]
        return None if v & COB_INVALID else v & 0x7FF

    def _on_cob_id(self, value: int) -> None:
        if self.enabled and not value & COB_INVALID and (value & 0x7FF) != self.cob_id:
            raise SdoAbortedError(ABORT_RANGE)  # change the COB-ID only while disabled

    def _on_entry(self, value: int) -> None:
        if self.enabled or self.store[self.mapping, 0] != 0:
            raise SdoAbortedError(ABORT_STATE)
        index, sub, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
        if index < FIRST_OBJECT_INDEX:  # a dummy: only those the EDS declares, with their length
            if bits != self.store.dummy_bits(index):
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
            if index < FIRST_OBJECT_INDEX:  # dummy
                fmt += "x" * (bits // 8)
            else:
                signed = self.store.data_type(index, sub) in _SIGNED
                fmt += _CODES[bits, signed]
                objs.append((index, sub))
        self._struct = struct.Struct(fmt)
        self.objects = tuple(objs)
        self.maps_controlword = (ds.CONTROLWORD, 0) in self.objects
        #: the one object mapped (a shared RPDO's slot, the dummies aside), or None
        self._only = objs[0] if len(objs) == 1 else None
        if len(objs) == 1:  # itemgetter of one key gives the value, not a 1-tuple
            key = objs[0]
            self._values_of = lambda v: (v[key],)
        else:
            self._values_of = itemgetter(*objs) if objs else (lambda v: ())

    @property
    def size(self) -> int:
        return self._struct.size

    def pack(self) -> bytes:
        return self._struct.pack(*self._values_of(self._values))

    def unpack_into_store(self, data: bytes) -> bool:
        """Write an RPDO's values into the mapped objects; False if the length is wrong."""
        st = self._struct
        if len(data) != st.size:
            return False
        only = self._only
        if only is not None:
            (self._values[only],) = st.unpack(data)
        else:
            self._values.update(zip(self.objects, st.unpack(data), strict=True))
        return True


class EmulatedDrive:
    """A CiA 402 drive in cyclic synchronous torque mode (0x6060 = 10), from its EDS."""

    def __init__(self, cfg: DriveConfig, serial: int, eds: str | Path | None = None):
        """``eds``: the drive's EDS (default: ``cfg.eds``, relative to the config dir if not
        absolute); ``serial``: its serial number (0x1018:4)."""
        self.cfg = cfg
        n = cfg.node_id
        self.eds = resolve_eds(cfg.eds if eds is None else eds)
        self.store = _store_from_eds(self.eds, n, serial, DRIVE_NEEDS, "drive")
        self._values = self.store.values  # the value table itself, for the cyclic path
        self.rpdo = PdoChannel(self.store, 0x1400, 0x1600)
        self.tpdo = PdoChannel(self.store, 0x1800, 0x1A00)
        self.sm = Ds402Device()
        self.store.on_write(ds.CONTROLWORD, 0, self._on_controlword)
        self.store.on_write(ds.MODES_OF_OPERATION, 0, self._on_mode)
        s = self.store
        #: this emulated drive implements CST only, and only if its EDS says it supports it
        self.cst_supported = s.has(ds.SUPPORTED_MODES, 0) and bool(s[ds.SUPPORTED_MODES, 0] & ds.MODE_BIT_CST)
        counts = self._ratio(ds.ENCODER_RESOLUTION, cfg.encoder_counts_per_motor_rev)
        gear = self._ratio(ds.GEAR_RATIO, cfg.gear_ratio)
        #: joint torque [N m] of one ‰ of 0x6071, from the drive's own 0x6076 and gear
        self.joint_torque_per_permille = s[ds.RATED_TORQUE, 0] * 1e-3 * gear / 1000.0
        self.applied_permille = 0
        self.rpdo_age = 0  #: SYNC cycles since the last RPDO
        self._counts_per_rad = counts * gear / (2.0 * math.pi)
        self._sync_statusword()

    def _ratio(self, index: int, fallback: float) -> float:
        """sub 1 / sub 2 of 0x608F or 0x6091; ``fallback`` (bus.yaml's value) when the EDS
        does not declare the object or sub 2 is 0 (bring-up refuses such a drive)."""
        s = self.store
        if s.has(index, 1) and s.has(index, 2) and s[index, 2]:
            return s[index, 1] / s[index, 2]
        return fallback

    def _on_controlword(self, cw: int) -> None:
        self.sm.on_controlword(cw)
        self._sync_statusword()

    def _on_mode(self, mode: int) -> None:
        if mode != ds.MODE_CST or not self.cst_supported:
            raise SdoAbortedError(ABORT_RANGE)  # this emulated drive only does CST
        self.store[ds.MODES_DISPLAY, 0] = mode

    def _sync_statusword(self) -> None:
        v = self._values
        v[_STATUSWORD] = self.sm.statusword
        v[_ERROR_CODE] = code = self.sm.fault_code
        v[_ERROR_REGISTER] = 1 if code else 0

    def receive_rpdo(self, data: bytes) -> bool:
        rpdo = self.rpdo
        ok = rpdo.unpack_into_store(data)
        if ok:
            self.rpdo_age = 0
            if rpdo.maps_controlword:
                self._on_controlword(self._values[_CONTROLWORD])  # type: ignore[arg-type]
        return ok

    def latch(self) -> int:
        """At SYNC: the target received since the last SYNC becomes the applied torque,
        clamped at 0x6072; zero unless operation is enabled."""
        v = self._values
        if not self.sm.torque_enabled or v[_MODES_DISPLAY] != ds.MODE_CST:
            applied = 0
        else:
            lim: int = v[_MAX_TORQUE]  # type: ignore[assignment]
            target: int = v[_TARGET_TORQUE]  # type: ignore[assignment]
            applied = max(-lim, min(lim, target))
        self.applied_permille = v[_TORQUE_ACTUAL] = applied
        return applied

    def joint_torque(self) -> float:
        return self.applied_permille * self.joint_torque_per_permille

    def sample(self, q: float) -> None:
        """At SYNC: position actual (encoder quantisation), statusword, error code and
        error register."""
        v = self._values
        v[_POSITION_ACTUAL] = round(q * self._counts_per_rad)
        sm = self.sm
        v[_STATUSWORD] = sm.statusword
        v[_ERROR_CODE] = code = sm.fault_code
        v[_ERROR_REGISTER] = 1 if code else 0


class EmulatedLoadCell:
    """A one-axis load cell from its EDS: force INTEGER32 in counts, a counter and a
    status byte."""

    def __init__(self, cfg: LoadCellConfig, serial: int, eds: str | Path | None = None):
        self.cfg = cfg
        self.eds = resolve_eds(cfg.eds if eds is None else eds)
        self.store = _store_from_eds(self.eds, cfg.node_id, serial, LOAD_CELL_NEEDS, "load cell")
        self._values = self.store.values  # the value table itself, for the cyclic path
        self.tpdo = PdoChannel(self.store, 0x1800, 0x1A00)
        self.frozen = False

    def sample(self, force: float) -> None:
        v = self._values
        if self.frozen:
            v[_CELL_STATUS] |= 0x02  # type: ignore[operator]
            return
        cfg = self.cfg
        counts = round(force / cfg.newton_per_count)
        v[_FORCE] = max(-(2**31), min(2**31 - 1, counts))
        v[_COUNTER] = (v[_COUNTER] + 1) & 0xFF  # type: ignore[operator]
        v[_CELL_STATUS] = 0x01 if abs(force) > cfg.rated_force else 0  # overload (docs/bus.md)
