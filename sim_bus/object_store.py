"""A device's object dictionary with values, served over SDO by canopen's ``SdoServer``.

The object dictionary is built in code with canopen's ``ObjectDictionary`` types, so
that values are encoded as CANopen encodes them; the SDO protocol (expedited and
segmented, abort codes) is canopen's. What the store adds: per-object write hooks that
validate a value (and may refuse it with an SDO abort code) and react to it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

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

WriteHook = Callable[[int], None]


@dataclass(frozen=True)
class Entry:
    index: int
    subindex: int
    name: str
    data_type: int
    access: str = "rw"  # "ro", "rw", "wo", "const"
    default: int = 0


class ObjectStore:
    """Values of a device's objects; ``get_data``/``set_data`` as canopen's server expects."""

    def __init__(self, node_id: int, entries: list[Entry]):
        self.node_id = node_id
        self.object_dictionary = od.ObjectDictionary()
        self.object_dictionary.node_id = node_id
        self._values: dict[tuple[int, int], int] = {}
        self._vars: dict[tuple[int, int], od.ODVariable] = {}
        self._hooks: dict[tuple[int, int], WriteHook] = {}
        records: dict[int, od.ODRecord] = {}
        for e in entries:
            var = od.ODVariable(e.name, e.index, e.subindex)
            var.data_type = e.data_type
            var.access_type = e.access
            var.default = e.default
            if e.subindex == 0 and not any(x.index == e.index and x.subindex > 0 for x in entries):
                self.object_dictionary.add_object(var)
            else:
                rec = records.get(e.index)
                if rec is None:
                    rec = records[e.index] = od.ODRecord(e.name, e.index)
                    self.object_dictionary.add_object(rec)
                rec.add_member(var)
            self._vars[e.index, e.subindex] = var
            self._values[e.index, e.subindex] = e.default
        self.sdo = SdoServer(0x600 + node_id, 0x580 + node_id, self)

    # --- the interface canopen's SdoServer calls ----------------------------------------
    def _var(self, index: int, subindex: int) -> od.ODVariable:
        var = self._vars.get((index, subindex))
        if var is None:
            raise SdoAbortedError(ABORT_SUBINDEX if index in self.object_dictionary else ABORT_NOT_IN_OD)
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
        if 8 * len(data) != len(var):
            raise SdoAbortedError(ABORT_LENGTH)
        value = var.decode_raw(bytes(data))
        hook = self._hooks.get((index, subindex))
        if hook is not None:
            hook(value)  # may raise SdoAbortedError: then nothing is stored
        self._values[index, subindex] = value

    # --- the device's own side -----------------------------------------------------------
    def on_write(self, index: int, subindex: int, hook: WriteHook) -> None:
        self._hooks[index, subindex] = hook

    def __getitem__(self, key: tuple[int, int]) -> int:
        return self._values[key]

    def __setitem__(self, key: tuple[int, int], value: int) -> None:
        """Set a value from the device side (no hook, no access check)."""
        self._var(*key)
        self._values[key] = value

    @property
    def values(self) -> dict[tuple[int, int], int]:
        """The value table itself, for the device's cyclic hot path (no checks)."""
        return self._values

    def data_type(self, index: int, subindex: int) -> int:
        return self._var(index, subindex).data_type

    def has(self, index: int, subindex: int = 0) -> bool:
        return (index, subindex) in self._vars

    def bits(self, index: int, subindex: int) -> int:
        return len(self._var(index, subindex))
