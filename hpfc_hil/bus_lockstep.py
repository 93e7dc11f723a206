"""The closed loop through the CAN stack in lockstep: SYNC → TPDOs → controller → RPDO.

The loop owns time: here simulated time, the next SYNC as soon as the plant has
answered. With the emulator in the same process, ``pump`` hands it the frames just sent
(single-threaded and deterministic); with the emulator elsewhere, ``read_timeout`` waits
for its TPDOs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.arm_io import ArmIO, ArmReading
from hpfc_hil.control import Controller, Measurement
from hpfc_hil.kinematics import PlanarArm3, Vec3
from hpfc_hil.trace import Phase, Trace, TraceRecorder, cycles, references_per_cycle


@dataclass
class BusRun:
    trace: Trace
    readings_incomplete: int  #: cycles where a TPDO was missing
    permille: np.ndarray  #: what each RPDO carried, per cycle


def run_over_bus(
    controller: Controller,
    io: ArmIO,
    phases: list[Phase],
    arm: PlanarArm3,
    Ts: float,
    q_observer0: Vec3,
    pump: Callable[[], object] | None = None,
    read_timeout: float = 0.0,
    on_reading: Callable[[ArmReading], None] | None = None,
) -> BusRun:
    controller.reset(q_observer0)
    n = cycles(phases, Ts)
    rec = TraceRecorder(n, Ts, arm)
    sent = np.zeros((n, 3), dtype=np.int32)
    incomplete = 0
    io.heartbeat()
    for k, refs in enumerate(references_per_cycle(phases, Ts)):
        io.sync()
        if pump is not None:
            pump()
        r = io.read(read_timeout)
        incomplete += not r.complete
        if on_reading is not None:
            on_reading(r)
        meas = Measurement(r.q, r.force)
        cmd = controller.update(meas, refs)
        sent[k] = io.write(cmd.tau)
        io.heartbeat_if_due(Ts)
        rec.add(meas, cmd, refs)
    return BusRun(rec.trace(), incomplete, sent)
