"""Which CANopen nodes are on the bus: a scan in bounded time that changes nothing.

The scan sends an SDO upload request for the device type 0x1000:00 to every node id at
once (as canopen's ``NodeScanner.search`` does), then, for each node that answers, reads
its identity 0x1018:01-04 (vendor, product, revision, serial) one sub-index after the
other, the nodes in parallel: one request outstanding per node, as an SDO server expects.
Heartbeats (0x700 + id) seen meanwhile give each node's NMT state; a node that is
*stopped* does not answer SDO but still sends its heartbeat, so it is listed too
(``answered_sdo`` False). Nothing is written and no NMT command is sent: the devices' state
is the same after a scan.

Time is bounded: a node has ``reply_timeout`` to answer each request (default a third of
``timeout``), and the whole scan stops at ``timeout`` whatever is still outstanding (said
in the node's ``problems``). A silent bus costs ``reply_timeout``, one request per node id
and no retry. The SDO transfers are expedited (0x1000 and 0x1018 are UNSIGNED32), written
here on raw frames rather than with canopen's ``SdoClient``, whose requests wait one after
the other (127 × its timeout on an empty bus).
"""

from __future__ import annotations

import json
import logging
import struct
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field

import can

from drivers.bus_config import HEARTBEAT_BASE, SDO_RX_BASE, SDO_TX_BASE
from drivers.cia301 import NMT_STATE_NAMES, abort_text

log = logging.getLogger(__name__)

DEVICE_TYPE, IDENTITY = 0x1000, 0x1018
#: the identity sub-indices read, and their record fields
IDENTITY_FIELDS = ((1, "vendor_id"), (2, "product_code"), (3, "revision"), (4, "serial"))
ALL_NODE_IDS = range(1, 128)

#: the NMT state byte of a heartbeat (CiA 301)
NO_HEARTBEAT = "no heartbeat"

#: device profiles by number (the low 16 bits of 0x1000), for the table
PROFILE_NAMES: dict[int, str] = {
    0: "no profile",
    401: "CiA 401 I/O",
    402: "CiA 402 drive",
    404: "CiA 404 measuring device",
    406: "CiA 406 encoder",
}

_ABORT_NO_OBJECT = 0x06020000
#: frames already waiting on the bus that the scan reads (for their heartbeats) before it
#: sends anything, at most; their SDO answers belong to someone else's requests
BACKLOG_LIMIT = 10_000


@dataclass(frozen=True)
class NodeRecord:
    """One node found on the bus. A value is None when the node did not give it (the
    reason is in ``problems``)."""

    node_id: int
    answered_sdo: bool  #: it answered the SDO request for 0x1000 (an abort counts)
    device_type: int | None = None
    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None
    serial: int | None = None
    nmt_state: int | None = None  #: the state byte of its last heartbeat; None: none seen
    problems: tuple[str, ...] = ()

    @property
    def profile(self) -> int | None:
        """The device profile number (402 for a drive), from 0x1000."""
        return None if self.device_type is None else self.device_type & 0xFFFF

    @property
    def nmt_state_name(self) -> str:
        if self.nmt_state is None:
            return NO_HEARTBEAT
        return NMT_STATE_NAMES.get(self.nmt_state, f"unknown state 0x{self.nmt_state:02X}")

    def as_dict(self) -> dict[str, object]:
        """A JSON-able form: the fields, plus the profile and the NMT state's name."""
        d: dict[str, object] = asdict(self)
        d["problems"] = list(self.problems)
        d["profile"] = self.profile
        d["nmt_state_name"] = self.nmt_state_name
        return d


def scan_as_json(nodes: Iterable[NodeRecord]) -> list[dict[str, object]]:
    """The records as plain dicts (``json.dumps`` takes them)."""
    return [n.as_dict() for n in nodes]


def scan_json_text(nodes: Iterable[NodeRecord]) -> str:
    return json.dumps({"nodes": scan_as_json(nodes)}, indent=2)


def _hex(v: int | None) -> str:
    return "-" if v is None else f"0x{v:08X}"


def format_scan(nodes: Iterable[NodeRecord]) -> str:
    """A table of the nodes found, one line each, with a line per problem under it."""
    nodes = list(nodes)
    if not nodes:
        return "no node answered"
    head = ("node", "device type", "profile", "vendor", "product", "revision", "serial", "NMT state")
    rows = []
    for n in nodes:
        profile = "-" if n.profile is None else PROFILE_NAMES.get(n.profile, f"CiA {n.profile}")
        rows.append(
            (
                str(n.node_id),
                _hex(n.device_type),
                profile,
                _hex(n.vendor_id),
                _hex(n.product_code),
                _hex(n.revision),
                "-" if n.serial is None else str(n.serial),
                n.nmt_state_name if n.answered_sdo else f"{n.nmt_state_name} (no SDO answer)",
            )
        )
    widths = [max(len(r[i]) for r in (head, *rows)) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(head, widths, strict=True)).rstrip()]
    for n, r in zip(nodes, rows, strict=True):
        lines.append("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
        lines += [f"    node {n.node_id}: {p}" for p in n.problems]
    return "\n".join(lines)


@dataclass
class _Node:
    """What the scan knows of one node id while it runs."""

    node_id: int
    answered: bool = False
    values: dict[str, int | None] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    request: tuple[int, int] | None = None  #: the (index, sub) awaiting an answer
    sent_at: float = 0.0
    step: int = 0  #: 0: device type; 1..4: identity sub-index


def _upload_request(index: int, sub: int) -> bytes:
    """SDO initiate upload request (CiA 301 §7.2.4.3.6)."""
    return struct.pack("<BHB4x", 0x40, index, sub)


#: the abort code the scan ends a segmented upload with (CiA 301: "client/server command
#: specifier not valid or unknown" — the scan asks only for expedited answers)
SEGMENTED_ABORT = 0x05040001


def _parse_answer(data: bytes, index: int, sub: int) -> tuple[bool, int | None, str]:
    """(is an answer to this request, value, problem) from an SDO server's frame."""
    if len(data) != 8:
        return False, None, ""
    cs = data[0]
    got_index, got_sub = struct.unpack_from("<HB", data, 1)
    if (got_index, got_sub) != (index, sub):
        return False, None, ""
    if cs == 0x80:
        return True, None, abort_text(struct.unpack_from("<I", data, 4)[0])
    if cs & 0xE0 != 0x40:
        return False, None, ""
    if not cs & 0x02:  # not expedited: a segmented transfer of an UNSIGNED32 is not expected
        return True, None, "answered with a segmented upload (expected an expedited UNSIGNED32)"
    size = 4 - ((cs >> 2) & 0x03) if cs & 0x01 else 4
    if size != 4:
        return True, None, f"{size} bytes, expected 4 (UNSIGNED32)"
    return True, struct.unpack_from("<I", data, 4)[0], ""


class BusScanner:
    """One scan of ``bus`` (see the module's docstring). The caller's bus must have no
    other reader while :meth:`run` runs (no ``can.Notifier`` on it)."""

    def __init__(
        self,
        bus: can.BusABC,
        timeout: float = 1.5,
        reply_timeout: float | None = None,
        node_ids: Iterable[int] = ALL_NODE_IDS,
    ):
        if not 0.0 < timeout <= 3600.0:
            raise ValueError(f"timeout = {timeout!r} s; accepted: 0 < timeout <= 3600")
        self.bus = bus
        self.timeout = float(timeout)
        self.reply_timeout = float(reply_timeout) if reply_timeout is not None else self.timeout / 3.0
        if not 0.0 < self.reply_timeout <= self.timeout:
            raise ValueError(
                f"reply_timeout = {reply_timeout!r} s; accepted: 0 < reply_timeout <= timeout ({timeout} s)"
            )
        self.node_ids = sorted(set(node_ids))
        bad = [n for n in self.node_ids if not 1 <= n <= 127]
        if bad:
            raise ValueError(f"node ids {bad}; accepted: 1-127")
        self.requests_sent = 0
        #: the last run stopped at ``timeout`` with a request still unanswered
        self.hit_bound = False
        self.heartbeats: dict[int, int] = {}  #: node id -> state byte of its last heartbeat
        self._nodes = {n: _Node(n) for n in self.node_ids}
        self._deadline = 0.0

    # --- frames out ---------------------------------------------------------------------
    def _send(self, node: _Node, index: int, sub: int) -> None:
        msg = can.Message(
            arbitration_id=SDO_RX_BASE + node.node_id, data=_upload_request(index, sub), is_extended_id=False
        )
        while True:
            try:
                self.bus.send(msg, timeout=0.1)
                break
            except can.CanOperationError:
                # a full transmit queue (ENOBUFS on socketcan): wait for room, to the bound
                if time.monotonic() >= self._deadline:
                    raise
                time.sleep(0.002)
        node.request, node.sent_at = (index, sub), time.monotonic()
        self.requests_sent += 1

    def _abort(self, node: _Node, index: int, sub: int) -> None:
        """End a transfer the node began that the scan will not follow (a segmented upload):
        an SDO abort, so that its server does not wait in mid-transfer. Not a write."""
        data = (
            bytes([0x80]) + index.to_bytes(2, "little") + bytes([sub]) + SEGMENTED_ABORT.to_bytes(4, "little")
        )
        try:
            self.bus.send(
                can.Message(arbitration_id=SDO_RX_BASE + node.node_id, data=data, is_extended_id=False)
            )
        except can.CanOperationError as e:  # the problem is recorded; the node times its transfer out
            log.debug("node %d: abort of 0x%04X:%02X not sent: %s", node.node_id, index, sub, e)

    def _next(self, node: _Node) -> None:
        """Send the node's next request, or mark it done."""
        node.step += 1
        if node.step <= len(IDENTITY_FIELDS):
            self._send(node, IDENTITY, IDENTITY_FIELDS[node.step - 1][0])
        else:
            node.request = None

    # --- frames in ----------------------------------------------------------------------
    def _take(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return
        cob, data = msg.arbitration_id, bytes(msg.data)
        if HEARTBEAT_BASE < cob <= HEARTBEAT_BASE + 127 and len(data) >= 1:
            self.heartbeats[cob - HEARTBEAT_BASE] = data[0] & 0x7F
            return
        node = self._nodes.get(cob - SDO_TX_BASE) if SDO_TX_BASE < cob <= SDO_TX_BASE + 127 else None
        if node is None or node.request is None:
            return
        index, sub = node.request
        ok, value, problem = _parse_answer(data, index, sub)
        if not ok:
            return
        where = f"object 0x{index:04X}:{sub:02X}"
        if node.step == 0:
            node.answered = True
            node.values["device_type"] = value
        else:
            node.values[IDENTITY_FIELDS[node.step - 1][1]] = value
        if problem:
            node.problems.append(f"{where}: {problem}")
            if data[0] & 0xE0 == 0x40 and not data[0] & 0x02:  # it began a segmented upload
                self._abort(node, index, sub)
            if problem.startswith(f"SDO abort 0x{_ABORT_NO_OBJECT:08X}") and index == IDENTITY:
                node.step = len(IDENTITY_FIELDS)  # no identity object: nothing more to ask
        self._next(node)

    def _expire(self, now: float) -> None:
        for node in self._nodes.values():
            if node.request is None or now - node.sent_at < self.reply_timeout:
                continue
            if node.step == 0:
                node.request = None  # nobody at this id
                continue
            index, sub = node.request
            node.problems.append(f"object 0x{index:04X}:{sub:02X}: no answer within {self.reply_timeout:g} s")
            self._next(node)

    def _next_expiry(self) -> float | None:
        times = [n.sent_at for n in self._nodes.values() if n.request is not None]
        return min(times) + self.reply_timeout if times else None

    def run(self) -> list[NodeRecord]:
        """Scan; the nodes found, by node id."""
        start = time.monotonic()
        self._deadline = start + self.timeout
        for _ in range(BACKLOG_LIMIT):  # frames from before the scan: heartbeats only
            msg = self.bus.recv(0.0)
            if msg is None:
                break
            if HEARTBEAT_BASE < msg.arbitration_id <= HEARTBEAT_BASE + 127 and not msg.is_extended_id:
                self._take(msg)
        for node in self._nodes.values():
            self._send(node, DEVICE_TYPE, 0)
        while True:
            now = time.monotonic()
            if now >= self._deadline:
                break
            expiry = self._next_expiry()
            if expiry is not None and expiry <= now:  # also on a bus that never pauses
                self._expire(now)
                expiry = self._next_expiry()
            if expiry is None:
                break
            msg = self.bus.recv(max(0.0, min(expiry, self._deadline) - now))
            if msg is not None:
                self._take(msg)
        self.hit_bound = any(node.request is not None for node in self._nodes.values())
        for node in self._nodes.values():
            if node.request is not None and node.answered:
                index, sub = node.request
                node.problems.append(
                    f"object 0x{index:04X}:{sub:02X}: no answer before the scan's bound ({self.timeout:g} s)"
                )
        found = self._records()
        log.debug(
            "bus scan: %d node(s) in %.2f s, %d SDO requests",
            len(found),
            time.monotonic() - start,
            self.requests_sent,
        )
        return found

    def _records(self) -> list[NodeRecord]:
        out = []
        beating = {n for n in self.heartbeats if n in self._nodes}
        for n in sorted({*(k for k, v in self._nodes.items() if v.answered), *beating}):
            node = self._nodes[n]
            answered = node.answered
            problems: tuple[str, ...] = ()
            values: dict[str, int | None] = {}
            if answered:
                values, problems = node.values, tuple(node.problems)
            elif self.heartbeats.get(n) != 0x04:  # a stopped node is silent on SDO by design
                problems = ("sends heartbeats but did not answer SDO",)
            out.append(
                NodeRecord(
                    node_id=n,
                    answered_sdo=answered,
                    nmt_state=self.heartbeats.get(n),
                    problems=problems,
                    **values,  # type: ignore[arg-type]
                )
            )
        return out


def scan_bus(
    bus: can.BusABC,
    timeout: float = 1.5,
    reply_timeout: float | None = None,
    node_ids: Iterable[int] = ALL_NODE_IDS,
) -> list[NodeRecord]:
    """The nodes on ``bus`` (see :class:`BusScanner`); at most ``timeout`` seconds."""
    return BusScanner(bus, timeout, reply_timeout, node_ids).run()
