"""The cyclic path: SYNC out, TPDOs in, RPDO out — raw python-can frames, SI units.

``ArmIO`` is the bus's only reader once bring-up is done. Each cycle:

* :meth:`ArmIO.sync` sends SYNC;
* :meth:`ArmIO.read` collects the TPDOs of this cycle (three drives, the load cell) and
  whatever else arrived (EMCY, heartbeats, garbage), and returns an :class:`ArmReading`
  in SI units with, per node, whether its TPDO arrived this cycle and how many cycles old
  its value is;
* :meth:`ArmIO.write` turns joint torques [N m] into per mille of rated torque, clamped at
  each drive's max torque (a non-finite value is sent as 0), and sends the RPDO(s).

Frames with a COB-ID nobody expects, and TPDOs of the wrong length, are ignored and
counted; nothing they carry reaches the controller.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import can

from drivers.bus_config import EMCY_BASE, HEARTBEAT_BASE, BusConfig
from drivers.bus_open import OutgoingFrames
from drivers.pdo import CELL_FROZEN, CELL_OVERLOAD, BusLayouts, layouts_for
from hpfc_base.kinematics import Vec3


@dataclass(frozen=True, slots=True)
class EmcyEvent:
    node_id: int
    code: int
    register: int
    cycle: int


class ArmReading(NamedTuple):
    """One cycle's reading in SI units. Immutable; a NamedTuple rather than a frozen
    dataclass because :meth:`ArmIO.read` makes one every cycle (0.4 µs against 1.6 µs for
    its ten fields)."""

    cycle: int
    q: Vec3  #: joint angles [rad]
    force: float  #: load cell [N]
    statusword: tuple[int, int, int]
    torque_actual: Vec3  #: what each drive applies [N m]
    fresh: tuple[bool, bool, bool, bool]  #: TPDO of drive 1, 2, 3, load cell arrived this cycle
    age: tuple[int, int, int, int]  #: cycles since each value was last updated
    cell_counter: int
    cell_status: int
    emcy: tuple[EmcyEvent, ...]  #: EMCYs received this cycle

    @property
    def complete(self) -> bool:
        return all(self.fresh)

    @property
    def cell_frozen(self) -> bool:
        """The load cell's status says its value is not updated (docs/bus.md)."""
        return bool(self.cell_status & CELL_FROZEN)

    @property
    def cell_overload(self) -> bool:
        """The load cell's status says the force is beyond its range (docs/bus.md)."""
        return bool(self.cell_status & CELL_OVERLOAD)


@dataclass
class IoCounters:
    unknown: int = 0
    malformed: int = 0
    emcy: int = 0
    heartbeats: int = 0
    frames_in: int = 0
    frames_out: int = 0


class ArmIO:
    def __init__(self, bus: can.BusABC, cfg: BusConfig, layouts: BusLayouts | None = None):
        self.bus, self.cfg = bus, cfg
        self.layouts = layouts or layouts_for(cfg)
        self.counters = IoCounters()
        self.cycle = 0
        lay = self.layouts
        self._tpdo = {p.cob_id: (i, p.struct) for i, p in enumerate(lay.drive_tpdo)}
        self._cell_cob, self._cell_struct = lay.load_cell_tpdo.cob_id, lay.load_cell_tpdo.struct
        self._emcy = {EMCY_BASE + d.node_id: d.node_id for d in cfg.drives}
        self._emcy[EMCY_BASE + cfg.load_cell.node_id] = cfg.load_cell.node_id
        self._hb = {HEARTBEAT_BASE + n for n in [*self._emcy.values()]}
        self._scale_q = tuple(1.0 / d.counts_per_rad for d in cfg.drives)
        self._nm_per_pm = tuple(d.joint_torque_per_permille for d in cfg.drives)
        self._max_pm = tuple(d.max_torque_permille for d in cfg.drives)
        self._n_per_count = cfg.load_cell.newton_per_count
        self._q = [0.0, 0.0, 0.0]
        self._sw = [0, 0, 0]
        self._tq = [0.0, 0.0, 0.0]
        self._force = 0.0
        self._counter = 0
        self._status = 0
        self._age = [10**9] * 4  # nothing received yet
        self.last_heartbeat: dict[int, tuple[int, int]] = {}  #: node -> (cycle, NMT state)
        self._frame = OutgoingFrames()
        self._sync = self._frame(cfg.sync_cob_id, b"")
        self._hb_every = (0.0, 1)  # (cycle time [s], cycles between heartbeats at it)
        #: the RPDO frames as :func:`~drivers.pdo.encode_torques` makes them, their codecs
        #: built once: (COB-ID, packer of all three ‰) or one (COB-ID, packer of one) per drive
        lay = self.layouts
        if lay.shared_frame is not None:
            self._rpdo_shared: tuple[int, Callable[..., bytes]] | None = (
                lay.shared_frame.cob_id,
                lay.shared_frame.struct.pack,
            )
        else:
            self._rpdo_shared = None
        self._rpdo_each = tuple((p.cob_id, p.struct.pack) for p in lay.drive_rpdo)

    def sync(self) -> None:
        self.cycle += 1
        self.bus.send(self._sync)
        self.counters.frames_out += 1

    def _take(self, msg: can.Message, fresh: list[bool], emcy: list[EmcyEvent]) -> None:
        counters = self.counters
        counters.frames_in += 1
        cob, data = msg.arbitration_id, msg.data
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            counters.unknown += 1
            return
        hit = self._tpdo.get(cob)
        if hit is not None:
            i, st = hit
            if len(data) != st.size:
                counters.malformed += 1
                return
            sw, pos, tq = st.unpack(data)
            self._sw[i], self._q[i], self._tq[i] = sw, pos * self._scale_q[i], tq * self._nm_per_pm[i]
            fresh[i] = True
        elif cob == self._cell_cob:
            if len(data) != self._cell_struct.size:
                self.counters.malformed += 1
                return
            counts, self._counter, self._status = self._cell_struct.unpack(data)
            self._force = counts * self._n_per_count
            fresh[3] = True
        elif cob in self._emcy:
            if len(data) != 8:
                self.counters.malformed += 1
                return
            code, reg = struct.unpack_from("<HB", data)
            emcy.append(EmcyEvent(self._emcy[cob], code, reg, self.cycle))
            self.counters.emcy += 1
        elif cob in self._hb and len(data) == 1:
            self.last_heartbeat[cob - HEARTBEAT_BASE] = (self.cycle, data[0])
            self.counters.heartbeats += 1
        else:
            self.counters.unknown += 1

    def read(self, timeout: float = 0.0) -> ArmReading:
        """Collect this cycle's frames: until all four TPDOs are in, or ``timeout`` [s] has
        passed (0: only what is already waiting)."""
        fresh = [False, False, False, False]
        emcy: list[EmcyEvent] = []
        deadline = time.monotonic() + timeout
        recv, take = self.bus.recv, self._take
        while True:
            msg = recv(0.0)
            if msg is None:
                if fresh[0] and fresh[1] and fresh[2] and fresh[3]:
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                msg = recv(left)
                if msg is None:
                    break
            take(msg, fresh, emcy)
        f0, f1, f2, f3 = fresh
        age = self._age
        a0 = age[0] = 0 if f0 else age[0] + 1
        a1 = age[1] = 0 if f1 else age[1] + 1
        a2 = age[2] = 0 if f2 else age[2] + 1
        a3 = age[3] = 0 if f3 else age[3] + 1
        q, sw, tq = self._q, self._sw, self._tq
        return ArmReading(  # positional, in the order of the fields (the cycle's hot path)
            self.cycle,
            (q[0], q[1], q[2]),
            self._force,
            (sw[0], sw[1], sw[2]),
            (tq[0], tq[1], tq[2]),
            (f0, f1, f2, f3),
            (a0, a1, a2, a3),
            self._counter,
            self._status,
            tuple(emcy),
        )

    def permille(self, tau: Vec3) -> tuple[int, int, int]:
        """Joint torques [N m] → 0x6071 per mille, clamped at max torque; NaN → 0."""
        t0, t1, t2 = tau[0], tau[1], tau[2]
        l0, l1, l2 = self._max_pm
        s0, s1, s2 = self._nm_per_pm
        finite = math.isfinite
        return (
            max(-l0, min(l0, round(t0 / s0))) if finite(t0) else 0,
            max(-l1, min(l1, round(t1 / s1))) if finite(t1) else 0,
            max(-l2, min(l2, round(t2 / s2))) if finite(t2) else 0,
        )

    def write(self, tau: Vec3) -> tuple[int, int, int]:
        """Send the RPDO(s) carrying ``tau`` as :meth:`permille`; the frames of
        :func:`~drivers.pdo.encode_torques`."""
        pm = self.permille(tau)
        shared = self._rpdo_shared
        if shared is not None:
            self.bus.send(self._frame(shared[0], shared[1](*pm)))
            self.counters.frames_out += 1
        else:
            for (cob, pack), p in zip(self._rpdo_each, pm, strict=True):
                self.bus.send(self._frame(cob, pack(p)))
                self.counters.frames_out += 1
        return pm

    def lost_nodes(self) -> tuple[int, ...]:
        """Nodes whose heartbeat is older than ``heartbeat_misses`` periods (in cycles of
        1 ms), or that never sent one since this ArmIO started."""
        limit = self.cfg.heartbeat_period_ms * self.cfg.heartbeat_misses  # cycles at 1 kHz
        nodes = [d.node_id for d in self.cfg.drives] + [self.cfg.load_cell.node_id]
        return tuple(
            n for n in nodes if n not in self.last_heartbeat or self.cycle - self.last_heartbeat[n][0] > limit
        )

    def heartbeat(self) -> None:
        """The master's heartbeat (NMT state operational)."""
        self.bus.send(self._frame(HEARTBEAT_BASE + self.cfg.master_node_id, b"\x05"))
        self.counters.frames_out += 1

    def heartbeat_if_due(self, cycle_s: float) -> None:
        """Send the heartbeat every ``heartbeat_period_ms``, half a period away from the
        drives' (which beat at cycle ≡ node id), so that they never share a cycle."""
        if cycle_s != self._hb_every[0]:
            self._hb_every = (cycle_s, max(1, round(self.cfg.heartbeat_period_ms * 1e-3 / cycle_s)))
        every = self._hb_every[1]
        if self.cycle % every == every // 2:
            self.heartbeat()
