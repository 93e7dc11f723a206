"""End to end: `hpfc sim` and `hpfc daemon` as separate processes on the netns
udp_multicast bus, the CLI running a 2 N force experiment, the result read from
telemetry. Runs where the suite runs in a private network namespace (CI); skips
elsewhere, saying why."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from drivers.bus_open import only_loopback
from hpfc_hil.loopback import free_port
from hpfc_hil.telemetry import decode, decode_many
from hpfc_hil.zenoh_io import TELEMETRY_KEY, session_config

pytestmark = pytest.mark.skipif(
    not only_loopback()[0],
    reason="needs a private network namespace with lo alone; `.ci/run` runs the suite inside `unshare -n`",
)


def _cli(*args: str, endpoint: str) -> tuple[int, dict]:
    r = subprocess.run(
        [sys.executable, "-m", "hpfc_hil.cli", *args, "--connect", endpoint, "--json"],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    return r.returncode, json.loads(r.stdout.strip().splitlines()[-1]) if r.stdout.strip() else {}


PY = [sys.executable, "-m", "hpfc_hil.cli"]


def _start_sim(cwd, *args: str) -> subprocess.Popen:
    """`hpfc sim` on the netns udp_multicast bus; its log on stderr (a pipe)."""
    sim = subprocess.Popen(
        [*PY, "sim", "--interface", "udp_multicast", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
    )
    time.sleep(3.0)  # PyBullet loads
    return sim


def _start_daemon(cwd, endpoint: str) -> subprocess.Popen:
    """`hpfc daemon` on the same bus, answering on ``endpoint``; returns once it does."""
    daemon = subprocess.Popen(
        [
            *PY,
            "daemon",
            "--interface",
            "udp_multicast",
            "--listen",
            endpoint,
            "--missing-cycles",
            "50",
            "--overrun-limit",
            "1000",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
    )
    for _ in range(60):
        rc, st = _cli("status", endpoint=endpoint)
        if rc == 0:
            break
        time.sleep(0.5)
    assert rc == 0 and st["mode"] == "idle", st
    return daemon


def _force_on_once_settled(endpoint: str, fx: str = "2") -> None:
    """`hpfc force on`, retried while the daemon says the joint move has not settled."""
    for _ in range(40):
        rc, r = _cli("force", "on", "--fx", fx, endpoint=endpoint)
        if rc == 0:
            return
        assert "not settled" in r.get("error", ""), r
        time.sleep(0.5)
    raise AssertionError(f"force control not accepted in 20 s: {r}")


def test_cli_runs_a_2n_force_experiment_against_separate_processes(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # the mount appears 2 s (of the emulator's SYNC time) in, once the joint move has taken
    # the tip back from the stretched start pose
    sim = _start_sim(tmp_path, "--mount-from", "2.0")
    daemon = _start_daemon(tmp_path, endpoint)
    rrd = tmp_path / "dashboard.rrd"  # the dashboard, a process of its own, records the run
    dashboard = subprocess.Popen(
        [
            *PY,
            "dashboard",
            "--connect",
            endpoint,
            "--save",
            str(rrd),
            "--record-raw",
            str(tmp_path / "raw.bin"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    samples: list[bytes] = []
    session = zenoh.open(session_config(connect=[endpoint]))
    try:
        sub = session.declare_subscriber(TELEMETRY_KEY, lambda s: samples.append(bytes(s.payload.to_bytes())))
        assert _cli("position", endpoint=endpoint)[0] == 0
        _force_on_once_settled(endpoint)
        time.sleep(6.0)
        _, st = _cli("status", endpoint=endpoint)
        sub.undeclare()
        dashboard.send_signal(signal.SIGTERM)  # sends what it still holds, closes the .rrd
        dash_out, dash_err = dashboard.communicate(timeout=30)
    finally:
        session.close()
        if dashboard.poll() is None:
            dashboard.kill()
        daemon.send_signal(signal.SIGTERM)  # in force mode
        d_rc = daemon.wait(timeout=30)
        sim.send_signal(signal.SIGTERM)
        sim.wait(timeout=30)
    err = daemon.stderr.read() if daemon.stderr else ""
    sim_log = sim.stderr.read() if sim.stderr else ""
    assert d_rc == 0, err
    assert st["mode"] == "force", st
    # the SIGTERM disabled the drives on the bus: controlword 0 (switch on disabled), NMT stopped
    assert (
        "drive states at exit: 1: switch on disabled, 2: switch on disabled, 3: switch on disabled" in sim_log
    )
    assert "NMT: 1: 0x04, 2: 0x04, 3: 0x04" in sim_log
    dec = [decode(s) for s in samples]
    force_phase = [d for d in dec if d.mode == "force"]
    last = np.array([d.force for d in force_phase[-1000:]])
    assert len(force_phase) > 3000
    assert last.mean() == pytest.approx(2.0, abs=0.05)
    assert all(
        abs(t) <= lim + 1e-6 for d in dec for t, lim in zip(d.tau, (20.736, 20.736, 12.672), strict=True)
    )
    # the dashboard got every cycle it saw, in order, and wrote them all to its .rrd
    assert dashboard.returncode == 0, dash_err
    got = [int(x) for x in dash_out.split(" samples received, ")[0].split()[-1:]]
    force = _rrd_force(rrd)
    assert got and force.size == got[0] > 3000 and " 0 missing in the stream" in dash_out, dash_out
    assert force[-1000:].mean() == pytest.approx(2.0, abs=0.05)
    raw = decode_many((tmp_path / "raw.bin").read_bytes())  # the recorded stream, for --from later
    assert raw.size == force.size and np.all(np.diff(raw["cycle"].astype(int)) == 1)


def _rrd_force(path) -> np.ndarray:
    """F_x of every row of the dashboard's .rrd, read back with Rerun's reader."""
    from rerun.chunk import RrdReader  # noqa: PLC0415

    rows = []
    for ch in RrdReader(str(path)).store().stream():
        if ch.entity_path == "/plots/force" and not ch.is_static:
            rb = ch.to_record_batch()
            cyc = rb.column(rb.schema.names.index("cycle")).to_numpy()
            f = [v[0] for v in rb.column(rb.schema.names.index("Scalars:scalars")).to_pylist()]
            rows += list(zip(cyc, f, strict=True))
    rows.sort()
    return np.array([f for _, f in rows])


def test_emulator_killed_mid_run_the_daemon_faults_stays_up_and_recovers_once_it_is_back(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sim = _start_sim(tmp_path)
    daemon = _start_daemon(tmp_path, endpoint)
    try:
        assert _cli("position", endpoint=endpoint)[0] == 0
        time.sleep(1.0)
        sim.kill()
        sim.wait(timeout=10)
        for _ in range(20):
            rc, st = _cli("status", endpoint=endpoint)
            if st.get("mode") == "fault":
                break
            time.sleep(0.25)
        assert rc == 0 and st["mode"] == "fault" and "TPDO missing" in st["fault"], st
        assert st["fault_files"], st  # the ring of the last cycles was written
        rc, r = _cli("fault-reset", endpoint=endpoint)
        assert rc == 1 and "the cause is still present" in r["error"]  # the drives are gone
        assert "bring-up to recover failed" in r["error"] and "no SDO response" in r["error"], r
        assert daemon.poll() is None  # still up
        assert _cli("status", endpoint=endpoint)[1]["mode"] == "fault"

        sim = _start_sim(tmp_path)  # the emulator is back: pre-operational, no PDO mapping
        rc, r = _cli("fault-reset", endpoint=endpoint)
        assert rc == 0, r
        rc, st = _cli("status", endpoint=endpoint)
        assert st["mode"] == "idle" and st["fault"] == "", st
        assert _cli("position", endpoint=endpoint)[0] == 0
        _force_on_once_settled(endpoint)  # the joint move settled at q0_ref again
        assert _cli("status", endpoint=endpoint)[1]["mode"] == "force"
    finally:
        if sim.poll() is None:
            sim.kill()
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=30)
