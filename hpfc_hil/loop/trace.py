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


class Rows:
    """A pre-allocated array filled one row per cycle: rows are kept as tuples and stored
    ``chunk`` at a time (one conversion of many tuples costs a fraction of as many row
    stores); :meth:`array` has every row added so far."""

    __slots__ = ("_buf", "_chunk", "_rows", "k")

    def __init__(self, n: int, width: int, dtype: type | np.dtype = float, chunk: int = 512):
        self._rows = np.zeros((n, width), dtype=dtype)
        self._buf: list[tuple] = []
        self._chunk = chunk
        self.k = 0  #: rows added

    def add(self, row: tuple) -> None:
        buf = self._buf
        buf.append(row)
        self.k += 1
        if len(buf) >= self._chunk:
            self._store()

    def _store(self) -> None:
        buf = self._buf
        if buf:
            self._rows[self.k - len(buf) : self.k] = np.array(buf, dtype=self._rows.dtype)
            buf.clear()

    def array(self) -> np.ndarray:
        """The rows added so far (a view of the pre-allocated array)."""
        self._store()
        return self._rows[: self.k]


class TraceRecorder:
    """Pre-allocated, filled one cycle at a time: one row of one array per cycle, split
    into the trace's arrays at the end."""

    VEC = ("q", "tau", "X", "X_ref", "tau_d_hat", "saturated", "q_ref")
    SCALAR = ("fx_ref", "force", "force_filtered", "mode")

    def __init__(self, n: int, Ts: float, arm: PlanarArm3):
        self.arm = arm
        self._t = np.arange(n) * Ts
        self._rows = Rows(n, 3 * len(self.VEC) + len(self.SCALAR))

    @property
    def k(self) -> int:
        """Cycles recorded."""
        return self._rows.k

    def add(self, meas: Measurement, cmd: Command, refs: References) -> None:
        it = cmd.internals
        self._rows.add(
            (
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
        )

    def trace(self) -> Trace:
        rows = self._rows.array()
        vec, scalar = column_views(rows, self.VEC, self.SCALAR)
        return Trace(
            t=self._t[: len(rows)],
            fx_ref=scalar["fx_ref"].copy(),
            force=scalar["force"].copy(),
            force_filtered=scalar["force_filtered"].copy(),
            mode=scalar["mode"].astype(np.int8),
            **{f: np.ascontiguousarray(a) for f, a in vec.items()},
        )
