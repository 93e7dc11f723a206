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
  offset_load_cell: [{start: 8000, stop: 8100, force: -3.0}]  # its reading off by -3 N
pushes:                         # external forces on links, world frame [N], times [s]
  - {link: 2, start: 10.0, stop: 12.0, force: [0.0, 15.0], at: 0.5, ramp: 0.2}
```

Checked on load, beyond each value's range: a window's ``stop`` is -1 or after its
``start``; a push's ``stop`` is after its ``start``; every fault names a node of the bus
(``drive_faults``: a drive; ``drop``, ``delay``, ``silence``: a drive or the load cell).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from drivers.bus_config import BusConfig, load_bus
from hpfc_base.schema import ConfigError, choice, load_yaml, number, vector
from sim_bus.faults import CellOffset, DriveFault, FaultPlan, NodeWindow, Window
from sim_bus.pybullet_arm import Push


def _check_window(start: int, stop: int) -> None:
    """``[start, stop)`` in cycles: ``stop`` is -1 (to the end) or after ``start``."""
    if stop != -1 and stop <= start:
        raise ConfigError(
            "stop",
            stop,
            f"-1 (to the end) or a cycle > start = {start} (the window is [start, stop))",
            "is not after start" if stop == start else "is before start",
        )


@dataclass(frozen=True)
class NodeWindowCfg:
    node: int = number(ge=1, le=127)
    start: int = number(ge=0, le=10**9)
    stop: int = number(ge=-1, le=10**9, default=-1, doc="-1: to the end")

    def __post_init__(self) -> None:
        _check_window(self.start, self.stop)


@dataclass(frozen=True)
class WindowCfg:
    start: int = number(ge=0, le=10**9)
    stop: int = number(ge=-1, le=10**9, default=-1, doc="-1: to the end")

    def __post_init__(self) -> None:
        _check_window(self.start, self.stop)


@dataclass(frozen=True)
class OffsetCfg:
    start: int = number(ge=0, le=10**9)
    force: float = number(ge=-1e4, le=1e4, doc="added to the reading [N]")
    stop: int = number(ge=-1, le=10**9, default=-1, doc="-1: to the end")

    def __post_init__(self) -> None:
        _check_window(self.start, self.stop)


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
    offset_load_cell: tuple[OffsetCfg, ...] = vector(None, min_length=0, default=())


@dataclass(frozen=True)
class PushCfg:
    link: int = number(ge=1, le=3)
    start: float = number(ge=0.0, le=1e6)
    stop: float = number(ge=0.0, le=1e6)
    force: tuple[float, ...] = vector(2, ge=-1e4, le=1e4)
    at: float = number(ge=0.0, le=1.0, default=1.0)
    ramp: float = number(ge=0.0, le=100.0, default=0.2)
    frame: str = choice("world", "link", default="world")

    def __post_init__(self) -> None:
        if not self.stop > self.start:
            raise ConfigError(
                "stop",
                self.stop,
                f"a time > start = {self.start:g} s",
                "is not after start" if self.stop == self.start else "is before start",
            )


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
            offset_load_cell=tuple(CellOffset(win(o.start, o.stop), o.force) for o in f.offset_load_cell),
        )

    def plant_pushes(self) -> tuple[Push, ...]:
        return pushes_of(self.pushes)

    def check_nodes(self, bus: BusConfig) -> None:
        """Raise :class:`ConfigError` (key path relative to the file) for a fault on a
        node the bus does not have: ``drive_faults`` need a drive, ``drop``, ``delay``
        and ``silence`` a drive or the load cell (the nodes that send TPDOs)."""
        drives = tuple(d.node_id for d in bus.drives)
        senders = (*drives, bus.load_cell.node_id)
        f = self.faults
        for key, entries, allowed, what in (
            ("drop", f.drop, senders, "a drive or the load cell"),
            ("delay", f.delay, senders, "a drive or the load cell"),
            ("silence", f.silence, senders, "a drive or the load cell"),
            ("drive_faults", f.drive_faults, drives, "a drive"),
        ):
            for i, entry in enumerate(entries):
                if entry.node not in allowed:
                    raise ConfigError(
                        f"faults.{key}[{i}].node",
                        entry.node,
                        f"the node id of {what} in bus.yaml: one of {', '.join(map(str, allowed))}",
                        f"is not {what} of the bus",
                    )


def pushes_of(cfgs: tuple[PushCfg, ...]) -> tuple[Push, ...]:
    return tuple(Push(p.link, p.start, p.stop, (p.force[0], p.force[1]), p.at, p.ramp, p.frame) for p in cfgs)


def load_emulator_scenario(path: str | Path, bus: BusConfig | None = None) -> EmulatorScenario:
    """Load and check a scenario file for the emulator on ``bus`` (default:
    ``bus.yaml`` of the config dir); every problem is a :class:`ConfigError` naming the
    file, the key path, the value and the accepted range."""
    scenario = load_yaml(path, EmulatorScenario)
    try:
        scenario.check_nodes(bus if bus is not None else load_bus())
    except ConfigError as e:
        raise ConfigError(f"{Path(path).name}: {e.path}", e.value, e.accepted, e.problem) from None
    return scenario
