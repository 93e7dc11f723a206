"""Recorded runs for ``reference.recordings``: the reproduction's CSV (``hpfc reproduce``,
or a real arm's log with the same columns) or the project's MCAP (``hpfc dashboard
--mcap``, ``hpfc_hil.dashboard.offline.to_mcap``), as columns named like the CSV's.

From an MCAP: ``t`` is the loop's time (``/hpfc/loop``), ``mode`` is 2 (force control)
where the supervisor's mode is ``force`` and -1 elsewhere (``/hpfc/status``), ``F_filt``
the low-passed force (``/hpfc/force``), ``x``, ``y``, ``phi`` the tip pose (``/hpfc/task``),
``q1..3`` the IDOB's joint angles and ``tau1..3`` the torques sent (``/hpfc/joints``).
Telemetry carries float32 values and no raw load-cell force: ``F`` is not in an MCAP.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hpfc_hil.control import RefMode

#: MCAP topic → (field, index or None) per CSV column
_MCAP_COLUMNS: dict[str, tuple[str, str, int | None]] = {
    "t": ("/hpfc/loop", "t", None),
    "F_filt": ("/hpfc/force", "force", None),
    "x": ("/hpfc/task", "X_hat", 0),
    "y": ("/hpfc/task", "X_hat", 1),
    "phi": ("/hpfc/task", "X_hat", 2),
    "q1": ("/hpfc/joints", "q_hat", 0),
    "q2": ("/hpfc/joints", "q_hat", 1),
    "q3": ("/hpfc/joints", "q_hat", 2),
    "tau1": ("/hpfc/joints", "tau", 0),
    "tau2": ("/hpfc/joints", "tau", 1),
    "tau3": ("/hpfc/joints", "tau", 2),
}


class RecordingError(ValueError):
    """A recording that cannot be read, or lacks a column asked for."""


def read_recording(path: Path, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """``t``, ``mode`` and ``columns`` of the recording at ``path`` (.csv or .mcap)."""
    if path.suffix == ".mcap":
        return _read_mcap(path, columns)
    try:
        data = np.genfromtxt(path, delimiter=",", names=True)
    except (OSError, ValueError) as e:
        raise RecordingError(f"cannot be read ({e})") from None
    names = data.dtype.names or ()
    for c in ("t", "mode", *columns):
        if c not in names:
            raise RecordingError(f"has no column {c!r}")
    return {c: np.asarray(data[c], dtype=float) for c in ("t", "mode", *columns)}


def _read_mcap(path: Path, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    try:
        from mcap.exceptions import McapError  # noqa: PLC0415 - the dashboard extra
        from mcap.reader import make_reader  # noqa: PLC0415
    except ImportError:
        raise RecordingError(
            "is an MCAP, which needs the dashboard extra: pip install 'hpfc-hil[dashboard]'"
        ) from None

    for c in columns:
        if c not in _MCAP_COLUMNS:
            raise RecordingError(f"an MCAP has no column {c!r} (its columns: {', '.join(_MCAP_COLUMNS)})")
    wanted = {"/hpfc/status"} | {_MCAP_COLUMNS[c][0] for c in ("t", *columns)}
    rows: dict[str, dict[int, dict]] = {t: {} for t in wanted}
    try:
        with path.open("rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages(topics=sorted(wanted)):
                rows[channel.topic][message.log_time] = json.loads(message.data)
    except (OSError, McapError, ValueError) as e:
        raise RecordingError(f"cannot be read as MCAP ({e})") from None
    stamps = sorted(set.intersection(*(set(r) for r in rows.values()))) if rows else []
    if not stamps:
        raise RecordingError("has no telemetry rows on " + ", ".join(sorted(wanted)))
    out = {
        "mode": np.array(
            [int(RefMode.FORCE) if rows["/hpfc/status"][s]["mode"] == "force" else -1 for s in stamps],
            dtype=float,
        )
    }
    for c in ("t", *columns):
        topic, field, index = _MCAP_COLUMNS[c]
        vals = [rows[topic][s][field] for s in stamps]
        out[c] = np.array([v if index is None else v[index] for v in vals], dtype=float)
    return out
