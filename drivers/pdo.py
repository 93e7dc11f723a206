"""PDO layouts as data, and their codecs.

One table describes each process-data object (index, subindex, size, signedness). A
:class:`PdoLayout` is a COB-ID plus a list of mapped objects; it computes the mapping
entries a master writes to 0x16xx / 0x1Axx and a ``struct`` codec for the frame. The
master and the emulated devices use the same layouts, built from ``config/bus.yaml`` by
:func:`layouts_for`.

Default layout (``rpdo_layout: shared``), per 1 ms cycle:

| frame | COB-ID | DLC | content |
|---|---|---|---|
| SYNC | 0x080 | 0 | |
| RPDO (shared) | 0x200 | 6 | target torque 0x6071 of drives 1, 2, 3 (INTEGER16 each) |
| TPDO1 drive n | 0x180 + n | 8 | statusword 0x6041, position actual 0x6064, torque actual 0x6077 |
| TPDO1 load cell | 0x18A | 6 | force 0x2000 (INT32), counter 0x2001 (UINT8), status 0x2002 (UINT8) |

In the shared RPDO each drive maps the whole 6-byte frame, with 0x6071 in its own slot
and the dummy object 0x0003 (INTEGER16) in the two others: the drive must support dummy
mapping (CiA 301 §7.4.7.1) and RPDO COB-IDs shared between nodes. ``per_drive`` uses
one 2-byte RPDO per drive at 0x200 + node id instead.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from drivers.bus_config import BusConfig
from drivers.cia402 import POSITION_ACTUAL, STATUSWORD, TARGET_TORQUE, TORQUE_ACTUAL


@dataclass(frozen=True, slots=True)
class MappedObject:
    name: str
    index: int
    subindex: int
    bits: int
    signed: bool

    @property
    def entry(self) -> int:
        """The 32-bit mapping entry: index << 16 | subindex << 8 | bit length."""
        return (self.index << 16) | (self.subindex << 8) | self.bits

    @property
    def is_dummy(self) -> bool:
        return self.index < 0x0020

    @property
    def code(self) -> str:
        if self.is_dummy:
            return "x" * (self.bits // 8)
        return {8: "b", 16: "h", 32: "i"}[self.bits] if self.signed else {8: "B", 16: "H", 32: "I"}[self.bits]


STATUS = MappedObject("statusword", STATUSWORD, 0, 16, False)
POSITION = MappedObject("position_actual", POSITION_ACTUAL, 0, 32, True)
TORQUE_ACT = MappedObject("torque_actual", TORQUE_ACTUAL, 0, 16, True)
TORQUE_TARGET = MappedObject("target_torque", TARGET_TORQUE, 0, 16, True)
DUMMY16 = MappedObject("dummy_int16", 0x0003, 0, 16, True)
FORCE = MappedObject("force", 0x2000, 0, 32, True)
COUNTER = MappedObject("counter", 0x2001, 0, 8, False)
CELL_STATUS = MappedObject("status", 0x2002, 0, 8, False)

#: load-cell status bits
CELL_OK, CELL_OVERLOAD, CELL_FROZEN = 0x00, 0x01, 0x02


@dataclass(frozen=True)
class PdoLayout:
    cob_id: int
    objects: tuple[MappedObject, ...]

    def __post_init__(self) -> None:
        if sum(o.bits for o in self.objects) > 64:
            raise ValueError(f"PDO 0x{self.cob_id:03X} maps more than 64 bits")

    @property
    def struct(self) -> struct.Struct:
        return struct.Struct("<" + "".join(o.code for o in self.objects))

    @property
    def dlc(self) -> int:
        return sum(o.bits for o in self.objects) // 8

    @property
    def values(self) -> tuple[MappedObject, ...]:
        """The mapped objects that carry a value (dummies left out), in frame order."""
        return tuple(o for o in self.objects if not o.is_dummy)

    def pack(self, *values: int) -> bytes:
        return self.struct.pack(*values)

    def unpack(self, data: bytes) -> tuple[int, ...]:
        return self.struct.unpack(data)


def drive_tpdo(node_id: int) -> PdoLayout:
    return PdoLayout(0x180 + node_id, (STATUS, POSITION, TORQUE_ACT))


def load_cell_tpdo(node_id: int) -> PdoLayout:
    return PdoLayout(0x180 + node_id, (FORCE, COUNTER, CELL_STATUS))


@dataclass(frozen=True)
class BusLayouts:
    """Every PDO of the configured bus."""

    drive_rpdo: tuple[PdoLayout, PdoLayout, PdoLayout]  #: as each drive maps it
    drive_tpdo: tuple[PdoLayout, PdoLayout, PdoLayout]
    load_cell_tpdo: PdoLayout
    shared: bool
    #: the shared frame as the master writes it: the three target torques in joint order
    shared_frame: PdoLayout | None = None


def layouts_for(bus: BusConfig) -> BusLayouts:
    cobs = bus.rpdo_cob_ids()
    if bus.rpdo_layout == "shared":
        rpdo = tuple(
            PdoLayout(cobs[i], tuple(TORQUE_TARGET if j == i else DUMMY16 for j in range(3)))
            for i in range(3)
        )
    else:
        rpdo = tuple(PdoLayout(cobs[i], (TORQUE_TARGET,)) for i in range(3))
    shared = bus.rpdo_layout == "shared"
    return BusLayouts(
        drive_rpdo=rpdo,  # type: ignore[arg-type]
        drive_tpdo=tuple(drive_tpdo(d.node_id) for d in bus.drives),  # type: ignore[arg-type]
        load_cell_tpdo=load_cell_tpdo(bus.load_cell.node_id),
        shared=shared,
        shared_frame=PdoLayout(bus.shared_rpdo_cob_id, (TORQUE_TARGET,) * 3) if shared else None,
    )


def encode_torques(layouts: BusLayouts, permille: tuple[int, int, int]) -> list[tuple[int, bytes]]:
    """RPDO frames (COB-ID, data) carrying the three target torques [per mille]."""
    if layouts.shared_frame is not None:
        return [(layouts.shared_frame.cob_id, layouts.shared_frame.struct.pack(*permille))]
    return [(lay.cob_id, lay.struct.pack(p)) for lay, p in zip(layouts.drive_rpdo, permille, strict=True)]
