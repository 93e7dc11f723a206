"""Bus configuration (``config/bus.yaml``): interface, node ids, COB-IDs, PDO layout and
the scaling of each joint. The mapping is data: the codec in :mod:`drivers.pdo` and the
emulator both read it from here."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from hpfc_base.paths import default_config_dir
from hpfc_base.schema import ConfigError, choice, load_yaml, number, text, vector

#: Frames of the CANopen predefined connection set, by function.
TPDO1_BASE, RPDO1_BASE, SDO_TX_BASE, SDO_RX_BASE, HEARTBEAT_BASE, EMCY_BASE = (
    0x180,
    0x200,
    0x580,
    0x600,
    0x700,
    0x080,
)


@dataclass(frozen=True)
class DriveConfig:
    node_id: int = number(ge=1, le=127)
    encoder_counts_per_motor_rev: int = number(ge=1, le=2**24)
    gear_ratio: float = number(gt=0.0, le=10_000.0)
    motor_rated_torque_mnm: int = number(ge=1, le=10_000_000, doc="0x6076 [mN m at the motor]")
    max_torque_permille: int = number(ge=1, le=32767, doc="0x6072 [per mille of rated]")

    @property
    def counts_per_rad(self) -> float:
        """Encoder counts per radian of the joint."""
        return self.encoder_counts_per_motor_rev * self.gear_ratio / (2.0 * math.pi)

    @property
    def joint_torque_per_permille(self) -> float:
        """Joint torque [N m] of one per mille of 0x6071 (ideal gear)."""
        return self.motor_rated_torque_mnm * 1e-3 * self.gear_ratio / 1000.0

    @property
    def max_joint_torque(self) -> float:
        return self.max_torque_permille * self.joint_torque_per_permille

    @property
    def tpdo_cob_id(self) -> int:
        return TPDO1_BASE + self.node_id


@dataclass(frozen=True)
class LoadCellConfig:
    node_id: int = number(ge=1, le=127)
    newton_per_count: float = number(gt=0.0, le=1.0)
    rated_force: float = number(
        gt=0.0, le=1e5, default=50.0, doc="|F| beyond this: the cell's status says overload (bit 0x01) [N]"
    )

    @property
    def tpdo_cob_id(self) -> int:
        return TPDO1_BASE + self.node_id


@dataclass(frozen=True)
class BusConfig:
    interface: str = choice("virtual", "socketcan", "udp_multicast")
    channel: str = text(doc="virtual: any name; socketcan: can0, vcan0")
    bitrate: int = number(ge=10_000, le=1_000_000)
    master_node_id: int = number(ge=1, le=127)
    sync_cob_id: int = number(ge=1, le=0x7FF)
    heartbeat_period_ms: int = number(ge=1, le=65535)
    heartbeat_misses: int = number(ge=1, le=100)
    rpdo_timeout_cycles: int = number(ge=1, le=10_000)
    rpdo_layout: str = choice("shared", "per_drive")
    shared_rpdo_cob_id: int = number(ge=1, le=0x7FF)
    drives: tuple[DriveConfig, ...] = vector(3, doc="q1, q2, q3")
    load_cell: LoadCellConfig

    def __post_init__(self) -> None:
        ids = [d.node_id for d in self.drives] + [self.load_cell.node_id, self.master_node_id]
        if len(set(ids)) != len(ids):
            raise ConfigError(
                "drives", ids, "distinct node ids for drives, load cell and master", "repeats a node id"
            )
        owners: dict[int, str] = {}

        def claim(cob: int, what: str) -> None:
            if cob in owners:
                raise ConfigError(what, hex(cob), f"a COB-ID not already used by {owners[cob]}", "collides")
            owners[cob] = what

        claim(self.sync_cob_id, "sync_cob_id")
        for cob in sorted(set(self.rpdo_cob_ids())):
            claim(cob, "shared_rpdo_cob_id" if self.rpdo_layout == "shared" else f"RPDO {hex(cob)}")
        claim(HEARTBEAT_BASE + self.master_node_id, "master heartbeat")
        functions = (
            (TPDO1_BASE, "TPDO1"),
            (SDO_TX_BASE, "SDO tx"),
            (SDO_RX_BASE, "SDO rx"),
            (HEARTBEAT_BASE, "heartbeat"),
            (EMCY_BASE, "EMCY"),
        )
        for n in (*(d.node_id for d in self.drives), self.load_cell.node_id):
            for base, name in functions:
                claim(base + n, f"{name} of node {n}")

    def rpdo_cob_ids(self) -> tuple[int, int, int]:
        """RPDO COB-ID of each drive (the same one for all in the shared layout)."""
        if self.rpdo_layout == "shared":
            return (self.shared_rpdo_cob_id,) * 3  # type: ignore[return-value]
        return tuple(RPDO1_BASE + d.node_id for d in self.drives)  # type: ignore[return-value]


def load_bus(path: str | Path | None = None) -> BusConfig:
    return load_yaml(path or default_config_dir() / "bus.yaml", BusConfig)
