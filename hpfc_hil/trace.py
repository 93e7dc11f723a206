"""Sequences of references (phases) and the full-rate record of a run."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from hpfc_hil.control.types import Command, Measurement, References
from hpfc_hil.kinematics import PlanarArm3


@dataclass(frozen=True)
class Phase:
    """Hold ``refs`` for ``duration`` seconds."""

    duration: float
    refs: References


def cycles(phases: list[Phase], Ts: float) -> int:
    return sum(round(p.duration / Ts) for p in phases)


def references_per_cycle(phases: list[Phase], Ts: float) -> Iterator[References]:
    for p in phases:
        for _ in range(round(p.duration / Ts)):
            yield p.refs


@dataclass
class Trace:
    """Full-rate record of a run (one row per cycle)."""

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    force: np.ndarray
    force_filtered: np.ndarray
    X: np.ndarray
    X_ref: np.ndarray
    tau_d_hat: np.ndarray
    saturated: np.ndarray
    mode: np.ndarray
    q_ref: np.ndarray | None = None  #: joint set point [rad] (None in hand-made traces)
    fx_ref: np.ndarray | None = None  #: F_x^ref [N]


class TraceRecorder:
    """Pre-allocated arrays filled one cycle at a time."""

    def __init__(self, n: int, Ts: float, arm: PlanarArm3):
        self.arm = arm
        self.k = 0
        self._v = {k: np.zeros((n, 3)) for k in ("q", "tau", "X", "X_ref", "tau_d_hat", "saturated", "q_ref")}
        self._t = np.arange(n) * Ts
        self._force = np.zeros(n)
        self._force_f = np.zeros(n)
        self._fx_ref = np.zeros(n)
        self._mode = np.zeros(n, dtype=np.int8)

    def add(self, meas: Measurement, cmd: Command, refs: References) -> None:
        k, v, it = self.k, self._v, cmd.internals
        v["q"][k] = meas.q
        v["tau"][k] = cmd.tau
        v["X"][k] = self.arm.fk(meas.q)
        v["X_ref"][k] = it.X_ref
        v["tau_d_hat"][k] = it.tau_d_hat
        v["saturated"][k] = it.saturated
        v["q_ref"][k] = it.q_ref
        self._fx_ref[k] = refs.fx
        self._force[k] = meas.force
        self._force_f[k] = it.force_filtered
        self._mode[k] = int(refs.mode)
        self.k += 1

    def trace(self) -> Trace:
        n = self.k
        return Trace(
            t=self._t[:n],
            force=self._force[:n],
            force_filtered=self._force_f[:n],
            fx_ref=self._fx_ref[:n],
            mode=self._mode[:n],
            **{k: a[:n] for k, a in self._v.items()},
        )
