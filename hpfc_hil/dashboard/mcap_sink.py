"""Telemetry rows → an MCAP file that Foxglove opens: JSON messages with JSON Schema schemas.

:class:`McapSink` takes the same record arrays of :data:`hpfc_hil.service.telemetry.DTYPE`
that :class:`~hpfc_hil.dashboard.columns.TelemetryLogger` sends to Rerun (one row per
cycle, from :func:`~hpfc_hil.service.telemetry.decode_many` live or
:func:`~hpfc_hil.dashboard.offline.read_rows` offline), so both sinks are fed from one
decode. It has the two methods the :class:`~hpfc_hil.dashboard.bridge.Bridge` calls on a
logger (``send`` and ``event``) and can stand beside the Rerun loggers in its list.

Every row becomes one message on each of the :data:`TOPICS` (``/hpfc/joints``,
``/hpfc/task``, ``/hpfc/force``, ``/hpfc/loop``, ``/hpfc/status``), with ``log_time`` and
``publish_time`` the row's loop time ``t`` in nanoseconds and ``sequence`` its cycle: the
file's time range is the run's. Mode changes seen in the rows, and the texts given to
:meth:`McapSink.event` (fault reasons, accepted commands), go to ``/hpfc/events`` as
``foxglove.Log`` messages — the lines of the Rerun text log. Fields and units:
docs/telemetry.md, whose tables are :func:`schema_tables` (tests/dashboard/test_mcap.py checks).

A value that is not finite (NaN: a reproduction CSV of an older format has no ``q_ref``)
is left out of its message rather than written as the invalid JSON ``NaN``; the field is
then absent from that message (a gap in a Foxglove plot). A row whose ``t`` is negative or
not finite has no valid MCAP time: it is skipped and counted in ``skipped``.

Rerun is not imported here.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

from hpfc_hil.config import RobotConfig
from hpfc_hil.dashboard.events import mode_changes
from hpfc_hil.service.telemetry import MODES, VERSION

log = logging.getLogger(__name__)

#: foxglove.LogLevel of the dashboard's text-log levels
LOG_LEVELS = {"DEBUG": 1, "INFO": 2, "WARN": 3, "WARNING": 3, "ERROR": 4, "FATAL": 5}
EVENTS_TOPIC = "/hpfc/events"
EVENTS_SCHEMA = "foxglove.Log"
LOG_NAME = "hpfc"  #: foxglove.Log ``name`` of every event


@dataclass(frozen=True)
class Field:
    """One field of a message: its JSON key, kind, unit and where its values come from."""

    name: str
    kind: str  #: "number", "integer", "string", "vec3" (3 numbers) or "bool3" (3 booleans)
    unit: str  #: SI unit ("" if none)
    doc: str
    #: rows (DTYPE record array) and the robot → values, shape (n,) or (n, 3)
    values: Callable[[np.ndarray, RobotConfig], np.ndarray]
    choices: tuple[str, ...] = ()  #: the values a string may take


def _col(name: str) -> Callable[[np.ndarray, RobotConfig], np.ndarray]:
    return lambda rows, _robot: rows[name]


def _saturated(rows: np.ndarray, _robot: RobotConfig) -> np.ndarray:
    bits = rows["saturated"].astype(np.uint8)
    return np.column_stack([(bits >> i) & 1 for i in range(3)]).astype(bool)


def _tau_limit(rows: np.ndarray, robot: RobotConfig) -> np.ndarray:
    return np.broadcast_to(np.asarray(robot.torque_limits, dtype=float), (rows.size, 3))


def _mode_name(rows: np.ndarray, _robot: RobotConfig) -> np.ndarray:
    return np.asarray(MODES, dtype=object)[rows["mode"].astype(int)]


@dataclass(frozen=True)
class Topic:
    topic: str
    schema: str  #: schema name (the JSON Schema's ``title``)
    doc: str
    fields: tuple[Field, ...]


#: the per-cycle channels: one message per telemetry row on each
TOPICS = (
    Topic(
        "/hpfc/joints",
        "hpfc.Joints",
        "per joint (index 0, 1, 2 = joints 1, 2, 3)",
        (
            Field("q_hat", "vec3", "rad", "joint angles, the IDOB's estimate", _col("q_hat")),
            Field("dq_hat", "vec3", "rad/s", "joint velocities, the IDOB's estimate", _col("dq_hat")),
            Field("q_ref", "vec3", "rad", "joint set point", _col("q_ref")),
            Field("tau", "vec3", "N m", "torque sent to the drives", _col("tau")),
            Field("tau_limit", "vec3", "N m", "torque limit τ_limit (robot.yaml)", _tau_limit),
            Field("tau_d_hat", "vec3", "N m", "disturbance torque, the IDOB's estimate", _col("tau_d_hat")),
            Field("saturated", "bool3", "", "joint at its torque limit this cycle", _saturated),
        ),
    ),
    Topic(
        "/hpfc/task",
        "hpfc.Task",
        "the tip in the workspace, [x, y, φ]",
        (
            Field("X_hat", "vec3", "m, m, rad", "tip pose (forward kinematics)", _col("X_hat")),
            Field("X_ref", "vec3", "m, m, rad", "tip pose reference", _col("X_ref")),
        ),
    ),
    Topic(
        "/hpfc/force",
        "hpfc.Force",
        "the load cell along x",
        (
            Field("force", "number", "N", "F_x, low-passed load cell", _col("force")),
            Field("fx_ref", "number", "N", "F_x^ref", _col("fx_ref")),
        ),
    ),
    Topic(
        "/hpfc/loop",
        "hpfc.Loop",
        "the control loop's cycle and timing",
        (
            Field("cycle", "integer", "", "cycle number", _col("cycle")),
            Field("t", "number", "s", "loop time (also the message's log_time)", _col("t")),
            Field("latency", "number", "s", "wake-up latency", _col("latency")),
            Field("compute", "number", "s", "compute time of the cycle", _col("compute")),
            Field("missed", "integer", "", "deadlines skipped since the start, cumulative", _col("missed")),
        ),
    ),
    Topic(
        "/hpfc/status",
        "hpfc.Status",
        "the supervisor's mode (from a reproduction CSV: the reference mode, see docs/telemetry.md)",
        (
            Field("mode", "string", "", "mode", _mode_name, MODES),
            Field("mode_index", "integer", "", "index of mode in that list", _col("mode")),
        ),
    ),
)


def _field_schema(f: Field) -> dict[str, Any]:
    desc = f"{f.doc} [{f.unit}]" if f.unit else f.doc
    if f.kind in ("vec3", "bool3"):
        item = {"type": "number" if f.kind == "vec3" else "boolean"}
        return {"type": "array", "items": item, "minItems": 3, "maxItems": 3, "description": desc}
    if f.choices:
        return {"type": "string", "enum": list(f.choices), "description": desc}
    if f.kind == "integer":
        return {"type": "integer", "minimum": 0, "description": desc}
    return {"type": f.kind, "description": desc}


_KIND = {
    "number": "number",
    "integer": "integer ≥ 0",
    "string": "string",
    "vec3": "3 numbers",
    "bool3": "3 booleans",
}


def schema_tables() -> str:
    """The per-cycle topics as Markdown tables (docs/telemetry.md holds this text)."""
    out = []
    for t in TOPICS:
        out += [f"### `{t.topic}` — schema `{t.schema}`", "", t.doc[0].upper() + t.doc[1:] + ".", ""]
        out += ["| field | type | unit | |", "|---|---|---|---|"]
        for f in t.fields:
            kind = _KIND[f.kind] + (f" ({', '.join(f.choices)})" if f.choices else "")
            out.append(f"| `{f.name}` | {kind} | {f.unit or '—'} | {f.doc} |")
        out.append("")
    return "\n".join(out)


def topic_schema(t: Topic) -> dict[str, Any]:
    """The JSON Schema of a per-cycle topic. Numbers and booleans only where they may be
    absent (not finite) are left out of ``required``."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": t.schema,
        "description": t.doc,
        "type": "object",
        "properties": {f.name: _field_schema(f) for f in t.fields},
        "required": [f.name for f in t.fields if f.kind in ("integer", "string", "bool3")],
    }


def log_schema() -> dict[str, Any]:
    """``foxglove.Log``: the fields Foxglove's Log panel reads."""
    levels = [("UNKNOWN", 0), ("DEBUG", 1), ("INFO", 2), ("WARNING", 3), ("ERROR", 4), ("FATAL", 5)]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": EVENTS_SCHEMA,
        "description": "mode changes, faults and accepted commands (the Rerun dashboard's text log)",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "title": "time",
                "description": "loop time of the event",
                "properties": {
                    "sec": {"type": "integer", "minimum": 0},
                    "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
                },
            },
            "level": {"description": "severity", "oneOf": [{"title": n, "const": v} for n, v in levels]},
            "message": {"type": "string", "description": "the text"},
            "name": {"type": "string", "description": f"always {LOG_NAME!r}"},
            "file": {"type": "string", "description": "always empty"},
            "line": {"type": "integer", "minimum": 0, "description": "always 0"},
        },
        "required": ["timestamp", "level", "message", "name", "file", "line"],
    }


def _as_lists(f: Field, rows: np.ndarray, robot: RobotConfig) -> tuple[list, np.ndarray | None]:
    """A field's values as Python lists, and (numbers only) which rows are finite (None: all)."""
    v = f.values(rows, robot)
    if f.kind == "string":
        return list(v), None
    if f.kind == "integer":
        return v.astype(np.int64).tolist(), None
    if f.kind == "bool3":
        return v.tolist(), None
    v = np.asarray(v, dtype=np.float64)
    ok = np.isfinite(v) if v.ndim == 1 else np.isfinite(v).all(axis=1)
    return v.tolist(), (None if ok.all() else ok)


@dataclass(frozen=True)
class McapSummary:
    """What a closed :class:`McapSink` wrote."""

    path: Path
    rows: int  #: telemetry rows written (one message on each per-cycle topic each)
    skipped: int  #: rows with no valid time (t negative or not finite), not written
    events: int  #: messages on /hpfc/events
    messages: dict[str, int] = field(default_factory=dict)  #: per topic
    start_ns: int | None = None  #: first and last log_time [ns] (None: no messages)
    end_ns: int | None = None


class McapSink:
    """An MCAP file of telemetry rows. Thread-safe: the bridge's flush thread calls
    :meth:`send`, Zenoh's callbacks :meth:`event`."""

    def __init__(self, path: Path, robot: RobotConfig, source: str = "", chunk_size: int = 1024 * 1024):
        """``source``: what the rows come from (a file name, a Zenoh endpoint), kept in the
        file's ``hpfc`` metadata record with the robot's sample time and torque limits."""
        self.path, self.robot = Path(path), robot
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._file = self.path.open("wb")
        try:
            self._begin(robot, source, chunk_size)
        except BaseException:
            self._file.close()
            raise

    def _begin(self, robot: RobotConfig, source: str, chunk_size: int) -> None:
        """Writer, schemas, channels and metadata; the counters."""
        self._writer = Writer(self._file, chunk_size=chunk_size)
        self._writer.start(profile="", library="hpfc-hil")
        self._channels: list[tuple[int, Topic]] = []
        for t in TOPICS:
            sid = self._schema(t.schema, topic_schema(t))
            self._channels.append((self._writer.register_channel(t.topic, MessageEncoding.JSON, sid), t))
        self._events_channel = self._writer.register_channel(
            EVENTS_TOPIC, MessageEncoding.JSON, self._schema(EVENTS_SCHEMA, log_schema())
        )
        self._writer.add_metadata(
            "hpfc",
            {
                "source": source,
                "sample_time_s": repr(robot.sample_time),
                "torque_limits_Nm": ",".join(repr(float(x)) for x in robot.torque_limits),
                "telemetry_version": str(VERSION),
            },
        )
        self.last_mode: int | None = None
        self.rows = 0
        self.skipped = 0
        self.events = 0
        self._counts = {t.topic: 0 for t in TOPICS} | {EVENTS_TOPIC: 0}
        self._start: int | None = None
        self._end: int | None = None
        self._summary: McapSummary | None = None

    def _schema(self, name: str, schema: dict) -> int:
        return self._writer.register_schema(name, SchemaEncoding.JSONSchema, json.dumps(schema).encode())

    def _stamp(self, ns: int) -> None:
        self._start = ns if self._start is None else min(self._start, ns)
        self._end = ns if self._end is None else max(self._end, ns)

    # --- the batch --------------------------------------------------------------------------
    def write_columns(self, rows: np.ndarray) -> int:
        """Write one batch of telemetry rows (cycle order); returns the rows written."""
        if rows.size == 0:
            return 0
        with self._lock:
            if self._summary is not None:
                raise ValueError(f"{self.path}: the MCAP file is closed")
            return self._write(rows)

    def send(self, rows: np.ndarray) -> None:
        """:meth:`write_columns` under the name the bridge calls on its loggers."""
        self.write_columns(rows)

    def _write(self, rows: np.ndarray) -> int:
        t = rows["t"].astype(np.float64)
        good = np.isfinite(t) & (t >= 0.0)
        if not good.all():
            bad = int((~good).sum())
            self.skipped += bad
            log.warning("mcap: %d telemetry rows with t negative or not finite skipped", bad)
            rows, t = rows[good], t[good]
            if rows.size == 0:
                return 0
        ns = np.rint(t * 1e9).astype(np.int64).tolist()
        seq = (rows["cycle"].astype(np.int64) & 0xFFFFFFFF).tolist()
        self._events_from_modes(rows, ns)
        dumps = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode
        add = self._writer.add_message
        for channel, topic in self._channels:
            names = [f.name for f in topic.fields]
            cols, oks = zip(*(_as_lists(f, rows, self.robot) for f in topic.fields), strict=True)
            if all(ok is None for ok in oks):
                for i, values in enumerate(zip(*cols, strict=True)):
                    add(channel, ns[i], dumps(dict(zip(names, values, strict=True))).encode(), ns[i], seq[i])
            else:
                for i, values in enumerate(zip(*cols, strict=True)):
                    msg = {k: v for k, v, ok in zip(names, values, oks, strict=True) if ok is None or ok[i]}
                    add(channel, ns[i], dumps(msg).encode(), ns[i], seq[i])
            self._counts[topic.topic] += rows.size
        self._stamp(ns[0])
        self._stamp(ns[-1])
        self.rows += rows.size
        return int(rows.size)

    # --- events -------------------------------------------------------------------------
    def _events_from_modes(self, rows: np.ndarray, ns: list[int]) -> None:
        changes, self.last_mode = mode_changes(rows, self.last_mode)
        for i, text, level in changes:
            self._log(ns[i], text, level)

    def _log(self, ns: int, text: str, level: str) -> None:
        msg = {
            "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
            "level": LOG_LEVELS.get(level.upper(), 0),
            "message": text,
            "name": LOG_NAME,
            "file": "",
            "line": 0,
        }
        self._writer.add_message(self._events_channel, ns, json.dumps(msg).encode(), ns)
        self._counts[EVENTS_TOPIC] += 1
        self.events += 1
        self._stamp(ns)

    def event(self, t: float, text: str, level: str = "INFO") -> None:
        """One ``foxglove.Log`` message on /hpfc/events at loop time ``t`` [s]; ``level``:
        DEBUG, INFO, WARN, ERROR or FATAL."""
        if not (np.isfinite(t) and t >= 0.0):
            raise ValueError(f"mcap event at t = {t!r} s; accepted: a finite time ≥ 0 s")
        with self._lock:
            if self._summary is not None:
                raise ValueError(f"{self.path}: the MCAP file is closed")
            self._log(round(t * 1e9), text, level)

    # --- the end ----------------------------------------------------------------------------
    def close(self) -> McapSummary:
        """Write the summary and index and close the file (again: the same summary)."""
        with self._lock:
            if self._summary is None:
                try:
                    self._writer.finish()
                finally:
                    self._file.close()
                self._summary = McapSummary(
                    self.path,
                    self.rows,
                    self.skipped,
                    self.events,
                    dict(self._counts),
                    self._start,
                    self._end,
                )
            return self._summary

    def __enter__(self) -> McapSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
