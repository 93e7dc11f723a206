"""The dashboard: telemetry → Rerun. Recordings are read back with Rerun's own reader
(``rerun.chunk.RrdReader``); the bridge runs on real Zenoh sessions on a Unix socket."""

from __future__ import annotations

import subprocess
import sys
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import zenoh
from bus_helpers import lockstep_telemetry, short_run_csv
from processes import wait_until
from rerun.chunk import RrdReader

from hpfc_hil.dashboard import layout as lay
from hpfc_hil.dashboard.bridge import Bridge
from hpfc_hil.dashboard.columns import TelemetryLogger
from hpfc_hil.dashboard.layout import blueprint
from hpfc_hil.dashboard.offline import rows_from_csv, to_rrd
from hpfc_hil.dashboard.sinks import open_sink
from hpfc_hil.service.telemetry import DTYPE, MODES, SAMPLE, VERSION, decode_many
from hpfc_hil.service.zenoh_io import TELEMETRY_KEY, session_config

HPFC = [sys.executable, "-m", "hpfc_hil.cli"]


def read_back(path: Path) -> dict[str, dict]:
    """Per entity: rows (non-static), the loop_time range [s], the text of text logs."""
    out: dict[str, dict] = defaultdict(lambda: {"rows": 0, "t": [], "text": [], "width": None})
    for ch in RrdReader(str(path)).store().stream():
        if ch.is_static:
            continue
        rb = ch.to_record_batch()
        e = out[ch.entity_path]
        e["rows"] += rb.num_rows
        names = rb.schema.names
        if "loop_time" in names:
            ns = rb.column(names.index("loop_time")).cast(pa.int64()).to_numpy()
            e["t"] += list(ns * 1e-9)
        if "TextLog:text" in names:
            e["text"] += [v[0] for v in rb.column(names.index("TextLog:text")).to_pylist()]
        if "Scalars:scalars" in names:
            e["width"] = len(rb.column(names.index("Scalars:scalars")).to_pylist()[0])
    return out


def test_a_lockstep_run_reads_back_from_the_rrd_with_every_cycle(robot, ctrl_cfg, tmp_path):
    raw = tmp_path / "run.bin"
    raw.write_bytes(lockstep_telemetry(robot, ctrl_cfg, 1500))
    n = to_rrd(raw, tmp_path / "run.rrd", robot)
    assert n == 1500
    got = read_back(tmp_path / "run.rrd")
    for path, width in lay.SERIES.items():
        e = got["/" + path]
        assert e["rows"] == 1500, path
        assert min(e["t"]) == pytest.approx(0.001) and max(e["t"]) == pytest.approx(1.5), path
        assert e["width"] == width, path
    assert got["/arm/pose"]["rows"] == 75 and got["/arm/force"]["rows"] == 75  # 50 Hz of 1.5 s
    assert got["/events"]["text"] == ["cycle 1: mode idle", "cycle 201: mode idle → position"]


def test_the_cli_converts_a_reproduction_csv(robot, ctrl_cfg, tmp_path):
    csv = tmp_path / "iv_b-2N-proposed.csv"
    tr = short_run_csv(robot, ctrl_cfg, csv)
    rows = rows_from_csv(csv, robot.sample_time)
    assert rows.size == 1000 and set(rows["mode"]) == {MODES.index("position"), MODES.index("force")}
    assert np.allclose(rows["fx_ref"][-1], 2.0) and np.allclose(rows["q_ref"][0], tr.q_ref[0], atol=1e-6)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "hpfc_hil.cli",
            "dashboard",
            "--from",
            str(csv),
            "--save",
            str(tmp_path / "o.rrd"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    assert "1000 cycles" in r.stdout
    got = read_back(tmp_path / "o.rrd")
    assert got["/plots/force"]["rows"] == 1000
    assert got["/events"]["text"] == ["cycle 1: mode position", "cycle 501: mode position → force"]


def test_bad_offline_input_is_refused_with_the_reason(tmp_path):
    bad = tmp_path / "x.bin"
    bad.write_bytes(b"\x00" * (SAMPLE.size + 3))
    cmd = [
        sys.executable,
        "-m",
        "hpfc_hil.cli",
        "dashboard",
        "--from",
        str(bad),
        "--save",
        str(tmp_path / "o.rrd"),
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 2 and f"is not a whole number of {SAMPLE.size}-byte samples" in r.stderr
    r = subprocess.run(cmd[:-2], capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 2 and "give --save OUT.rrd" in r.stderr


def test_a_live_dashboard_without_a_daemon_says_so(tmp_path):
    endpoint = f"unixsock-stream/{tmp_path / 'rt' / 'zenoh.sock'}"  # nothing listens here
    cmd = [*HPFC, "dashboard", "--connect", endpoint, "--save", str(tmp_path / "o.rrd"), "--seconds", "1"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 4 and f"no daemon answered on {endpoint}" in r.stderr
    assert not (tmp_path / "o.rrd").exists()
    r = subprocess.run([*cmd, "--wait"], capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0 and "0 samples received" in r.stdout


@contextmanager
def bridged(robot, rrd: Path, batch_period: float = 0.05):
    """A publishing session, a subscribing one connected to it (on a Unix socket beside
    ``rrd``), and a bridge from the second into ``rrd``; yields (publisher session,
    bridge); closes all."""
    endpoint = f"unixsock-stream/{rrd.with_suffix('.sock')}"
    pub_session = zenoh.open(session_config(listen=[endpoint]))
    sub_session = zenoh.open(session_config(connect=[endpoint]))
    sink = open_sink(blueprint(), save=rrd)
    try:
        bridge = Bridge(sub_session, TelemetryLogger(sink.file, robot), batch_period=batch_period).start()
        yield pub_session, bridge
    finally:
        sink.close()
        sub_session.close()
        pub_session.close()


def _matched(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher on ``key`` once the bridge's subscriber is known on its side (a put before
    that is lost)."""
    pub = session.declare_publisher(key)
    wait_until(lambda: pub.matching_status.matching, 10, interval=0.01, what=f"a subscriber to {key}")
    return pub


def _synthetic(n: int, start: int = 1) -> np.ndarray:
    rows = np.zeros(n, dtype=DTYPE)
    rows["version"] = VERSION
    rows["cycle"] = np.arange(start, start + n)
    rows["t"] = rows["cycle"] * 1e-3
    rows["force"] = np.sin(rows["t"])
    rows["mode"] = MODES.index("force")
    return rows


def test_the_bridge_keeps_up_with_1khz_and_loses_nothing(robot, tmp_path):
    """3 s of telemetry at 1 kHz on a real Zenoh session; counted at the publisher, in the
    bridge and in the .rrd written through Rerun."""
    n = 3000
    with bridged(robot, tmp_path / "live.rrd") as (pub_session, bridge):
        pub = _matched(pub_session, TELEMETRY_KEY)
        rows = _synthetic(n)
        published = 0
        t0 = time.monotonic()
        for k in range(n):  # paced on absolute deadlines, 1 ms apart
            delay = t0 + k * 1e-3 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            pub.put(rows[k : k + 1].tobytes())
            published += 1
        wait_until(lambda: bridge.counters.received >= n, 30, what=f"{n} samples at the bridge")
        c = bridge.stop()
    assert published == n
    assert (c.received, c.sent, c.gaps, c.rejected) == (n, n, 0, 0)
    assert c.batches > 10  # batches, not one call per sample
    got = read_back(tmp_path / "live.rrd")
    assert got["/plots/force"]["rows"] == n and got["/plots/torque1"]["rows"] == n
    assert max(got["/plots/force"]["t"]) == pytest.approx(3.0)


def test_the_bridge_rejects_bad_samples_and_counts_gaps(robot, tmp_path):
    with bridged(robot, tmp_path / "b.rrd", batch_period=10.0) as (pub_session, bridge):
        pub = _matched(pub_session, TELEMETRY_KEY)
        good = _synthetic(10)
        wrong_version = _synthetic(1, start=11)
        wrong_version["version"] = 7
        for data in (good[:5].tobytes(), b"short", good[5:].tobytes(), wrong_version.tobytes()):
            for k in range(0, len(data), SAMPLE.size) if len(data) >= SAMPLE.size else [0]:
                pub.put(data[k : k + SAMPLE.size] if len(data) >= SAMPLE.size else data)
        pub.put(_synthetic(1, start=20).tobytes())  # cycles 11-19 never arrive
        wait_until(lambda: bridge.counters.received >= 13, 30, what="13 payloads at the bridge")
        c = bridge.stop()
    assert c.received == 13 and c.rejected == 2 and c.sent == 11 and c.gaps == 9
    assert read_back(tmp_path / "b.rrd")["/plots/force"]["rows"] == 11


def test_a_live_rate_thins_the_viewer_stream_not_the_file(robot, tmp_path):
    sink = open_sink(blueprint(), save=tmp_path / "full.rrd")
    sink2 = open_sink(blueprint(), save=tmp_path / "thin.rrd")
    try:
        full, thin = TelemetryLogger(sink.file, robot), TelemetryLogger(sink2.file, robot, rate=200.0)
        rows = _synthetic(1000)
        rows["mode"][:3] = MODES.index("hold")  # a mode change on a cycle the thin stream skips
        for lg in (full, thin):
            lg.send(rows)
    finally:
        sink.close()
        sink2.close()
    a, b = read_back(tmp_path / "full.rrd"), read_back(tmp_path / "thin.rrd")
    assert a["/plots/force"]["rows"] == 1000 and b["/plots/force"]["rows"] == 200
    assert (
        a["/events"]["text"] == b["/events"]["text"] == ["cycle 1: mode hold", "cycle 4: mode hold → force"]
    )


def test_status_faults_become_text_log_lines(robot, tmp_path):
    with bridged(robot, tmp_path / "f.rrd") as (pub_session, bridge):
        status = _matched(pub_session, "hpfc/status")
        for _ in range(3):  # repeated at 10 Hz: one line, not three
            status.put(
                '{"mode": "fault", "fault": "drive 2 in fault", "reaction": "zero torque", "cycles": 1500}'
            )
        status.put("not json")
        wait_until(lambda: bridge.counters.statuses >= 4, 30, what="4 status messages at the bridge")
        bridge.stop()
    ev = read_back(tmp_path / "f.rrd")["/events"]
    assert ev["text"] == ["fault: drive 2 in fault (reaction: zero torque)"]
    assert ev["t"] == [pytest.approx(1.5)]


def test_decode_many_matches_the_single_sample_decoder():
    from hpfc_hil.service.telemetry import TelemetrySample, decode, encode  # noqa: PLC0415

    s = TelemetrySample(
        7, 0.007, "hold", (False, True, False), (1, 2, 3), (4, 5, 6), (7, 8, 9), (0.1, 0.2, 0.3),
        (0.45, 0.01, 0.02), (0.46, 0.0, 0.0), 1.5, 2.0, (3.0, -4.0, 5.0), 2e-5, 3e-4,
    )  # fmt: skip
    rows = decode_many(encode(s) * 2)
    one = decode(encode(s))
    assert rows.size == 2 and int(rows["cycle"][1]) == one.cycle and MODES[rows["mode"][0]] == one.mode
    assert np.allclose(rows["tau"][0], one.tau) and np.allclose(rows["X_hat"][0], one.X_hat)
    assert int(rows["saturated"][0]) == 0b010


def test_rerun_is_never_imported_by_the_control_process():
    code = (
        "import sys; import hpfc_hil.service.daemon, hpfc_hil.loop.control_loop, hpfc_hil.cli; "
        "print('rerun' in sys.modules)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert r.stdout.strip() == "False"


def test_accepted_commands_become_text_log_lines(robot, tmp_path):
    """The daemon publishes each accepted command on hpfc/audit; the dashboard logs it at
    the loop time of its cycle. A malformed one is counted, not logged."""
    with bridged(robot, tmp_path / "a.rrd") as (pub_session, bridge):
        audit = _matched(pub_session, "hpfc/audit")
        audit.put('{"command": "position", "from": "alice (operator)", "cycle": 2000}')
        audit.put('{"command": "stop"}')  # no "from": rejected
        wait_until(lambda: bridge.counters.audits_rejected >= 1, 30, what="the malformed audit message")
        assert bridge.counters.audits == 1 and bridge.counters.rejected == 0
        bridge.stop()
    ev = read_back(tmp_path / "a.rrd")["/events"]
    assert ev["text"] == ["position from alice (operator): accepted (cycle 2000)"]
    assert ev["t"] == [pytest.approx(2.0)]
