"""The emulator's part of a scenario file: fault injection and external pushes.

```yaml
faults:                         # all optional; cycles are SYNC counts (1 ms)
  seed: 1
  drop_rate: 0.001              # any TPDO lost with this probability
  drop: [{node: 2, start: 1000, stop: 1010}]       # a burst of lost TPDOs
  delay: [{node: 3, cycles: 2}]                     # TPDOs of node 3 arrive 2 cycles late
  corrupt_rate: 0.0             # one bit of a TPDO's payload flipped
  silence: [{node: 10, start: 5000}]                # node sends nothing (stop: -1 = for good)
  drive_faults: [{node: 1, at: 6000, cause_cycles: 100}]  # EMCY + fault; cause lasts 100 cycles
  freeze_load_cell: [{start: 7000, stop: 7100}]     # the cell stops updating
pushes:                         # external forces on links, world frame [N], times [s]
  - {link: 2, start: 10.0, stop: 12.0, force: [0.0, 15.0], at: 0.5, ramp: 0.2}
```
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hpfc_hil.config.schema import choice, load_yaml, number, vector
from sim_bus.faults import DriveFault, FaultPlan, NodeWindow, Window
from sim_bus.pybullet_arm import Push


@dataclass(frozen=True)
class NodeWindowCfg:
    node: int = number(ge=1, le=127)
    start: int = number(ge=0, le=10**9)
    stop: int = number(ge=-1, le=10**9, default=-1, doc="-1: to the end")


@dataclass(frozen=True)
class WindowCfg:
    start: int = number(ge=0, le=10**9)
    stop: int = number(ge=-1, le=10**9, default=-1)


@dataclass(frozen=True)
class DelayCfg:
    node: int = number(ge=1, le=127)
    cycles: int = number(ge=1, le=1000)


@dataclass(frozen=True)
class DriveFaultCfg:
    node: int = number(ge=1, le=127)
    at: int = number(ge=1, le=10**9)
    cause_cycles: int = number(ge=0, le=10**9, default=0)


@dataclass(frozen=True)
class FaultsCfg:
    seed: int = number(ge=0, le=2**31, default=0)
    drop_rate: float = number(ge=0.0, le=1.0, default=0.0)
    drop: tuple[NodeWindowCfg, ...] = vector(None, min_length=0, default=())
    delay: tuple[DelayCfg, ...] = vector(None, min_length=0, default=())
    corrupt_rate: float = number(ge=0.0, le=1.0, default=0.0)
    silence: tuple[NodeWindowCfg, ...] = vector(None, min_length=0, default=())
    drive_faults: tuple[DriveFaultCfg, ...] = vector(None, min_length=0, default=())
    freeze_load_cell: tuple[WindowCfg, ...] = vector(None, min_length=0, default=())


@dataclass(frozen=True)
class PushCfg:
    link: int = number(ge=1, le=3)
    start: float = number(ge=0.0, le=1e6)
    stop: float = number(ge=0.0, le=1e6)
    force: tuple[float, ...] = vector(2, ge=-1e4, le=1e4)
    at: float = number(ge=0.0, le=1.0, default=1.0)
    ramp: float = number(ge=0.0, le=100.0, default=0.2)
    frame: str = choice("world", "link", default="world")


@dataclass(frozen=True)
class EmulatorScenario:
    faults: FaultsCfg = FaultsCfg()
    pushes: tuple[PushCfg, ...] = vector(None, min_length=0, default=())

    def fault_plan(self) -> FaultPlan:
        f = self.faults

        def win(start: int, stop: int) -> Window:
            return Window(start, None if stop < 0 else stop)

        return FaultPlan(
            seed=f.seed,
            drop_rate=f.drop_rate,
            drop=tuple(NodeWindow(d.node, win(d.start, d.stop)) for d in f.drop),
            delay=tuple((d.node, d.cycles) for d in f.delay),
            corrupt_rate=f.corrupt_rate,
            silence=tuple(NodeWindow(s.node, win(s.start, s.stop)) for s in f.silence),
            drive_faults=tuple(DriveFault(d.node, d.at, d.cause_cycles) for d in f.drive_faults),
            freeze_load_cell=tuple(win(w.start, w.stop) for w in f.freeze_load_cell),
        )

    def plant_pushes(self) -> tuple[Push, ...]:
        return pushes_of(self.pushes)


def pushes_of(cfgs: tuple[PushCfg, ...]) -> tuple[Push, ...]:
    return tuple(Push(p.link, p.start, p.stop, (p.force[0], p.force[1]), p.at, p.ramp, p.frame) for p in cfgs)


def load_emulator_scenario(path: str | Path) -> EmulatorScenario:
    return load_yaml(path, EmulatorScenario)
