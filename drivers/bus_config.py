"""Bus configuration (``config/bus.yaml``): interface, node ids, COB-IDs, PDO layout, the
scaling of each joint and the EDS (CiA 306 electronic data sheet) of each device. The
mapping is data: the codec in :mod:`drivers.pdo` and the emulator both read it from here.

Each drive and the load cell name their EDS (``eds: eds/hds_servo_144.eds``), relative to
the directory of ``bus.yaml``; :func:`load_bus` makes the paths absolute and parses each
file once, so that a missing or unparsable EDS is a :class:`ConfigError` naming the key
and the path at load time, not at bring-up. :func:`load_eds` is the one EDS reader of the
project (the master's remote nodes, the emulated devices, ``drivers.bus_info``)."""

from __future__ import annotations

import copy
import dataclasses
import math
import threading
from dataclasses import dataclass
from pathlib import Path

import canopen
from canopen import objectdictionary as od

from hpfc_base.paths import default_config_dir
from hpfc_base.schema import NO_VALUE, ConfigError, choice, load_yaml, number, text, vector

#: Frames of the CANopen predefined connection set, by function.
TPDO1_BASE, RPDO1_BASE, SDO_TX_BASE, SDO_RX_BASE, HEARTBEAT_BASE, EMCY_BASE = (
    0x180,
    0x200,
    0x580,
    0x600,
    0x700,
    0x080,
)


#: the python-can interfaces the project opens (drivers.bus_open)
INTERFACES = ("virtual", "socketcan", "udp_multicast")


@dataclass(frozen=True)
class DriveConfig:
    node_id: int = number(ge=1, le=127)
    encoder_counts_per_motor_rev: int = number(ge=1, le=2**24)
    gear_ratio: float = number(gt=0.0, le=10_000.0)
    motor_rated_torque_mnm: int = number(ge=1, le=10_000_000, doc="0x6076 [mN m at the motor]")
    max_torque_permille: int = number(ge=1, le=32767, doc="0x6072 [per mille of rated]")
    eds: str = text(doc="the drive's EDS file, relative to the directory of bus.yaml (or absolute)")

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
    eds: str = text(doc="the load cell's EDS file, relative to the directory of bus.yaml (or absolute)")
    rated_force: float = number(
        gt=0.0, le=1e5, default=50.0, doc="|F| beyond this: the cell's status says overload (bit 0x01) [N]"
    )

    @property
    def tpdo_cob_id(self) -> int:
        return TPDO1_BASE + self.node_id


@dataclass(frozen=True)
class BusConfig:
    interface: str = choice(*INTERFACES)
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

    def eds_for(self, node_id: int) -> Path:
        """The EDS file of drive or load cell ``node_id`` (absolute once :func:`load_bus`
        loaded the config; a relative one is taken relative to the config dir)."""
        for dev in (*self.drives, self.load_cell):
            if dev.node_id == node_id:
                return resolve_eds(dev.eds)
        ids = ", ".join(str(d.node_id) for d in (*self.drives, self.load_cell))
        raise ConfigError(
            "node_id",
            node_id,
            f"the node id of a drive or the load cell in bus.yaml: one of {ids}",
            "has no EDS",
        )


EDS_ACCEPTED = "an EDS file (CiA 306), relative to the directory of bus.yaml or absolute"


def resolve_eds(eds: str | Path, base: Path | None = None) -> Path:
    """``eds`` as an absolute path: relative ones are taken relative to ``base`` (the
    directory of bus.yaml), by default the config dir."""
    p = Path(eds)
    return p if p.is_absolute() else ((base or default_config_dir()) / p).absolute()


_eds_cache: dict[tuple[str, int, int, int | None], od.ObjectDictionary] = {}
_eds_lock = threading.Lock()


def load_eds(path: str | Path, node_id: int | None = None) -> od.ObjectDictionary:
    """The object dictionary of EDS ``path`` (``canopen.import_od``), with the
    ``$NODEID`` defaults resolved for ``node_id`` and ``od.node_id`` set. Each call gets
    its own copy (a parse is cached per file version and node id: parsing takes tens of
    ms, copying a few).

    Raises :class:`ConfigError` naming the file when it cannot be read or parsed, or
    lacks what the project relies on: ``[DeviceInfo]`` VendorNumber and ProductNumber
    (bring-up checks the identity against them) and 0x1000 with a DefaultValue."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as e:
        raise ConfigError(str(p), NO_VALUE, EDS_ACCEPTED, f"cannot be read ({e.strerror or e})") from None
    if p.is_dir():
        raise ConfigError(str(p), NO_VALUE, EDS_ACCEPTED, "is a directory")
    key = (str(p.absolute()), st.st_mtime_ns, st.st_size, node_id)
    with _eds_lock:
        cached = _eds_cache.get(key)
    if cached is None:
        cached = _parse_eds(p, node_id)
        with _eds_lock:
            _eds_cache[key] = cached
    return copy.deepcopy(cached)


def _parse_eds(p: Path, node_id: int | None) -> od.ObjectDictionary:
    try:
        dictionary = canopen.import_od(str(p), node_id)
    except Exception as e:  # configparser, int() and canopen errors alike: the file is bad
        why = " ".join(str(e).split()) or type(e).__name__
        raise ConfigError(str(p), NO_VALUE, EDS_ACCEPTED, f"is not a readable EDS ({why})") from None
    info = dictionary.device_information
    missing = [
        k
        for k, v in (("VendorNumber", info.vendor_number), ("ProductNumber", info.product_number))
        if v is None
    ]
    if missing:
        raise ConfigError(str(p), NO_VALUE, EDS_ACCEPTED, f"has no [DeviceInfo] {' or '.join(missing)}")
    device_type = dictionary.get_variable(0x1000)
    if device_type is None or device_type.default is None:
        raise ConfigError(str(p), NO_VALUE, EDS_ACCEPTED, "has no device type 0x1000 with a DefaultValue")
    dictionary.node_id = node_id
    return dictionary


def _checked_eds(key: str, eds: str, base: Path, node_id: int) -> str:
    """The absolute path of ``eds`` after loading it once; a ConfigError names ``key``."""
    path = resolve_eds(eds, base)
    try:
        load_eds(path, node_id)
    except ConfigError as e:
        raise ConfigError(key, eds, EDS_ACCEPTED, f"names {path}, which {e.problem}") from None
    return str(path)


def load_bus(path: str | Path | None = None) -> BusConfig:
    """``bus.yaml`` (default: the config dir's), with every EDS path made absolute
    (relative to the file's directory) and each EDS checked to load."""
    p = Path(path) if path else default_config_dir() / "bus.yaml"
    cfg = load_yaml(p, BusConfig)
    base = p.absolute().parent
    drives = tuple(
        dataclasses.replace(d, eds=_checked_eds(f"{p.name}: drives[{i}].eds", d.eds, base, d.node_id))
        for i, d in enumerate(cfg.drives)
    )
    cell = cfg.load_cell
    cell = dataclasses.replace(
        cell, eds=_checked_eds(f"{p.name}: load_cell.eds", cell.eds, base, cell.node_id)
    )
    return dataclasses.replace(cfg, drives=drives, load_cell=cell)
