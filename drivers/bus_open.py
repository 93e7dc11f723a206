"""Opening a python-can bus from ``bus.yaml`` (or overrides), safely.

* ``virtual``: in-process; buses with the same channel name share frames.
* ``socketcan``: ``can0`` or ``vcan0``; the bitrate is the interface's (``ip link``).
* ``udp_multicast``: frames between processes over IP multicast. It is refused unless
  the process is in a private network namespace whose only interface is ``lo`` (so that
  nothing ever leaves the machine), and python-can loops a sender's own frames back to
  it, so the returned bus drops frames whose COB-ID this side produces itself.

:class:`BusTap` also records every frame sent and received, in candump format
(python-can's ``CanutilsLogWriter``), when asked to; ``can.LogReader`` replays it.

A tap's log, as ``candump -L`` writes one: one line per frame,
``(timestamp) CHANNEL ID#DATA DIR``. ``CHANNEL`` is one name for the whole log (the
``log_channel`` of :class:`BusTap`; :func:`open_bus` gives the channel it opened, e.g.
``can0``; an in-process bus, whose own channel names are internal, is logged as
:data:`IN_PROCESS_LOG_CHANNEL`). ``DIR`` is the direction seen from the side that records:
``T`` for a frame this side sent (``can.Message.is_rx`` False when read back), ``R`` for one
it received (``is_rx`` True). The master's log so has its SYNC, RPDOs, NMT, SDO requests
and heartbeat as ``T`` and the devices' frames as ``R``.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from pathlib import Path
from typing import Any

import can

from drivers.bus_config import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    RPDO1_BASE,
    SDO_RX_BASE,
    SDO_TX_BASE,
    TPDO1_BASE,
    BusConfig,
)

#: the one line that makes a private network namespace fit for python-can's udp_multicast:
#: lo up, multicast on lo and a route for the multicast range on it
NETNS_SETUP = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"

log = logging.getLogger(__name__)

UDP_GROUP = "239.74.163.2"  #: python-can's default IPv4 group (scope: this netns's lo)
UDP_PORT = 43113


class UnsafeNetworkError(RuntimeError):
    """udp_multicast asked for outside a private network namespace."""


def only_loopback() -> tuple[bool, list[str]]:
    """True if ``lo`` is the only network interface of this process's network namespace
    (asked of the kernel for this namespace; /sys/class/net may show another one's)."""
    try:
        names = sorted(name for _, name in socket.if_nameindex())
    except OSError:
        return False, []
    return names == ["lo"], names


def produced_ids(cfg: BusConfig, role: str) -> frozenset[int]:
    """COB-IDs a side of the bus sends: the master's, or the devices' (emulator)."""
    nodes = [d.node_id for d in cfg.drives] + [cfg.load_cell.node_id]
    if role == "master":
        ids = {0x000, cfg.sync_cob_id, HEARTBEAT_BASE + cfg.master_node_id, *cfg.rpdo_cob_ids()}
        ids |= {SDO_RX_BASE + n for n in nodes}
        ids |= {RPDO1_BASE + n for n in nodes}
        return frozenset(ids)
    if role == "devices":
        ids = set()
        for n in nodes:
            ids |= {TPDO1_BASE + n, SDO_TX_BASE + n, EMCY_BASE + n, HEARTBEAT_BASE + n}
        return frozenset(ids)
    raise ValueError(f"role = {role!r}; accepted: 'master', 'devices'")


#: the channel name in the log of a bus with no name of its own for candump (python-can's
#: virtual bus, :func:`drivers.direct_bus.direct_pair`): what ``canplayer`` replays
#: onto ``can0`` as it stands
IN_PROCESS_LOG_CHANNEL = "can0"


def check_log_channel(name: str) -> str:
    """A channel name as a candump log can carry it: one word, not empty."""
    if not isinstance(name, str) or not name or any(c.isspace() for c in name):
        raise ValueError(f"log channel = {name!r}; accepted: a non-empty name without spaces, e.g. can0")
    return name


class _Logged:
    """A frame as the log writes it: the frame's own fields, with the log's channel name
    and the direction seen from the recording side (no copy of the frame; the sender's
    object is not touched — socketcan sends on ``msg.channel`` if it is set)."""

    __slots__ = ("_msg", "channel", "is_rx", "timestamp")

    def __init__(self, msg: can.Message, channel: str, is_rx: bool, timestamp: float):
        self._msg, self.channel, self.is_rx, self.timestamp = msg, channel, is_rx, timestamp

    def __getattr__(self, name: str) -> Any:
        return getattr(self._msg, name)


class BusTap(can.BusABC):
    """A bus that wraps another: drops looped-back own frames (by COB-ID) and records
    traffic in candump format (``record``): every frame under one channel name,
    ``log_channel`` (default :data:`IN_PROCESS_LOG_CHANNEL`), frames sent through the tap
    marked ``T`` and stamped with the time of sending, frames received marked ``R`` with
    their receive timestamp."""

    def __init__(
        self,
        inner: can.BusABC,
        drop_ids: frozenset[int] = frozenset(),
        record: Path | None = None,
        log_channel: str = IN_PROCESS_LOG_CHANNEL,
    ):
        self.inner = inner
        self.drop_ids = drop_ids
        self.dropped_own = 0
        self.log_channel = check_log_channel(log_channel) if record else log_channel
        self.writer = can.CanutilsLogWriter(str(record), channel=self.log_channel) if record else None
        #: the writer is one text file: sends (the caller's thread) and receives (a notifier
        #: thread) must not write into it at the same time
        self._write_lock = threading.Lock()
        self.channel_info = f"tap({inner.channel_info})"
        super().__init__(channel=getattr(inner, "channel", None))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        if self.writer is not None:
            self._record(msg, False, time.time())

    def _record(self, msg: can.Message, is_rx: bool, timestamp: float) -> None:
        logged = _Logged(msg, self.log_channel, is_rx, timestamp)
        with self._write_lock:
            if self.writer is not None:
                self.writer.on_message_received(logged)  # type: ignore[arg-type]  # read as a Message

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        while True:
            msg = self.inner.recv(timeout)
            if msg is None:
                return None, False
            if msg.arbitration_id in self.drop_ids and not msg.is_extended_id:
                self.dropped_own += 1
                timeout = 0.0 if timeout is not None else None
                continue
            if self.writer is not None:
                self._record(msg, True, msg.timestamp or time.time())
            return msg, False

    def shutdown(self) -> None:
        with self._write_lock:
            if self.writer is not None:
                self.writer.stop()
                self.writer = None
        self.inner.shutdown()
        super().shutdown()


class OutgoingFrames:
    """One reusable ``can.Message`` per COB-ID for a sender's cyclic frames.

    Building a Message costs more than sending it on the in-process bus; every python-can
    interface used here (virtual copies, socketcan and udp_multicast serialise) is done
    with the object when ``send`` returns, so refilling it for the next cycle is safe.
    The payload is kept as immutable ``bytes``: the virtual bus deep-copies each frame per
    receiver, and a copy of ``bytes`` is free where one of a ``bytearray`` is not."""

    def __init__(self) -> None:
        self._msgs: dict[int, can.Message] = {}

    def __call__(self, cob: int, data: bytes) -> can.Message:
        msg = self._msgs.get(cob)
        if msg is None:
            msg = self._msgs[cob] = can.Message(arbitration_id=cob, data=data, is_extended_id=False)
        msg.data = bytes(data)  # type: ignore[assignment]
        msg.dlc = len(data)
        return msg


def open_bus(
    cfg: BusConfig,
    role: str,
    interface: str | None = None,
    channel: str | None = None,
    record: str | Path | None = None,
    log_channel: str | None = None,
) -> can.BusABC:
    """Open the bus of ``cfg`` (or ``interface``/``channel``) for ``role``
    ("master" or "devices"). ``record``: a candump log of the traffic, every line under
    ``log_channel`` (default: the channel opened, ``cfg.channel`` unless overridden)."""
    interface = interface or cfg.interface
    channel = channel or cfg.channel
    log_channel = log_channel or channel
    produced = produced_ids(cfg, role)
    if record:
        check_log_channel(log_channel)  # before an interface is opened
    kwargs: dict[str, Any] = {}
    if interface == "udp_multicast":
        ok, names = only_loopback()
        if not ok:
            raise UnsafeNetworkError(
                f"udp_multicast needs a private network namespace with lo alone; this one has "
                f"{', '.join(names) or 'no readable interface list'}; every process of the bus in one such "
                f"namespace: `sudo unshare -n sh -c '{NETNS_SETUP} && exec hpfc ...'`, or "
                "tools/netns_session.sh"
            )
        inner = can.Bus(interface="udp_multicast", channel=UDP_GROUP, port=UDP_PORT, fd=False)
        return BusTap(inner, produced, Path(record) if record else None, log_channel)
    if interface == "virtual":
        kwargs["receive_own_messages"] = False
    elif interface != "socketcan":
        raise ValueError(f"interface = {interface!r}; accepted: virtual, socketcan, udp_multicast")
    inner = can.Bus(interface=interface, channel=channel, **kwargs)
    if record:
        return BusTap(inner, frozenset(), Path(record), log_channel)
    return inner
