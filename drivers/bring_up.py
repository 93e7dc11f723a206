"""Bring-up of the drives and the load cell over NMT and SDO (canopen's SDO client).

Each node's remote object dictionary is its EDS (``bus.yaml`` names one per device,
:meth:`drivers.bus_config.BusConfig.eds_for`); what the device must be is checked against
that EDS and against ``bus.yaml``.

Sequence (each step checked; a failure raises :class:`BringUpError` naming the node, the
object and the abort code or the timeout):

1. NMT *enter pre-operational* to all nodes.
2. Each drive: device type 0x1000 (profile 402, and the EDS's DefaultValue), identity
   0x1018 (vendor id and product code against the EDS's ``[DeviceInfo]`` VendorNumber and
   ProductNumber; revision and serial number reported, not checked), supported drive modes
   0x6502 (bit 9, CST, must be set), rated torque 0x6076, position encoder resolution
   0x608F and gear ratio 0x6091 against ``bus.yaml`` (0x6091 only if the EDS declares it:
   a drive that does not know the gear mounted on its motor need not have the object; the
   check is then skipped and says so in :attr:`NodeReport.skipped`), mode of operation
   0x6060 = 10 (CST) read back through 0x6061, max torque 0x6072, RPDO1 and TPDO1 mapping
   and COB-IDs (CiA 301 procedure: disable, count 0, entries, count, enable; transmission
   type 1 = every SYNC), producer heartbeat 0x1017, consumer heartbeat 0x1016 on the
   master.
3. The load cell: device type (profile 404, and the EDS's), identity (against its EDS),
   TPDO1 mapping, heartbeat.
4. NMT *start* to all nodes.
5. Each drive's statusword: a drive found in *fault* is reset here only if its fault is
   one that the restart of a master explains (below); any other fault refuses the
   bring-up. All drives pass this step before any drive is enabled, so a refusal leaves
   none of them enabled (their brakes stay applied).
6. Each drive through the CiA 402 state machine to *operation enabled* with controlword
   writes, each step checked in the statusword. Enabling means no torque yet: torque is
   only commanded later by the loop, whose supervisor starts in *idle* (zero torque).

Drives in fault at bring-up. When the master process dies (``kill -9``, a
crash), the drives' watchdogs on the master fire: no more RPDOs (EMCY 0x8250, RPDO
timeout) and no more master heartbeat (0x8130). A restarted master finds them in *fault*
through no fault of theirs; refusing them would make ``Restart=on-failure`` loop. So for
a drive in *fault* bring-up reads the error code (CiA 402 object 0x603F; if the drive does
not serve it, the last EMCY this master received from the node — which only exists if the
fault happened while this master was listening) and:

* a code in :data:`RESTART_FAULT_CODES` (0x8130 heartbeat/life guard error, 0x8250 RPDO
  timeout): a fault-reset edge (:func:`fault_reset`), logged as "node N: fault 0x8250
  (RPDO timeout) from before this master started: reset", recorded in
  :attr:`BringUpReport.fault_resets`, and the bring-up goes on; if the drive stays in
  fault after the edge, the bring-up is refused (the cause is still there);
* any other code, or no code at all: :class:`BringUpError` naming the node, the code in
  hex and its meaning. Such a fault (hardware, temperature, voltage, a bus-off, ...) is
  for a person to look at the drive; bring-up does not clear it.

0x8100 (communication, generic) and 0x8140 (recovered from bus-off) are deliberately not
in the set: neither is something a dying master process causes (a process that stops
sending does not make other nodes' CAN controllers count errors), and a generic code says
nothing about the cause; wiring, termination or a babbling node are to be checked first.

During bring-up a ``can.Notifier`` is the bus's one reader (canopen's SDO client needs
responses dispatched while it waits); :func:`bring_up` stops it before returning, so that
the cyclic path (:mod:`drivers.arm_io`) is then the only reader.
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import can
import canopen
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from drivers import cia402 as ds
from drivers.bus_config import BusConfig, DriveConfig, load_eds
from drivers.cia301 import abort_text
from drivers.pdo import BusLayouts, PdoLayout, layouts_for

log = logging.getLogger(__name__)

DRIVE_PROFILE, LOAD_CELL_PROFILE = 402, 404
COB_INVALID = 1 << 31
#: relative tolerance of the gear-ratio check (bus.yaml's gear_ratio is a float)
GEAR_RATIO_RTOL = 1e-9

#: Error codes (0x603F / EMCY) of faults that the restart of a master explains: the drive's
#: own watchdogs on the master fired because the previous master process stopped. Bring-up
#: resets a drive in fault with one of these and refuses every other fault.
RESTART_FAULT_CODES: frozenset[int] = frozenset({0x8130, 0x8250})

#: CiA 301 emergency error codes (the values of CiA 402's 0x603F), for messages; looked up
#: exactly, then by sub-class (0xFF00), then by class (0xF000): see :func:`error_code_name`
ERROR_CODE_NAMES: dict[int, str] = {
    0x0000: "no error",
    0x1000: "generic error",
    0x2000: "current",
    0x2100: "current, device input side",
    0x2200: "current inside the device",
    0x2300: "current, device output side",
    0x2310: "continuous over-current",
    0x2320: "short circuit / earth leakage",
    0x3000: "voltage",
    0x3100: "mains voltage",
    0x3200: "voltage inside the device",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x3300: "output voltage",
    0x4000: "temperature",
    0x4100: "ambient temperature",
    0x4200: "device temperature",
    0x4300: "drive temperature",
    0x5000: "device hardware",
    0x6000: "device software",
    0x6100: "internal software",
    0x6200: "user software",
    0x6300: "data set",
    0x7000: "additional modules",
    0x7100: "power",
    0x7121: "motor blocked",
    0x7300: "sensor",
    0x8000: "monitoring",
    0x8100: "communication, generic",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "heartbeat / life guard error",
    0x8140: "recovered from bus-off",
    0x8150: "CAN-ID collision",
    0x8200: "protocol error",
    0x8210: "PDO not processed due to length error",
    0x8220: "PDO length exceeded",
    0x8240: "unexpected SYNC data length",
    0x8250: "RPDO timeout",
    0x8311: "excess torque",
    0x8611: "following error",
    0x9000: "external error",
    0xF000: "additional functions",
    0xFF00: "device specific",
}


def error_code_name(code: int) -> str:
    """The meaning of a CiA 301/402 error code: its own name, else its (sub-)class's."""
    for key in (code, code & 0xFF00, code & 0xF000):
        if key in ERROR_CODE_NAMES:
            return ERROR_CODE_NAMES[key]
    return "unknown code"


def _code_text(code: int) -> str:
    return f"0x{code:04X} ({error_code_name(code)})"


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
class NodeReport:
    """What bring-up read from one node and checked against its EDS and bus.yaml."""

    eds: Path  #: the EDS the node was checked against
    identity: Identity
    device_type: int  #: 0x1000
    supported_modes: int | None = None  #: 0x6502 (drives)
    encoder_resolution: tuple[int, int] | None = None  #: 0x608F: (increments, motor revolutions)
    gear_ratio: tuple[int, int] | None = None  #: 0x6091: (motor revolutions, shaft revolutions)
    #: checks not made, and why (e.g. "gear ratio 0x6091: not in the EDS, ...")
    skipped: tuple[str, ...] = ()


@dataclass(frozen=True)
class BringUpReport:
    identities: dict[int, Identity]
    rated_torque_mnm: dict[int, int]
    #: drives this bring-up found in fault and reset (node id -> error code); every other
    #: drive was found out of fault
    fault_resets: dict[int, int] = field(default_factory=dict)
    #: per node (drives and load cell): what was read
    nodes: dict[int, NodeReport] = field(default_factory=dict)


class SdoPort:
    """SDO access to one node with errors that name the node and the object."""

    def __init__(
        self,
        network: canopen.Network,
        node_id: int,
        timeout: float,
        object_dictionary: canopen.ObjectDictionary | None = None,
        eds: Path | None = None,
    ):
        """``object_dictionary``: the node's, from ``eds`` (empty if not given)."""
        self.node_id = node_id
        self.eds = eds
        self.node = canopen.RemoteNode(node_id, object_dictionary or canopen.ObjectDictionary())
        network.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = timeout
        #: the state of the last statusword read through :meth:`read_state` (None: never)
        self.last_state: ds.State | None = None

    def _fail(self, index: int, sub: int, e: Exception) -> BringUpError:
        what = f"object 0x{index:04X}:{sub:02X}"
        if isinstance(e, SdoAbortedError):
            return BringUpError(self.node_id, what, abort_text(e.code))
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

    def read_optional(self, index: int, sub: int, fmt: str) -> tuple[int | None, str]:
        """(value, "") or, if the node refuses the object with an SDO abort (an optional
        object it does not have), (None, why); no response still raises."""
        try:
            return self.read(index, sub, fmt), ""
        except BringUpError as e:
            if isinstance(e.__context__, SdoAbortedError):  # raised in read's except clause
                return None, e.cause
            raise

    def write(self, index: int, sub: int, fmt: str, value: int) -> None:
        try:
            self.node.sdo.download(index, sub, struct.pack("<" + fmt, value))
        except (SdoAbortedError, SdoCommunicationError) as e:
            raise self._fail(index, sub, e) from None

    def read_state(self) -> tuple[int, ds.State | None]:
        """Statusword 0x6041 and its state, remembered in :attr:`last_state`. A drive seen
        out of fault has no active EMCY any more: the EMCYs seen so far are forgotten,
        so that a later fault is never explained by an earlier one's code."""
        sw = self.read(ds.STATUSWORD, 0, "H")
        state = self.last_state = ds.decode_statusword(sw)
        if state not in (ds.State.FAULT, ds.State.FAULT_REACTION_ACTIVE):
            self.node.emcy.reset()
        return sw, state

    def fault_code(self) -> tuple[int | None, str]:
        """The error code of the drive's fault, and where it came from: 0x603F, else the
        last EMCY received from the node while this master listened; (None, why) if
        neither is known."""
        code, why = self.read_optional(ds.ERROR_CODE, 0, "H")
        if code:
            return code, "0x603F"
        why = f"0x603F: {why}" if code is None else "0x603F reads 0"
        active = self.node.emcy.active
        if active:
            return active[-1].code, f"its EMCY ({why})"
        return None, f"{why}; no EMCY received from it since this master started"


def _program_pdo(port: SdoPort, comm: int, mapping: int, layout: PdoLayout) -> None:
    port.write(comm, 1, "I", layout.cob_id | COB_INVALID)
    port.write(mapping, 0, "B", 0)  # pragma: no mutate (equivalent: "b" packs 0 the same)
    for i, obj in enumerate(layout.objects):
        port.write(mapping, i + 1, "I", obj.entry)
    port.write(mapping, 0, "B", len(layout.objects))  # pragma: no mutate (equivalent: count <= 64 < 128)
    # transmission type 1: synchronous, every SYNC
    port.write(comm, 2, "B", 1)  # pragma: no mutate (equivalent: "b" packs 1 the same)
    port.write(comm, 1, "I", layout.cob_id)  # pragma: no mutate (equivalent: an 11-bit COB-ID < 2**31)


def _eds_name(port: SdoPort) -> str:
    return f"its EDS {port.eds.name}" if port.eds else "its EDS"


def _check_profile(port: SdoPort, profile: int) -> tuple[Identity, int]:
    """Device type 0x1000 (the profile, then the EDS's value) and identity 0x1018 (vendor
    id and product code against the EDS's [DeviceInfo]): (identity, device type)."""
    dt = port.read(ds.DEVICE_TYPE, 0, "I")
    if dt & 0xFFFF != profile:
        raise BringUpError(port.node_id, "device type 0x1000", f"profile {dt & 0xFFFF}, expected {profile}")
    od = port.node.object_dictionary
    declared = od.get_variable(ds.DEVICE_TYPE)
    if declared is not None and declared.default is not None and dt != declared.default:
        raise BringUpError(
            port.node_id, "device type 0x1000", f"0x{dt:08X}, {_eds_name(port)} says 0x{declared.default:08X}"
        )
    identity = Identity(*(port.read(ds.IDENTITY, i, "I") for i in range(1, 5)))
    info = od.device_information
    for sub, what, got, want in (
        (1, "vendor id", identity.vendor_id, info.vendor_number),
        (2, "product code", identity.product_code, info.product_number),
    ):
        if want is not None and got != want:
            raise BringUpError(
                port.node_id,
                f"identity 0x1018:{sub:02X} ({what})",
                f"0x{got:08X}, {_eds_name(port)} says 0x{want:08X} ([DeviceInfo]): another device "
                "than the one bus.yaml names, or the wrong EDS",
            )
    log.info(
        "node %d: vendor 0x%08X product 0x%08X revision 0x%08X serial %d",
        port.node_id,
        identity.vendor_id,
        identity.product_code,
        identity.revision,
        identity.serial,
    )
    return identity, dt


def _check_drive(port: SdoPort, d: DriveConfig) -> NodeReport:
    """Bring-up step 2 for one drive up to the mode: 0x1000 and 0x1018 against the EDS,
    0x6502 has CST, 0x6076, 0x608F and 0x6091 against bus.yaml."""
    n = port.node_id
    identity, device_type = _check_profile(port, DRIVE_PROFILE)
    modes = port.read(ds.SUPPORTED_MODES, 0, "I")
    if not modes & ds.MODE_BIT_CST:
        raise BringUpError(
            n,
            "supported drive modes 0x6502",
            f"0x{modes:08X} has no bit 9 (cyclic synchronous torque): the loop needs CST",
        )
    rated = port.read(ds.RATED_TORQUE, 0, "I")
    if rated != d.motor_rated_torque_mnm:
        raise BringUpError(
            n, "rated torque 0x6076", f"{rated} mN m, bus.yaml says {d.motor_rated_torque_mnm} mN m"
        )
    increments, revs = (port.read(ds.ENCODER_RESOLUTION, s, "I") for s in (1, 2))
    if revs == 0 or increments != d.encoder_counts_per_motor_rev * revs:
        raise BringUpError(
            n,
            "position encoder resolution 0x608F",
            f"{increments} increments per {revs} motor revolution(s), bus.yaml says "
            f"{d.encoder_counts_per_motor_rev} (encoder_counts_per_motor_rev)",
        )
    gear: tuple[int, int] | None = None
    skipped: list[str] = []
    # asked of the drive whatever its EDS says: a drive that has 0x6091 with another ratio
    # would scale every torque and the clamp wrongly; only a drive that refuses the object
    # (an SDO abort: it does not have it) is taken on bus.yaml's word
    motor, why = port.read_optional(ds.GEAR_RATIO, 1, "I")
    if motor is None:
        skipped.append(f"gear ratio 0x6091: {why}; bus.yaml's gear_ratio {d.gear_ratio:g} unchecked")
        log.warning("node %d: %s", n, skipped[-1])
    else:
        shaft = port.read(ds.GEAR_RATIO, 2, "I")
        if shaft == 0 or not math.isclose(motor / shaft, d.gear_ratio, rel_tol=GEAR_RATIO_RTOL):
            raise BringUpError(
                n,
                "gear ratio 0x6091",
                f"{motor} motor revolutions per {shaft} shaft revolution(s), bus.yaml says "
                f"{d.gear_ratio:g} (gear_ratio)",
            )
        gear = (motor, shaft)
    return NodeReport(
        port.eds or Path(),
        identity,
        device_type,
        supported_modes=modes,
        encoder_resolution=(increments, revs),
        gear_ratio=gear,
        skipped=tuple(skipped),
    )


def enable_drive(port: SdoPort, max_steps: int = 6) -> ds.State:
    """Walk the CiA 402 state machine to *operation enabled*; never resets a fault."""
    for _ in range(max_steps):
        sw, state = port.read_state()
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
        port.write(ds.CONTROLWORD, 0, "H", cw)  # pragma: no mutate (equivalent: cw <= 0x000F)
    raise BringUpError(port.node_id, "statusword 0x6041", "did not reach operation enabled")


def fault_reset(port: SdoPort) -> ds.State | None:
    """A rising edge on controlword bit 7 (0 then 0x80); returns the state after it."""
    port.write(ds.CONTROLWORD, 0, "H", 0x0000)  # pragma: no mutate (equivalent: "h" packs 0 the same)
    port.write(ds.CONTROLWORD, 0, "H", ds.CW_FAULT_RESET)  # pragma: no mutate (equivalent: 0x0080 < 2**15)
    return port.read_state()[1]


def reset_restart_fault(port: SdoPort) -> int | None:
    """Bring-up step 5 for one drive: None if it is not in fault; the error code if it
    was in a fault of :data:`RESTART_FAULT_CODES` and the reset took it out; otherwise
    :class:`BringUpError` (a fault of another kind, an unknown code, a fault reaction
    still running, or a reset that did not clear the fault)."""
    sw, state = port.read_state()
    if state == ds.State.FAULT_REACTION_ACTIVE:
        raise BringUpError(
            port.node_id,
            "statusword 0x6041",
            f"0x{sw:04X} (fault reaction active): the drive is still reacting to a fault; "
            "try again once it is in fault",
        )
    if state != ds.State.FAULT:
        return None
    accepted = ", ".join(_code_text(c) for c in sorted(RESTART_FAULT_CODES))
    code, source = port.fault_code()
    if code is None:
        raise BringUpError(
            port.node_id,
            "statusword 0x6041",
            f"0x{sw:04X}: in fault with an unknown error code ({source}); bring-up resets only "
            f"communication faults that a master restart explains ({accepted}); "
            "check the drive and reset it there",
        )
    if code not in RESTART_FAULT_CODES:
        raise BringUpError(
            port.node_id,
            "statusword 0x6041",
            f"in fault with error code {_code_text(code)}; not a communication fault that a "
            f"master restart explains (bring-up resets only {accepted}); reset it at the drive "
            "after checking it (hpfc fault-reset after bring-up is not offered)",
        )
    after = fault_reset(port)
    if after in (ds.State.FAULT, ds.State.FAULT_REACTION_ACTIVE, None):
        raise BringUpError(
            port.node_id,
            "statusword 0x6041",
            f"fault {_code_text(code)} still there after a fault reset "
            f"({after.value if after else 'undefined state'}): its cause persists",
        )
    log.warning("node %d: fault %s from before this master started: reset", port.node_id, _code_text(code))
    if source != "0x603F":
        log.info("node %d: error code from %s", port.node_id, source)
    return code


class Master:
    """The controller PC's CANopen side for bring-up and acyclic access."""

    def __init__(self, bus: can.BusABC, cfg: BusConfig, sdo_timeout: float = 0.3):
        self.bus, self.cfg = bus, cfg
        self.layouts: BusLayouts = layouts_for(cfg)
        self.network = canopen.Network(bus)
        self.ports: dict[int, SdoPort] = {}
        for n in [d.node_id for d in cfg.drives] + [cfg.load_cell.node_id]:
            eds = cfg.eds_for(n)
            self.ports[n] = SdoPort(self.network, n, sdo_timeout, load_eds(eds, n), eds)
        self._notifier: can.Notifier | None = None

    @property
    def listening(self) -> bool:
        """Inside ``with master``: the notifier dispatches SDO responses (and EMCYs)."""
        return self._notifier is not None

    #: frames already waiting on the bus that ``__enter__`` dispatches itself, at most
    BACKLOG_LIMIT = 10_000

    def __enter__(self) -> Master:
        # Frames that arrived before this master started (an EMCY of a drive that faulted
        # meanwhile, a late SDO answer to a previous master) are dispatched here, before the
        # first request: left to the notifier thread, a stale SDO answer could land after
        # canopen empties its response queue for a request, and be taken as its answer.
        for _ in range(self.BACKLOG_LIMIT):
            msg = self.bus.recv(0.0)
            if msg is None:
                break
            for listener in self.network.listeners:
                listener.on_message_received(msg)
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
        identities, rated, nodes = {}, {}, {}
        for i, d in enumerate(cfg.drives):
            port = self.ports[d.node_id]
            nodes[d.node_id] = _check_drive(port, d)
            identities[d.node_id] = nodes[d.node_id].identity
            rated[d.node_id] = d.motor_rated_torque_mnm  # read from 0x6076 and checked equal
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
        identity, device_type = _check_profile(cell, LOAD_CELL_PROFILE)
        identities[cell.node_id] = identity
        nodes[cell.node_id] = NodeReport(cell.eds or Path(), identity, device_type)
        _program_pdo(cell, 0x1800, 0x1A00, lay.load_cell_tpdo)
        cell.write(ds.PRODUCER_HEARTBEAT, 0, "H", hb)
        self.nmt(0x01)
        resets: dict[int, int] = {}
        for d in cfg.drives:  # all drives out of fault before any is enabled
            code = reset_restart_fault(self.ports[d.node_id])
            if code is not None:
                resets[d.node_id] = code
        for d in cfg.drives:
            enable_drive(self.ports[d.node_id])
        log.info(
            "bring-up done: %d drives in operation enabled%s, load cell started",
            len(cfg.drives),
            f" ({len(resets)} reset from a restart fault: {sorted(resets)})" if resets else "",
        )
        return BringUpReport(identities, rated, resets, nodes)
