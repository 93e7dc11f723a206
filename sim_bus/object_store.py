"""A device's object dictionary with values, served over SDO by canopen's ``SdoServer``.

The dictionary is canopen's ``ObjectDictionary``, imported from the device's EDS (the
file ``config/bus.yaml`` names; :meth:`ObjectStore.from_od`), so that the emulated device
has exactly the objects, data types, access types, limits and power-on values (a DCF's
ParameterValue, else the DefaultValue) that its EDS promises. Values are encoded as
CANopen encodes them; the SDO protocol (expedited and segmented, abort codes) is
canopen's. What the store adds: the EDS's LowLimit/HighLimit checked on every SDO
download, and per-object write hooks that validate a value (and may refuse it with an SDO
abort code) and react to it.

The data-type entries 0x0001-0x001F are not objects to read or write: those the EDS
declares in ``[DummyUsage]`` are the dummy objects an RPDO may map (:meth:`dummy_bits`),
and an SDO access to any of them aborts "object does not exist".
"""

from __future__ import annotations

from collections.abc import Callable

from canopen import objectdictionary as od
from canopen.sdo.exceptions import SdoAbortedError
from canopen.sdo.server import SdoServer

ABORT_NOT_IN_OD = 0x06020000
ABORT_READ_ONLY = 0x06010002
ABORT_WRITE_ONLY = 0x06010001
ABORT_LENGTH = 0x06070010
ABORT_SUBINDEX = 0x06090011
ABORT_RANGE = 0x06090030
ABORT_CANNOT_MAP = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_STATE = 0x08000022  # "data cannot be transferred because of the present device state"
ABORT_GENERAL = 0x08000000

#: indices below this are data-type definitions (CiA 301), not objects
FIRST_OBJECT_INDEX = 0x1000

WriteHook = Callable[[int], None]
Value = int | float | str | bytes


def _zero(var: od.ODVariable) -> Value:
    if var.data_type in (od.VISIBLE_STRING, od.UNICODE_STRING):
        return ""
    if var.data_type in (od.OCTET_STRING, od.DOMAIN):
        return b""
    return 0.0 if var.data_type in od.FLOAT_TYPES else 0


def _power_on_value(var: od.ODVariable) -> Value:
    """ParameterValue (a DCF's configured value) if given, else DefaultValue, else zero."""
    for v in (var.value, var.default):
        if v is not None:
            return v
    return _zero(var)


def _members(obj: od.ODVariable | od.ODRecord | od.ODArray) -> list[od.ODVariable]:
    if isinstance(obj, od.ODVariable):
        return [obj]
    return [obj.subindices[s] for s in sorted(obj.subindices)]


class ObjectStore:
    """Values of a device's objects; ``get_data``/``set_data`` as canopen's server expects."""

    def __init__(self, node_id: int, object_dictionary: od.ObjectDictionary):
        self.node_id = node_id
        self.object_dictionary = object_dictionary
        object_dictionary.node_id = node_id
        self._values: dict[tuple[int, int], Value] = {}
        self._vars: dict[tuple[int, int], od.ODVariable] = {}
        self._hooks: dict[tuple[int, int], WriteHook] = {}
        self._dummies: dict[int, int] = {}
        for obj in object_dictionary.values():
            if obj.index < FIRST_OBJECT_INDEX:
                if isinstance(obj, od.ODVariable) and obj.data_type in od.ODVariable.STRUCT_TYPES:
                    self._dummies[obj.index] = len(obj)
                continue
            for var in _members(obj):
                self._vars[var.index, var.subindex] = var
                self._values[var.index, var.subindex] = _power_on_value(var)
        self.sdo = SdoServer(0x600 + node_id, 0x580 + node_id, self)

    @classmethod
    def from_od(cls, object_dictionary: od.ObjectDictionary, node_id: int | None = None) -> ObjectStore:
        """A store over an imported dictionary (``canopen.import_od(eds, node_id)``);
        ``node_id`` defaults to the dictionary's own."""
        n = object_dictionary.node_id if node_id is None else node_id
        if n is None:
            raise ValueError("ObjectStore.from_od: the dictionary has no node id; pass node_id (1-127)")
        return cls(n, object_dictionary)

    # --- the interface canopen's SdoServer calls ----------------------------------------
    def _var(self, index: int, subindex: int) -> od.ODVariable:
        var = self._vars.get((index, subindex))
        if var is None:
            known = index >= FIRST_OBJECT_INDEX and index in self.object_dictionary
            raise SdoAbortedError(ABORT_SUBINDEX if known else ABORT_NOT_IN_OD)
        return var

    def get_data(self, index: int, subindex: int, check_readable: bool = False) -> bytes:
        var = self._var(index, subindex)
        if check_readable and not var.readable:
            raise SdoAbortedError(ABORT_WRITE_ONLY)
        return var.encode_raw(self._values[index, subindex])

    def set_data(self, index: int, subindex: int, data: bytes, check_writable: bool = False) -> None:
        var = self._var(index, subindex)
        if check_writable and not var.writable:
            raise SdoAbortedError(ABORT_READ_ONLY)
        if var.data_type in od.ODVariable.STRUCT_TYPES and 8 * len(data) != len(var):
            raise SdoAbortedError(ABORT_LENGTH)
        value = var.decode_raw(bytes(data))
        if (var.min is not None and value < var.min) or (var.max is not None and value > var.max):
            raise SdoAbortedError(ABORT_RANGE)  # the EDS's LowLimit / HighLimit
        hook = self._hooks.get((index, subindex))
        if hook is not None:
            hook(value)  # may raise SdoAbortedError: then nothing is stored
        self._values[index, subindex] = value

    # --- the device's own side -----------------------------------------------------------
    def on_write(self, index: int, subindex: int, hook: WriteHook) -> None:
        self._hooks[index, subindex] = hook

    def __getitem__(self, key: tuple[int, int]) -> int:
        return self._values[key]  # type: ignore[return-value]

    def __setitem__(self, key: tuple[int, int], value: Value) -> None:
        """Set a value from the device side (no hook, no access check)."""
        self._var(*key)
        self._values[key] = value

    @property
    def values(self) -> dict[tuple[int, int], Value]:
        """The value table itself, for the device's cyclic hot path (no checks)."""
        return self._values

    def data_type(self, index: int, subindex: int) -> int:
        return self._var(index, subindex).data_type

    def has(self, index: int, subindex: int = 0) -> bool:
        return (index, subindex) in self._vars

    def bits(self, index: int, subindex: int) -> int:
        return len(self._var(index, subindex))

    def dummy_bits(self, index: int) -> int | None:
        """The length of dummy object ``index`` (0x0002 INTEGER8 … 0x0007 UNSIGNED32) if
        the device supports it in a PDO mapping (the EDS's ``[DummyUsage]``), else None."""
        return self._dummies.get(index)
