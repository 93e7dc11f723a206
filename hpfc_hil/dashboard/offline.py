"""A run's record → ``.rrd`` with the dashboard's blueprint, and/or ``.mcap`` for Foxglove.

Inputs:

* a reproduction CSV (``hpfc reproduce``: one row per cycle, columns named in
  :data:`hpfc_hil.experiments.reproduce.CSV_COLUMNS`). The CSV has no supervisor mode: the
  reference mode is shown instead (joint → ``position``, workspace → ``hold``, force →
  ``force``); its pose is the forward kinematics of the measured q; it has no loop timing
  (shown as 0);
* a raw telemetry file (``.bin``: concatenated samples of ``telemetry.SAMPLE.size`` bytes, as ``hpfc dashboard
  --record-raw`` writes them from a live stream).

:func:`convert` reads the input once into telemetry rows and feeds both sinks from them;
Rerun is imported only when a ``.rrd`` is asked for (the MCAP path does without it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hpfc_hil.config import RobotConfig
from hpfc_hil.dashboard.mcap_sink import McapSink, McapSummary
from hpfc_hil.service.telemetry import DTYPE, MODES, VERSION, decode_many

#: RefMode (0 joint, 1 workspace, 2 force) → supervisor mode index
_REF_TO_MODE = np.array([MODES.index("position"), MODES.index("hold"), MODES.index("force")])
_NEEDED = ("t", "mode", "q1", "tau1", "F_filt", "x", "x_ref", "tau_d1")


def rows_from_csv(path: Path, sample_time: float) -> np.ndarray:
    """A reproduction CSV as telemetry rows; ValueError names what is missing."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    names = data.dtype.names or ()
    missing = [c for c in _NEEDED if c not in names]
    if missing:
        raise ValueError(
            f"{path}: column {missing[0]!r} missing; accepted: a CSV written by `hpfc reproduce`"
        )
    n = data.size
    rows = np.zeros(n, dtype=DTYPE)
    rows["version"] = VERSION
    rows["cycle"] = np.round(data["t"] / sample_time).astype(np.int64) + 1
    rows["t"] = data["t"]
    rows["mode"] = _REF_TO_MODE[np.clip(data["mode"].astype(int), 0, 2)]
    sat = sum((data[f"sat{i + 1}"] > 0.5).astype(np.uint8) << i for i in range(3))
    rows["saturated"] = sat

    def vec(prefix: str, suffix: str = "") -> np.ndarray:
        return np.column_stack([data[f"{prefix}{i}{suffix}"] for i in (1, 2, 3)])

    rows["q_hat"] = vec("q")
    rows["tau"] = vec("tau")
    rows["tau_d_hat"] = vec("tau_d")
    rows["X_hat"] = np.column_stack([data["x"], data["y"], data["phi"]])
    rows["X_ref"] = np.column_stack([data["x_ref"], data["y_ref"], data["phi_ref"]])
    rows["force"] = data["F_filt"]
    if "q_ref1" in names:
        rows["q_ref"] = vec("q_ref")
        rows["fx_ref"] = np.nan_to_num(data["fx_ref"])
    else:
        rows["q_ref"] = np.nan
    return rows


def read_rows(path: Path, sample_time: float) -> np.ndarray:
    if path.suffix == ".csv":
        return rows_from_csv(path, sample_time)
    if path.suffix == ".bin":
        return decode_many(path.read_bytes())
    raise ValueError(f"{path}: accepted: a reproduction .csv or a raw telemetry .bin")


@dataclass(frozen=True)
class Converted:
    rows: int  #: telemetry rows read (and written to each output)
    mcap: McapSummary | None = None  #: what the .mcap holds, if one was written


def convert(
    src: Path,
    robot: RobotConfig,
    *,
    rrd: Path | None = None,
    mcap: Path | None = None,
    window: float = 10.0,
    mount_x: float | None = 0.48,
    batch: int = 10_000,
) -> Converted:
    """Read ``src`` once and write it to ``rrd`` and/or ``mcap`` (at least one)."""
    if rrd is None and mcap is None:
        raise ValueError(f"{src}: no output; accepted: a .rrd, a .mcap or both")
    rows = read_rows(src, robot.sample_time)
    outputs: list = []
    sink = None
    try:
        if rrd is not None:
            from hpfc_hil.dashboard.columns import TelemetryLogger  # noqa: PLC0415 - Rerun loads only here
            from hpfc_hil.dashboard.layout import blueprint  # noqa: PLC0415
            from hpfc_hil.dashboard.sinks import open_sink  # noqa: PLC0415

            sink = open_sink(blueprint(window), save=rrd, recording_name=src.stem)
            logger = TelemetryLogger(sink.file, robot)  # type: ignore[arg-type]
            logger.static(mount_x)
            outputs.append(logger)
        mcap_sink = McapSink(mcap, robot, source=src.name) if mcap is not None else None
        if mcap_sink is not None:
            outputs.append(mcap_sink)
        try:
            for i in range(0, rows.size, batch):
                for out in outputs:
                    out.send(rows[i : i + batch])
        finally:
            summary = mcap_sink.close() if mcap_sink is not None else None
    finally:
        if sink is not None:
            sink.close()
    return Converted(int(rows.size), summary)


def to_rrd(
    src: Path,
    dst: Path,
    robot: RobotConfig,
    window: float = 10.0,
    mount_x: float | None = 0.48,
    batch: int = 10_000,
) -> int:
    """Write ``src`` to ``dst`` (.rrd); returns the rows written."""
    return convert(src, robot, rrd=dst, window=window, mount_x=mount_x, batch=batch).rows


def to_mcap(src: Path, dst: Path, robot: RobotConfig, batch: int = 10_000) -> McapSummary:
    """Write ``src`` (a reproduction .csv or a raw .bin) to ``dst`` (.mcap)."""
    summary = convert(src, robot, mcap=dst, batch=batch).mcap
    assert summary is not None
    return summary
