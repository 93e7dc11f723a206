"""Sequences of references (phases) and the full-rate record of a run."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from hpfc_base.kinematics import PlanarArm3
from hpfc_hil.control.types import Command, Measurement, References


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


def column_views(
    rows: np.ndarray, vectors: tuple[str, ...], scalars: tuple[str, ...]
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Named views of a record kept one row per cycle: each of ``vectors`` three columns
    wide, in order, then each of ``scalars`` one column."""
    vec = {f: rows[:, 3 * j : 3 * j + 3] for j, f in enumerate(vectors)}
    base = 3 * len(vectors)
    return vec, {f: rows[:, base + j] for j, f in enumerate(scalars)}


class TraceRecorder:
    """Pre-allocated, filled one cycle at a time: one row of one array per cycle (a single
    store), split into the trace's arrays at the end."""

    VEC = ("q", "tau", "X", "X_ref", "tau_d_hat", "saturated", "q_ref")
    SCALAR = ("fx_ref", "force", "force_filtered", "mode")

    def __init__(self, n: int, Ts: float, arm: PlanarArm3):
        self.arm = arm
        self.k = 0
        self._t = np.arange(n) * Ts
        self._rows = np.zeros((n, 3 * len(self.VEC) + len(self.SCALAR)))

    def add(self, meas: Measurement, cmd: Command, refs: References) -> None:
        it = cmd.internals
        self._rows[self.k] = (
            *meas.q,
            *cmd.tau,
            *self.arm.fk(meas.q),
            *it.X_ref,
            *it.tau_d_hat,
            *it.saturated,
            *it.q_ref,
            refs.fx,
            meas.force,
            it.force_filtered,
            int(refs.mode),
        )
        self.k += 1

    def trace(self) -> Trace:
        n = self.k
        vec, scalar = column_views(self._rows[:n], self.VEC, self.SCALAR)
        return Trace(
            t=self._t[:n],
            fx_ref=scalar["fx_ref"].copy(),
            force=scalar["force"].copy(),
            force_filtered=scalar["force_filtered"].copy(),
            mode=scalar["mode"].astype(np.int8),
            **{f: np.ascontiguousarray(a) for f, a in vec.items()},
        )
