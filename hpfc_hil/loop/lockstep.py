"""The closed loop through the CAN stack in lockstep: SYNC → TPDOs → controller → RPDO.

One loop for everything: :func:`run_over_bus` runs the daemon's own cycle code
(:class:`hpfc_hil.loop.control_loop.ControlLoop`) on the lockstep clock, with
:class:`ScriptedSupervisor` in the supervisor's seat. The loop owns time: here simulated
time, the next SYNC as soon as the plant has answered. With the emulator in the same
process, ``pump`` hands it the frames just sent (single-threaded and deterministic); with
the emulator elsewhere, ``read_timeout`` waits for its TPDOs.

The scripted supervisor is a pass-through: each cycle's references come from the run's
phases, the controller's torque goes to the drives unchanged (the controller saturates
it, the driver clamps it at 0x6072), and nothing faults. That is what the paper's
experiments need — the baselines are run as the paper ran them, past the daemon's
collision threshold (DRAC peaks above 100 N on the stiff mount) — and what the bus
tests assert against. The daemon's supervisor (modes, requests, faults) is tested on the
same loop with the real :class:`~hpfc_hil.loop.supervisor.Supervisor` (tests/loop/test_rt_loop.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.arm_io import ArmIO, ArmReading
from hpfc_base.kinematics import PlanarArm3, Vec3
from hpfc_hil.control import Controller, References, RefMode
from hpfc_hil.loop.control_loop import ControlLoop, LockstepClock
from hpfc_hil.loop.supervisor import CycleInput, Mode
from hpfc_hil.loop.trace import Phase, Rows, Trace, TraceRecorder, cycles, references_per_cycle


@dataclass(frozen=True)
class ScriptedLimits:
    """The supervisor limits the loop reads: a lockstep clock never skips a deadline."""

    missed_limit: int = 1 << 62


class ScriptedSupervisor:
    """The supervisor's seat for a scripted run: the phases' references cycle by cycle,
    the torque passed through. ``mode`` says which phase runs (``position`` for joint
    and workspace phases, ``force`` for force control), for the loop's fault ring."""

    def __init__(self, phases: list[Phase], Ts: float):
        self._refs = references_per_cycle(phases, Ts)
        self.limits = ScriptedLimits()
        self.mode = Mode.POSITION
        self.fault_reason = ""

    def begin_cycle(self) -> References:
        refs = next(self._refs)
        self.mode = Mode.FORCE if refs.mode == RefMode.FORCE else Mode.POSITION
        return refs

    def end_cycle(self, inp: CycleInput, tau: Vec3) -> Vec3:
        return tau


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
    n = cycles(phases, Ts)
    rec = TraceRecorder(n, Ts, arm)
    sent = Rows(n, 3, np.int32)
    loop = ControlLoop(
        io,
        controller,
        ScriptedSupervisor(phases, Ts),  # type: ignore[arg-type]  # the supervisor's interface
        LockstepClock(pump, read_timeout),
        ring=0,  # a scripted run never faults: no fault ring
        period=Ts,
    )

    add_sent, add_trace, step = sent.add, rec.add, loop.step
    loop.start(q_observer0, freeze_gc=False)
    for _ in range(n):
        res = step()
        add_sent(res.permille)
        if on_reading is not None:
            on_reading(res.reading)
        add_trace(res.measurement, res.command, res.references)
    permille = np.zeros((n, 3), dtype=np.int32)  # a row per cycle of the run, recorded or not
    done = sent.array()
    permille[: len(done)] = done
    return BusRun(rec.trace(), loop.stats.incomplete_reads, permille)
