"""Bring-up of the drives and the load cell over NMT and SDO (canopen's SDO client).

Sequence (each step checked; a failure raises :class:`BringUpError` naming the node, the
object and the abort code or the timeout):

1. NMT *enter pre-operational* to all nodes.
2. Each drive: device type 0x1000 (profile 402), identity 0x1018, rated torque 0x6076
   against ``bus.yaml``, mode of operation 0x6060 = 10 (CST) read back through 0x6061,
   max torque 0x6072, RPDO1 and TPDO1 mapping and COB-IDs (CiA 301 procedure: disable,
   count 0, entries, count, enable; transmission type 1 = every SYNC), producer heartbeat
   0x1017, consumer heartbeat 0x1016 on the master.
3. The load cell: device type (profile 404), identity, TPDO1 mapping, heartbeat.
4. NMT *start* to all nodes.
5. Each drive through the CiA 402 state machine to *operation enabled* with controlword
   writes, each step checked in the statusword. A drive in *fault* is not reset here:
   fault reset is an explicit operator action (:func:`fault_reset`).

During bring-up a ``can.Notifier`` is the bus's one reader (canopen's SDO client needs
responses dispatched while it waits); :func:`bring_up` stops it before returning, so that
the cyclic path (:mod:`drivers.arm_io`) is then the only reader.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass

import can
import canopen
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from drivers import cia402 as ds
from drivers.bus_config import BusConfig
from drivers.pdo import BusLayouts, PdoLayout, layouts_for

log = logging.getLogger(__name__)

DRIVE_PROFILE, LOAD_CELL_PROFILE = 402, 404
COB_INVALID = 1 << 31


class BringUpError(RuntimeError):
    """Bring-up failed; the message names the node, the object and the cause."""

    def __init__(self, node_id: int, what: str, cause: str):
        self.node_id, self.what, self.cause = node_id, what, cause
        super().__init__(f"node {node_id}: {what}: {cause}")


@dataclass(frozen=True)
class Identity:
    vendor_id: int
    product_code: int
    revision: int
    serial: int


@dataclass(frozen=True)
class BringUpReport:
    identities: dict[int, Identity]
    rated_torque_mnm: dict[int, int]


class SdoPort:
    """SDO access to one node with errors that name the node and the object."""

    def __init__(self, network: canopen.Network, node_id: int, timeout: float):
        self.node_id = node_id
        self.node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
        network.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = timeout

    def _fail(self, index: int, sub: int, e: Exception) -> BringUpError:
        what = f"object 0x{index:04X}:{sub:02X}"
        if isinstance(e, SdoAbortedError):
            text = SdoAbortedError.CODES.get(e.code, "unknown abort code")
            return BringUpError(self.node_id, what, f"SDO abort 0x{e.code:08X} ({text})")
        return BringUpError(self.node_id, what, f"no SDO response ({e}): is the node on the bus?")

    def read(self, index: int, sub: int, fmt: str) -> int:
        try:
            data = self.node.sdo.upload(index, sub)
        except (SdoAbortedError, SdoCommunicationError) as e:
            raise self._fail(index, sub, e) from None
        size = struct.calcsize("<" + fmt)
        if len(data) != size:
            raise BringUpError(
                self.node_id, f"object 0x{index:04X}:{sub:02X}", f"{len(data)} bytes, expected {size}"
            )
        return struct.unpack("<" + fmt, data)[0]

    def write(self, index: int, sub: int, fmt: str, value: int) -> None:
        try:
            self.node.sdo.download(index, sub, struct.pack("<" + fmt, value))
        except (SdoAbortedError, SdoCommunicationError) as e:
            raise self._fail(index, sub, e) from None


def _program_pdo(port: SdoPort, comm: int, mapping: int, layout: PdoLayout) -> None:
    port.write(comm, 1, "I", layout.cob_id | COB_INVALID)
    port.write(mapping, 0, "B", 0)
    for i, obj in enumerate(layout.objects):
        port.write(mapping, i + 1, "I", obj.entry)
    port.write(mapping, 0, "B", len(layout.objects))
    port.write(comm, 2, "B", 1)  # synchronous, every SYNC
    port.write(comm, 1, "I", layout.cob_id)


def _check_profile(port: SdoPort, profile: int) -> Identity:
    dt = port.read(ds.DEVICE_TYPE, 0, "I")
    if dt & 0xFFFF != profile:
        raise BringUpError(port.node_id, "device type 0x1000", f"profile {dt & 0xFFFF}, expected {profile}")
    return Identity(*(port.read(ds.IDENTITY, i, "I") for i in range(1, 5)))


def enable_drive(port: SdoPort, max_steps: int = 6) -> ds.State:
    """Walk the CiA 402 state machine to *operation enabled*; never resets a fault."""
    for _ in range(max_steps):
        sw = port.read(ds.STATUSWORD, 0, "H")
        state = ds.decode_statusword(sw)
        if state == ds.State.OPERATION_ENABLED:
            return state
        if state in (ds.State.FAULT, ds.State.FAULT_REACTION_ACTIVE, None):
            raise BringUpError(
                port.node_id,
                "statusword 0x6041",
                f"0x{sw:04X} ({state.value if state else 'undefined'}); "
                "clear the cause and send a fault reset",
            )
        cw = ds.next_command_to_enable(state)
        assert cw is not None
        port.write(ds.CONTROLWORD, 0, "H", cw)
    raise BringUpError(port.node_id, "statusword 0x6041", "did not reach operation enabled")


def fault_reset(port: SdoPort) -> ds.State | None:
    """A rising edge on controlword bit 7 (0 then 0x80); returns the state after it."""
    port.write(ds.CONTROLWORD, 0, "H", 0x0000)
    port.write(ds.CONTROLWORD, 0, "H", ds.CW_FAULT_RESET)
    return ds.decode_statusword(port.read(ds.STATUSWORD, 0, "H"))


class Master:
    """The controller PC's CANopen side for bring-up and acyclic access."""

    def __init__(self, bus: can.BusABC, cfg: BusConfig, sdo_timeout: float = 0.3):
        self.bus, self.cfg = bus, cfg
        self.layouts: BusLayouts = layouts_for(cfg)
        self.network = canopen.Network(bus)
        self.ports = {
            n: SdoPort(self.network, n, sdo_timeout)
            for n in [d.node_id for d in cfg.drives] + [cfg.load_cell.node_id]
        }
        self._notifier: can.Notifier | None = None

    def __enter__(self) -> Master:
        self._notifier = can.Notifier(self.bus, self.network.listeners, timeout=0.01)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None

    def nmt(self, command: int, node: int = 0) -> None:
        self.bus.send(can.Message(arbitration_id=0x000, data=bytes([command, node]), is_extended_id=False))

    def bring_up(self) -> BringUpReport:
        cfg, lay = self.cfg, self.layouts
        hb = cfg.heartbeat_period_ms
        consumer = (cfg.master_node_id << 16) | min(0xFFFF, hb * cfg.heartbeat_misses)
        self.nmt(0x80)
        identities, rated = {}, {}
        for i, d in enumerate(cfg.drives):
            port = self.ports[d.node_id]
            identities[d.node_id] = _check_profile(port, DRIVE_PROFILE)
            rated[d.node_id] = port.read(ds.RATED_TORQUE, 0, "I")
            want = d.motor_rated_torque_mnm
            if rated[d.node_id] != want:
                raise BringUpError(
                    d.node_id, "rated torque 0x6076", f"{rated[d.node_id]} mN m, bus.yaml says {want} mN m"
                )
            port.write(ds.MODES_OF_OPERATION, 0, "b", ds.MODE_CST)
            mode = port.read(ds.MODES_DISPLAY, 0, "b")
            if mode != ds.MODE_CST:
                raise BringUpError(
                    d.node_id, "modes of operation display 0x6061", f"{mode}, expected 10 (CST)"
                )
            port.write(ds.MAX_TORQUE, 0, "H", d.max_torque_permille)
            _program_pdo(port, 0x1400, 0x1600, lay.drive_rpdo[i])
            _program_pdo(port, 0x1800, 0x1A00, lay.drive_tpdo[i])
            port.write(ds.PRODUCER_HEARTBEAT, 0, "H", hb)
            port.write(ds.CONSUMER_HEARTBEAT, 1, "I", consumer)
        cell = self.ports[cfg.load_cell.node_id]
        identities[cfg.load_cell.node_id] = _check_profile(cell, LOAD_CELL_PROFILE)
        _program_pdo(cell, 0x1800, 0x1A00, lay.load_cell_tpdo)
        cell.write(ds.PRODUCER_HEARTBEAT, 0, "H", hb)
        self.nmt(0x01)
        for d in cfg.drives:
            enable_drive(self.ports[d.node_id])
        log.info("bring-up done: %d drives in operation enabled, load cell started", len(cfg.drives))
        return BringUpReport(identities, rated)
