"""Read back every readable object of a node's EDS over SDO (for ``hpfc bus info NODE``).

:func:`read_back` walks the node's EDS (the file ``bus.yaml`` names for it,
:meth:`drivers.bus_config.BusConfig.eds_for`) in index order and uploads each readable
object (access ``ro``, ``rw``, ``rwr``, ``rww``, ``const``); write-only objects and the
data-type entries below 0x1000 (the dummy objects among them) are not read. Each reading
is the decoded value, or why there is none: the SDO abort code and its CiA 301 text, no
response, or a length that does not fit the EDS's data type. :func:`format_info` makes a
table of them.

Time is bounded: each upload waits at most ``timeout`` (canopen's SDO client with its
default ``MAX_RETRIES = 1`` makes one attempt; 0 would retry forever), and after
:data:`SILENT_LIMIT` uploads in a row without any response the rest are reported as not
read instead of each waiting out its timeout.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import can
import canopen
from canopen import objectdictionary as od
from canopen.sdo.client import SdoClient
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from drivers.bus_config import SDO_RX_BASE, SDO_TX_BASE, BusConfig, load_eds
from drivers.cia301 import abort_text

log = logging.getLogger(__name__)

#: uploads in a row without a response after which the node is taken as silent
SILENT_LIMIT = 3

#: CiA 301 data type names, by code
DATA_TYPE_NAMES: dict[int, str] = {
    od.BOOLEAN: "BOOLEAN",
    od.INTEGER8: "INTEGER8",
    od.INTEGER16: "INTEGER16",
    od.INTEGER32: "INTEGER32",
    od.INTEGER64: "INTEGER64",
    od.UNSIGNED8: "UNSIGNED8",
    od.UNSIGNED16: "UNSIGNED16",
    od.UNSIGNED32: "UNSIGNED32",
    od.UNSIGNED64: "UNSIGNED64",
    od.REAL32: "REAL32",
    od.REAL64: "REAL64",
    od.VISIBLE_STRING: "VISIBLE_STRING",
    od.OCTET_STRING: "OCTET_STRING",
    od.UNICODE_STRING: "UNICODE_STRING",
    od.DOMAIN: "DOMAIN",
}

Value = int | float | str | bytes


@dataclass(frozen=True)
class ObjectReading:
    """One object of the EDS as the node answered it."""

    index: int
    subindex: int
    name: str  #: "object" or "object / sub-object" as the EDS names them
    data_type: int  #: CiA 301 code (:data:`DATA_TYPE_NAMES`)
    access: str  #: the EDS's AccessType
    value: Value | None = None  #: decoded; None if not read (then :attr:`error` says why)
    error: str | None = None

    @property
    def data_type_name(self) -> str:
        return DATA_TYPE_NAMES.get(self.data_type, f"0x{self.data_type:04X}")

    @property
    def ok(self) -> bool:
        return self.error is None


def readable_objects(dictionary: od.ObjectDictionary) -> list[tuple[od.ODVariable, str]]:
    """The readable variables of ``dictionary`` from index 0x1000 on, in index and
    sub-index order, each with its display name."""
    out: list[tuple[od.ODVariable, str]] = []
    for index in sorted(dictionary.indices):
        if index < 0x1000:
            continue  # data-type definitions (and dummy objects), not objects to read
        obj = dictionary.indices[index]
        if isinstance(obj, od.ODVariable):
            members = [(obj, obj.name)]
        else:
            members = [
                (obj.subindices[s], f"{obj.name} / {obj.subindices[s].name}") for s in sorted(obj.subindices)
            ]
        out += [(var, name) for var, name in members if var.readable]
    return out


def _decode(var: od.ODVariable, data: bytes) -> tuple[Value | None, str | None]:
    size = var.STRUCT_TYPES[var.data_type].size if var.data_type in var.STRUCT_TYPES else None
    if size is not None and len(data) != size:
        return None, f"{len(data)} bytes, the EDS's {DATA_TYPE_NAMES.get(var.data_type, '?')} has {size}"
    return var.decode_raw(data), None


def read_back(
    link: can.BusABC | canopen.Network,
    cfg: BusConfig,
    node_id: int,
    timeout: float = 0.3,
) -> list[ObjectReading]:
    """Upload every readable object of ``node_id``'s EDS and return one reading each.

    ``link``: a python-can bus that nothing else reads while this runs (a notifier is
    started on it for the call and stopped after), or a ``canopen.Network`` whose
    messages are already dispatched (connected, or inside a :class:`drivers.bring_up.Master`
    block). ``timeout``: per upload [s]. The node may be in any NMT state that serves SDO
    (pre-operational or operational). Raises ``ConfigError`` for a node id without an EDS
    in ``cfg``.
    """
    eds = cfg.eds_for(node_id)
    dictionary = load_eds(eds, node_id)
    network = link if isinstance(link, canopen.Network) else canopen.Network(link)
    client = SdoClient(SDO_RX_BASE + node_id, SDO_TX_BASE + node_id, dictionary)
    client.network = network
    client.RESPONSE_TIMEOUT = timeout  # MAX_RETRIES stays 1: canopen's "one attempt, no retry"
    network.subscribe(client.tx_cobid, client.on_response)
    notifier = (
        None if isinstance(link, canopen.Network) else can.Notifier(link, network.listeners, timeout=0.01)
    )
    readings: list[ObjectReading] = []
    silent = 0
    try:
        for var, name in readable_objects(dictionary):
            reading = ObjectReading(var.index, var.subindex, name, var.data_type, var.access_type)
            if silent >= SILENT_LIMIT:
                readings.append(
                    _with(reading, error=f"not read: no SDO response to the last {silent} requests")
                )
                continue
            try:
                data = client.upload(var.index, var.subindex)
            except SdoAbortedError as e:
                silent = 0
                readings.append(_with(reading, error=abort_text(e.code)))
                continue
            except SdoCommunicationError as e:
                silent += 1
                readings.append(_with(reading, error=f"no SDO response ({e})"))
                continue
            silent = 0
            value, error = _decode(var, data)
            readings.append(_with(reading, value=value, error=error))
    finally:
        if notifier is not None:
            notifier.stop()
        network.unsubscribe(client.tx_cobid, client.on_response)
    log.info(
        "node %d: %d of %d objects of %s read", node_id, sum(r.ok for r in readings), len(readings), eds.name
    )
    return readings


def _with(r: ObjectReading, value: Value | None = None, error: str | None = None) -> ObjectReading:
    return ObjectReading(r.index, r.subindex, r.name, r.data_type, r.access, value, error)


def _shown(r: ObjectReading) -> str:
    if r.error is not None:
        return r.error
    v = r.value
    if isinstance(v, bool) or not isinstance(v, int):
        return repr(v) if isinstance(v, (str, bytes)) else str(v)
    if r.data_type in (od.UNSIGNED16, od.UNSIGNED32, od.UNSIGNED64) and v > 9:
        digits = {od.UNSIGNED16: 4, od.UNSIGNED32: 8, od.UNSIGNED64: 16}[r.data_type]
        return f"0x{v:0{digits}X} ({v})"
    return str(v)


def format_info(readings: list[ObjectReading]) -> str:
    """A table of ``readings``: index:sub, name, data type, access, value (unsigned 16-
    and 32-bit values in hex and decimal), or the reason there is none."""
    rows = [
        (f"0x{r.index:04X}:{r.subindex:02X}", r.name, r.data_type_name, r.access, _shown(r)) for r in readings
    ]
    head = ("object", "name", "type", "access", "value")
    widths = [max(len(row[i]) for row in (head, *rows)) for i in range(4)]
    lines = [
        "  ".join(c.ljust(w) for c, w in zip(row[:4], widths, strict=True)) + "  " + row[4]
        for row in (head, *rows)
    ]
    failed = sum(not r.ok for r in readings)
    lines.append(
        f"{len(readings)} objects, {len(readings) - failed} read" + (f", {failed} not" if failed else "")
    )
    return "\n".join(line.rstrip() for line in lines)
