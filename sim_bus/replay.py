"""Replaying a recorded bus log (candump format) as the devices' side of the bus.

``RecordedDevices`` reads a log written by :class:`drivers.bus_open.BusTap` on the
master's side, groups the frames the devices sent by SYNC cycle, and plays one cycle's
frames each time it is pumped after a SYNC. A deterministic controller fed a replay of
its own run sends the same RPDOs again, frame for frame.
"""

from __future__ import annotations

from pathlib import Path

import can

from drivers.bus_config import BusConfig
from drivers.bus_open import produced_ids


def frames_by_cycle(
    path: str | Path, cfg: BusConfig
) -> tuple[list[list[can.Message]], list[list[can.Message]]]:
    """(device frames, master frames) of each SYNC cycle of a log; index 0 is what came
    before the first SYNC (bring-up)."""
    master_ids = produced_ids(cfg, "master")
    dev: list[list[can.Message]] = [[]]
    mas: list[list[can.Message]] = [[]]
    for msg in can.LogReader(str(path)):
        if msg.arbitration_id == cfg.sync_cob_id:
            dev.append([])
            mas.append([])
        (mas if msg.arbitration_id in master_ids else dev)[-1].append(msg)
    return dev, mas


class RecordedDevices:
    """Plays the devices' recorded frames, one SYNC cycle per :meth:`pump`."""

    def __init__(self, bus: can.BusABC, path: str | Path, cfg: BusConfig):
        self.bus = bus
        self.cycles, self.master_frames = frames_by_cycle(path, cfg)
        self.k = 0

    def pump(self) -> int:
        self.k += 1
        frames = self.cycles[self.k] if self.k < len(self.cycles) else []
        for m in frames:
            self.bus.send(can.Message(arbitration_id=m.arbitration_id, data=m.data, is_extended_id=False))
        return len(frames)
