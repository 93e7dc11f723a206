"""The arm emulator on a CAN bus: three CiA 402 drives and the load cell answering as
real ones would, around a plant model.

One SYNC is one physics step (lockstep). On SYNC k each device in NMT *operational*
samples and sends its TPDO (position and force as they are at SYNC k), each drive then
latches the target torque it received since SYNC k-1 (clamped at 0x6072, zero unless
*operation enabled*), and the plant advances one period under those torques. So a torque
sent in cycle k acts from SYNC k+1 on, as in a real drive in CST mode.

Time inside the emulator is counted in SYNCs: heartbeats, the master-heartbeat consumer
and the RPDO timeout are all in cycles, so a lockstep run is deterministic.

Two ways to run it:

* in process: :meth:`ArmEmulator.service` handles every frame waiting on its bus and
  returns — the lockstep runner calls it after the master has sent its frames;
* on its own: :meth:`ArmEmulator.run` loops on the bus until stopped (another thread, or
  ``hpfc sim`` in another process).
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Protocol

import can

from drivers.bus_config import EMCY_BASE, HEARTBEAT_BASE, BusConfig
from drivers.bus_open import OutgoingFrames
from drivers.cia402 import CONSUMER_HEARTBEAT, PRODUCER_HEARTBEAT
from hpfc_base.kinematics import Vec3
from sim_bus.devices import EMCY_HEARTBEAT, EMCY_INJECTED, EMCY_RPDO_TIMEOUT, EmulatedDrive, EmulatedLoadCell
from sim_bus.faults import FaultInjector, FaultPlan

log = logging.getLogger(__name__)

NMT_BOOT, NMT_STOPPED, NMT_OPERATIONAL, NMT_PREOP = 0x00, 0x04, 0x05, 0x7F
_CONSUMER_HB = (CONSUMER_HEARTBEAT, 1)
_PRODUCER_HB = (PRODUCER_HEARTBEAT, 0)


class Plant(Protocol):
    Ts: float

    def step(self, tau: Vec3) -> None: ...
    def joint_angles(self) -> Vec3: ...
    def load_cell(self) -> float: ...


@dataclass
class EmulatorStats:
    frames_in: int = 0
    frames_out: int = 0
    syncs: int = 0
    unknown: int = 0  #: frames with a COB-ID no device listens to
    malformed: int = 0  #: frames for a device with the wrong length or content
    emcy_sent: int = 0


class _SdoSink:
    """What canopen's SdoServer sends through (``network.send_message``)."""

    def __init__(self, emu: ArmEmulator):
        self._emu = emu

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self._emu._send(can_id, bytes(data))


class ArmEmulator:
    def __init__(self, bus: can.BusABC, cfg: BusConfig, plant: Plant, faults: FaultPlan | None = None):
        self.bus, self.cfg, self.plant = bus, cfg, plant
        # each device's dictionary from its EDS; the serial number is the device's own
        self.drives = [
            EmulatedDrive(d, serial=1000 + i, eds=cfg.eds_for(d.node_id)) for i, d in enumerate(cfg.drives)
        ]
        self.load_cell = EmulatedLoadCell(cfg.load_cell, serial=2000, eds=cfg.eds_for(cfg.load_cell.node_id))
        self.faults = FaultInjector(faults)
        self.stats = EmulatorStats()
        self.cycle = 0
        self.nmt: dict[int, int] = {}
        self._sdo: dict[int, object] = {}
        sink = _SdoSink(self)
        for dev in (*self.drives, self.load_cell):
            dev.store.sdo.network = sink  # type: ignore[assignment]
            self._sdo[0x600 + dev.store.node_id] = dev.store.sdo
            self.nmt[dev.store.node_id] = NMT_BOOT
        self._master_hb_cob = HEARTBEAT_BASE + cfg.master_node_id
        self._master_hb_age: int | None = None  # cycles since the master's heartbeat
        self._stop = threading.Event()
        self._frame = OutgoingFrames()
        self._devices = (*self.drives, self.load_cell)
        self._cycles_of: dict[int, int] = {}
        # what the cyclic path reads of each device, looked up once: (device, its value
        # table, its node id, its TPDO); and each drive's RPDO with its node id
        self._cyclic = tuple((dev, dev.store.values, dev.store.node_id, dev.tpdo) for dev in self._devices)
        self._rpdo_of = tuple((d, d.rpdo, d.cfg.node_id) for d in self.drives)
        self._drive_values = tuple(d.store.values for d in self.drives)
        self._sync_cob = cfg.sync_cob_id

    # --- bus -----------------------------------------------------------------------------
    def _send(self, can_id: int, data: bytes) -> None:
        if not self.faults.idle:
            node = self._node_of(can_id)
            if node is not None and self.faults.silenced(node, self.cycle):
                return
        self.bus.send(self._frame(can_id, data))
        self.stats.frames_out += 1

    @staticmethod
    def _node_of(can_id: int) -> int | None:
        return can_id & 0x7F if can_id >= 0x80 else None

    def power_on(self) -> None:
        """Boot-up: every node goes to pre-operational and says so (0x700 + id, 0x00)."""
        for node in self.nmt:
            self.nmt[node] = NMT_PREOP
            self._send(HEARTBEAT_BASE + node, bytes([NMT_BOOT]))

    def service(self, timeout: float = 0.0) -> int:
        """Handle every frame waiting on the bus (waiting up to ``timeout`` for the first)."""
        n = 0
        msg = self.bus.recv(timeout)
        while msg is not None:
            self.handle(msg)
            n += 1
            msg = self.bus.recv(0.0)
        return n

    def service_until_sync(self, timeout: float = 1.0) -> bool:
        """Handle frames until one SYNC has been handled (a bus with real delivery latency,
        e.g. vcan0); False if none came within ``timeout``."""
        syncs = self.stats.syncs
        deadline = time.monotonic() + timeout
        while self.stats.syncs == syncs:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            msg = self.bus.recv(left)
            if msg is None:
                return False
            self.handle(msg)
        return True

    def run(self, poll: float = 0.05) -> None:
        """Serve the bus until :meth:`stop` (for a thread or a process of its own)."""
        self._stop.clear()
        while not self._stop.is_set():
            self.service(poll)

    def stop(self) -> None:
        self._stop.set()

    def start_thread(self) -> threading.Thread:
        t = threading.Thread(target=self.run, name="arm-emulator", daemon=True)
        t.start()
        return t

    @contextmanager
    def serving(self) -> Iterator[None]:
        """Serve the bus from a thread of its own while the block runs (a master's SDO
        exchanges block on each answer); the bus has one reader again after it."""
        th = self.start_thread()
        try:
            yield
        finally:
            self.stop()
            th.join(timeout=5)

    # --- frames --------------------------------------------------------------------------
    def handle(self, msg: can.Message) -> None:
        stats = self.stats
        stats.frames_in += 1
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            stats.unknown += 1
            return
        cob, data = msg.arbitration_id, bytes(msg.data)
        if cob == 0x000:
            self._on_nmt(data)
        elif cob == self._sync_cob:
            self._on_sync()
        elif cob in self._sdo:
            node = cob - 0x600
            if self.faults.silenced(node, self.cycle):
                return
            if len(data) != 8:
                self.stats.malformed += 1
                return
            self._sdo[cob].on_request(cob, bytearray(data), msg.timestamp)  # type: ignore[attr-defined]
        elif cob == self._master_hb_cob:
            self._master_hb_age = 0
        else:
            taken = False
            nmt = self.nmt
            for d, rpdo, node in self._rpdo_of:
                if rpdo.takes(cob) and nmt[node] == NMT_OPERATIONAL:
                    taken = True
                    if not d.receive_rpdo(data):
                        stats.malformed += 1
            if not taken:
                stats.unknown += 1

    def _on_nmt(self, data: bytes) -> None:
        if len(data) != 2:
            self.stats.malformed += 1
            return
        cs, target = data
        new = {0x01: NMT_OPERATIONAL, 0x02: NMT_STOPPED, 0x80: NMT_PREOP, 0x81: NMT_PREOP, 0x82: NMT_PREOP}
        if cs not in new:
            self.stats.malformed += 1
            return
        for node in self.nmt:
            if target in (0, node):
                self.nmt[node] = new[cs]
                if cs in (0x81, 0x82):
                    self._send(HEARTBEAT_BASE + node, bytes([NMT_BOOT]))

    def _emcy(self, node: int, code: int) -> None:
        self._send(EMCY_BASE + node, struct.pack("<HB5x", code, 0x01))
        self.stats.emcy_sent += 1

    def _on_sync(self) -> None:
        self.cycle += 1
        stats = self.stats
        stats.syncs += 1
        k = self.cycle
        plant = self.plant
        q = plant.joint_angles()
        faults = self.faults
        idle = faults.idle
        # faults raised by the plan, and the watchdogs
        for f in () if idle else faults.drive_faults_at(k):
            for d in self.drives:
                if d.cfg.node_id == f.node_id and d.sm.fault(EMCY_INJECTED, f.cause_cycles > 0):
                    self._emcy(f.node_id, EMCY_INJECTED)
        hb_age = self._master_hb_age
        if hb_age is not None:
            self._master_hb_age = hb_age = hb_age + 1
        nmt = self.nmt
        cycles_of = self._cycles_of
        rpdo_timeout = self.cfg.rpdo_timeout_cycles
        for (d, _, node), values in zip(self._rpdo_of, self._drive_values, strict=True):
            sm = d.sm
            if sm.fault_cause_present and not faults.fault_cause_present(node, k):
                sm.clear_cause()
            if nmt[node] != NMT_OPERATIONAL:
                continue
            d.rpdo_age += 1
            if sm.torque_enabled and d.rpdo_age > rpdo_timeout and sm.fault(EMCY_RPDO_TIMEOUT):
                self._emcy(node, EMCY_RPDO_TIMEOUT)
            ms = values[_CONSUMER_HB] & 0xFFFF  # type: ignore[operator]
            hb_limit = cycles_of.get(ms)
            if hb_limit is None:
                hb_limit = self._cycles(ms)
            if (
                sm.torque_enabled
                and hb_limit
                and hb_age is not None
                and hb_age > hb_limit
                and sm.fault(EMCY_HEARTBEAT)
            ):
                self._emcy(node, EMCY_HEARTBEAT)
        # sample and send TPDOs (state at SYNC k)
        cell = self.load_cell
        cell.frozen = not idle and faults.load_cell_frozen(k)
        force = plant.load_cell()
        cell.sample(force if idle else force + faults.load_cell_offset(k))
        for d, qi in zip(self.drives, q, strict=True):
            d.sample(qi)
        bus, frame = self.bus, self._frame
        for _, _, node, tpdo in self._cyclic:
            if nmt[node] == NMT_OPERATIONAL:
                cob = tpdo.sends_on()
                if cob is None:
                    continue
                if idle:  # _send without the fault checks
                    bus.send(frame(cob, tpdo.pack()))
                    stats.frames_out += 1
                    continue
                for c, data in faults.tpdo(node, k, cob, tpdo.pack()):
                    self._send(c, data)
        if not idle:
            for c, data in faults.due(k):
                self._send(c, data)
        # heartbeats (producer time in ms, counted in cycles), each node at its own phase
        # so that they do not all land in one cycle
        for _, values, node, _ in self._cyclic:
            ms = values[_PRODUCER_HB]
            period = cycles_of.get(ms)  # type: ignore[call-overload]
            if period is None:
                period = self._cycles(ms)  # type: ignore[arg-type]
            if period and k % period == node % period:
                self._send(HEARTBEAT_BASE + node, bytes([nmt[node]]))
        # latch targets, fault reaction completes, physics (N m per ‰: each drive's own
        # 0x6076 and 0x6091, from its EDS)
        drives = self.drives
        tau = tuple([d.latch() * d.joint_torque_per_permille for d in drives])
        for d in drives:
            d.sm.tick()
        plant.step(tau)  # type: ignore[arg-type]

    def _cycles(self, ms: int) -> int:
        """A time in ms as a number of SYNC cycles (memoised: it runs every cycle)."""
        c = self._cycles_of.get(ms)
        if c is None:
            c = self._cycles_of[ms] = round(ms * 1e-3 / self.plant.Ts) if ms else 0
        return c
