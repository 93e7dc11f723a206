"""Telemetry → MCAP for Foxglove. Files are read back with the mcap library's own reader
(``mcap.reader.make_reader``); schemas are checked as JSON Schema (draft 2020-12) with the
``jsonschema`` package; values are compared with the run that produced them: the closed
loop's trace (CSV path) and the single-sample decoder (live path)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import zenoh
from bus_helpers import lockstep_telemetry, short_run_csv
from jsonschema import Draft202012Validator
from mcap.reader import make_reader
from processes import wait_until

from hpfc_hil.control import RefMode
from hpfc_hil.dashboard.bridge import Bridge
from hpfc_hil.dashboard.live import LiveOptions, run_live
from hpfc_hil.dashboard.mcap_sink import EVENTS_TOPIC, TOPICS, McapSink, schema_tables
from hpfc_hil.dashboard.offline import convert, to_mcap
from hpfc_hil.service.telemetry import DTYPE, MODES, SAMPLE, VERSION, decode
from hpfc_hil.service.zenoh_io import AUDIT_KEY, STATUS_KEY, TELEMETRY_KEY, session_config

ROOT = Path(__file__).resolve().parents[2]
PER_CYCLE = [t.topic for t in TOPICS]
F32 = dict(rel=1e-6, abs=1e-9)  #: a value stored as float32 in the telemetry record


def read_mcap(path: Path):
    """(summary, schemas by topic, {topic: [(log_time, publish_time, sequence, decoded)]})."""
    msgs: dict[str, list] = defaultdict(list)
    schemas: dict[str, tuple[str, str, dict]] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for schema, channel, m in reader.iter_messages():
            assert channel.message_encoding == "json"
            schemas[channel.topic] = (schema.name, schema.encoding, json.loads(schema.data))
            msgs[channel.topic].append((m.log_time, m.publish_time, m.sequence, json.loads(m.data)))
    return summary, schemas, msgs


def check_schemas(schemas: dict, msgs: dict, every: int = 25) -> None:
    """Each topic's schema is valid JSON Schema, has each field, and every ``every``-th
    message (and the last) validates against it."""
    for t in TOPICS:
        name, encoding, schema = schemas[t.topic]
        assert (name, encoding) == (t.schema, "jsonschema")
        Draft202012Validator.check_schema(schema)
        assert list(schema["properties"]) == [f.name for f in t.fields]
        v = Draft202012Validator(schema)
        for *_, m in msgs[t.topic][::every] + msgs[t.topic][-1:]:
            v.validate(m)
    name, encoding, schema = schemas[EVENTS_TOPIC]
    assert (name, encoding) == ("foxglove.Log", "jsonschema")
    Draft202012Validator.check_schema(schema)
    for *_, m in msgs[EVENTS_TOPIC]:
        Draft202012Validator(schema).validate(m)


def test_a_reproduction_csv_becomes_an_mcap_with_every_cycle_and_the_runs_values(robot, ctrl_cfg, tmp_path):
    """A 1 s closed-loop run (joint move, then force control on the nominal plant's wall)
    written as a reproduction CSV, converted once into .rrd and .mcap."""
    from rerun.chunk import RrdReader  # noqa: PLC0415

    csv = tmp_path / "iv_b-2N-proposed.csv"
    tr = short_run_csv(robot, ctrl_cfg, csv)
    n = len(tr.t)
    assert n == 1000

    out = convert(csv, robot, rrd=tmp_path / "run.rrd", mcap=tmp_path / "run.mcap")
    assert out.rows == n and out.mcap is not None
    assert out.mcap.rows == n and out.mcap.skipped == 0 and out.mcap.events == 2

    summary, schemas, msgs = read_mcap(tmp_path / "run.mcap")
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(topics) == {*PER_CYCLE, EVENTS_TOPIC}
    counts = summary.statistics.channel_message_counts
    assert {c.topic: counts[i] for i, c in summary.channels.items()} == {
        **dict.fromkeys(PER_CYCLE, n),
        EVENTS_TOPIC: 2,
    }
    assert {t: len(m) for t, m in msgs.items()} == {**dict.fromkeys(PER_CYCLE, n), EVENTS_TOPIC: 2}
    t0, t1 = round(tr.t[0] * 1e9), round(tr.t[-1] * 1e9)
    assert (summary.statistics.message_start_time, summary.statistics.message_end_time) == (t0, t1)
    assert (out.mcap.start_ns, out.mcap.end_ns) == (t0, t1)
    for topic in PER_CYCLE:
        times = [lt for lt, *_ in msgs[topic]]
        assert (times[0], times[-1]) == (t0, t1), topic
        assert all(lt == pt for lt, pt, *_ in msgs[topic])
        assert [s for _, _, s, _ in msgs[topic]] == list(range(1, n + 1))  # sequence = cycle
    check_schemas(schemas, msgs)

    for k in (0, 250, 499, 500, 777, n - 1):
        j, x, f, lp, st = (msgs[topic][k][3] for topic in PER_CYCLE)
        assert j["q_hat"] == pytest.approx(tr.q[k], **F32)
        assert j["tau"] == pytest.approx(tr.tau[k], **F32)
        assert j["tau_d_hat"] == pytest.approx(tr.tau_d_hat[k], **F32)
        assert j["q_ref"] == pytest.approx(tr.q_ref[k], **F32)
        assert j["tau_limit"] == list(robot.torque_limits)
        assert j["saturated"] == [bool(s) for s in tr.saturated[k]]
        assert x["X_hat"] == pytest.approx(tr.X[k], **F32) and x["X_ref"] == pytest.approx(tr.X_ref[k], **F32)
        assert f["force"] == pytest.approx(tr.force_filtered[k], **F32)
        assert f["fx_ref"] == pytest.approx(np.nan_to_num(tr.fx_ref[k]), **F32)
        assert lp["cycle"] == k + 1 and lp["t"] == pytest.approx(tr.t[k], rel=1e-9)
        assert st["mode"] == ("position" if tr.mode[k] == RefMode.JOINT else "force")
        assert st["mode_index"] == MODES.index(st["mode"])
    assert msgs["/hpfc/force"][-1][3]["fx_ref"] == 2.0  # F_x^ref of the force phase
    assert msgs["/hpfc/status"][0][3]["mode"] == "position" and msgs["/hpfc/status"][-1][3]["mode"] == "force"
    ev = msgs[EVENTS_TOPIC]
    assert [m["message"] for *_, m in ev] == ["cycle 1: mode position", "cycle 501: mode position → force"]
    assert [lt for lt, *_ in ev] == [t0, round(tr.t[500] * 1e9)]
    assert ev[1][3]["timestamp"] == {"sec": 0, "nsec": round(tr.t[500] * 1e9)} and ev[1][3]["level"] == 2

    # the .rrd written from the same rows, as Rerun reads it
    rrd_rows = sum(
        ch.num_rows
        for ch in RrdReader(str(tmp_path / "run.rrd")).store().stream()
        if ch.entity_path == "/plots/force" and not ch.is_static
    )
    assert rrd_rows == n


def test_a_raw_telemetry_file_converts_with_the_samples_values(robot, ctrl_cfg, tmp_path):
    raw = lockstep_telemetry(robot, ctrl_cfg, 400)
    (tmp_path / "run.bin").write_bytes(raw)
    s = to_mcap(tmp_path / "run.bin", tmp_path / "run.mcap", robot)
    samples = [decode(raw[k : k + SAMPLE.size]) for k in range(0, len(raw), SAMPLE.size)]
    assert s.rows == 400 and s.messages["/hpfc/loop"] == 400
    summary, schemas, msgs = read_mcap(tmp_path / "run.mcap")
    assert summary.statistics.message_start_time == round(samples[0].t * 1e9)
    assert summary.statistics.message_end_time == round(samples[-1].t * 1e9)
    check_schemas(schemas, msgs)
    last = samples[-1]
    j, x, f, lp, st = (msgs[topic][-1][3] for topic in PER_CYCLE)
    assert (lp["cycle"], lp["t"], st["mode"]) == (last.cycle, last.t, last.mode)
    assert j["q_hat"] == list(last.q_hat) and j["q_ref"] == list(last.q_ref) and j["tau"] == list(last.tau)
    assert x["X_hat"] == list(last.X_hat) and f["force"] == last.force


def _matched(session: zenoh.Session, key: str) -> zenoh.Publisher:
    pub = session.declare_publisher(key)
    wait_until(lambda: pub.matching_status.matching, 10, interval=0.01, what=f"a subscriber to {key}")
    return pub


def test_the_live_dashboard_writes_every_sample_it_receives(robot, ctrl_cfg, tmp_path):
    """``run_live`` with only an MCAP sink (no Rerun), subscribed over Zenoh on a Unix
    socket to a publisher of a supervised lockstep run's real samples, a fault in the status and
    an accepted command."""
    raw = lockstep_telemetry(robot, ctrl_cfg, 600)
    samples = [raw[k : k + SAMPLE.size] for k in range(0, len(raw), SAMPLE.size)]
    expected = [decode(b) for b in samples]
    endpoint = f"unixsock-stream/{tmp_path / 'zenoh.sock'}"
    pub_session = zenoh.open(session_config(listen=[endpoint]))
    stop = threading.Event()
    bridges: list[Bridge] = []
    result: list = []
    opts = LiveOptions(connect=endpoint, mcap=tmp_path / "live.mcap", batch_period=0.02)
    worker = threading.Thread(
        target=lambda: result.append(run_live(robot, opts, stop=stop, on_bridge=bridges.append)), daemon=True
    )
    worker.start()
    try:
        telemetry = _matched(pub_session, TELEMETRY_KEY)
        status, audit = _matched(pub_session, STATUS_KEY), _matched(pub_session, AUDIT_KEY)
        for b in samples:
            telemetry.put(b)
        audit.put('{"command": "position", "from": "alice (operator)", "cycle": 201}')
        wait_until(lambda: bridges, 10, what="the bridge")
        c = bridges[0].counters
        wait_until(lambda: c.audits >= 1, 30, what="the audit at the bridge")  # then the status
        # 40 deadlines skipped: the loop's time, and so the fault's, is (cycles + missed) x T
        status.put(
            '{"mode": "fault", "fault": "drive 2 in fault", "reaction": "zero torque", "cycles": 550, '
            '"missed": 40}'
        )
        wait_until(
            lambda: c.received >= 600 and c.statuses >= 1 and c.audits >= 1,
            30,
            what="600 samples, a status and an audit at the bridge",
        )
    finally:
        stop.set()
        worker.join(30)
        pub_session.close()
    assert not worker.is_alive() and result
    counters = result[0]
    assert (counters.received, counters.sent, counters.gaps, counters.rejected) == (600, 600, 0, 0)

    summary, schemas, msgs = read_mcap(tmp_path / "live.mcap")
    assert {t: len(msgs[t]) for t in PER_CYCLE} == dict.fromkeys(PER_CYCLE, 600)
    assert summary.statistics.message_start_time == round(expected[0].t * 1e9)
    assert summary.statistics.message_end_time == round(expected[-1].t * 1e9)
    check_schemas(schemas, msgs)
    for k in (0, 199, 200, 599):
        s = expected[k]
        j, x, f, lp, st = (msgs[topic][k][3] for topic in PER_CYCLE)
        assert msgs["/hpfc/joints"][k][0] == round(s.t * 1e9) and msgs["/hpfc/joints"][k][2] == s.cycle
        assert j["q_hat"] == list(s.q_hat) and j["dq_hat"] == list(s.dq_hat) and j["q_ref"] == list(s.q_ref)
        assert j["tau"] == list(s.tau) and j["tau_d_hat"] == list(s.tau_d_hat)
        assert j["saturated"] == list(s.saturated)
        assert x["X_hat"] == list(s.X_hat) and x["X_ref"] == list(s.X_ref)
        assert (f["force"], f["fx_ref"]) == (s.force, s.fx_ref)
        assert (lp["cycle"], lp["t"], lp["latency"], lp["compute"], lp["missed"]) == (
            s.cycle,
            s.t,
            s.latency,
            s.compute,
            s.missed,
        )
        assert st["mode"] == s.mode
    assert expected[0].mode == "idle" and expected[-1].mode == "position"
    ev = {m["message"]: (lt, m["level"]) for lt, _, _, m in msgs[EVENTS_TOPIC]}
    assert ev == {
        f"cycle {expected[0].cycle}: mode idle": (round(expected[0].t * 1e9), 2),
        "cycle 201: mode idle → position": (round(expected[200].t * 1e9), 2),
        "fault: drive 2 in fault (reaction: zero torque)": (round(590 * robot.sample_time * 1e9), 4),
        "position from alice (operator): accepted (cycle 201)": (round(201 * robot.sample_time * 1e9), 2),
    }


def test_values_that_are_not_finite_are_left_out_and_rows_without_a_time_skipped(robot, tmp_path):
    rows = np.zeros(4, dtype=DTYPE)
    rows["version"] = VERSION
    rows["cycle"] = [1, 2, 3, 4]
    rows["t"] = [0.001, 0.002, -1.0, 0.004]  # cycle 3 has no valid time
    rows["q_ref"] = np.nan  # a reproduction CSV of the older format
    rows["q_ref"][3] = (0.1, 0.2, 0.3)
    rows["force"][1] = np.inf
    with McapSink(tmp_path / "x.mcap", robot) as sink:
        assert sink.write_columns(rows) == 3
        with pytest.raises(ValueError, match=r"t = -0.5 s; accepted: a finite time ≥ 0 s"):
            sink.event(-0.5, "x")
    s = sink.close()
    assert (s.rows, s.skipped) == (3, 1)
    with pytest.raises(ValueError, match="closed"):
        sink.write_columns(rows)
    _, schemas, msgs = read_mcap(tmp_path / "x.mcap")
    check_schemas(schemas, msgs, every=1)
    joints = [m for *_, m in msgs["/hpfc/joints"]]
    assert ["q_ref" in m for m in joints] == [False, False, True]
    assert joints[2]["q_ref"] == pytest.approx([0.1, 0.2, 0.3], **F32)
    assert ["force" in m for *_, m in msgs["/hpfc/force"]] == [True, False, True]
    assert [lt for lt, *_ in msgs["/hpfc/loop"]] == [1_000_000, 2_000_000, 4_000_000]


def test_the_docs_hold_the_schemas_as_written():
    text = (ROOT / "docs" / "telemetry.md").read_text()
    assert schema_tables() in text
    assert EVENTS_TOPIC in text and "foxglove.Log" in text


def test_the_mcap_path_loads_no_rerun():
    code = (
        "import sys; import hpfc_hil.dashboard.mcap_sink, hpfc_hil.dashboard.offline, "
        "hpfc_hil.dashboard.live; print('rerun' in sys.modules)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert r.stdout.strip() == "False"
