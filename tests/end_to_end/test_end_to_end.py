"""End to end: `hpfc sim` and `hpfc daemon` as separate processes on the netns
udp_multicast bus, the CLI running a 2 N force experiment, the result read from
telemetry. Runs where the suite runs in a private network namespace (CI); skips
elsewhere, saying why."""

from __future__ import annotations

import json
import signal

import numpy as np
import pytest
import zenoh
from command_channel import socket_endpoint
from processes import Proc, hpfc, wait_until

from drivers.bus_open import only_loopback
from hpfc_hil.loop.faults import FaultKind
from hpfc_hil.service.telemetry import decode, decode_many
from hpfc_hil.service.zenoh_io import TELEMETRY_KEY, session_config

pytestmark = pytest.mark.skipif(
    not only_loopback()[0],
    reason="needs a private network namespace with lo alone; `.ci/run` runs the suite inside `unshare -n`",
)


def _cli(*args: str, endpoint: str) -> tuple[int, dict]:
    """One `hpfc ARGS --connect ENDPOINT --json`: its exit status and its last JSON line."""
    p = hpfc(*args, "--connect", endpoint, "--json")
    try:
        rc = p.wait(60)
    finally:
        p.kill_group()  # a no-op once it has exited and nothing of its group is left
    out = p.stdout_text.strip()
    return rc, json.loads(out.splitlines()[-1]) if out else {}


def _start_sim(procs, cwd, *args: str) -> Proc:
    """`hpfc sim` on the netns udp_multicast bus; returns once it says it is ready."""
    # the soft profile: these tests are about the processes, the bus and the commands, and
    # want force control settled in seconds (a 1e6 N/m cell behind flexible joints takes
    # tens; docs/method.md, "Stiff contacts")
    sim = procs.hpfc("sim", "--interface", "udp_multicast", "--profile", "soft", *args, cwd=cwd)
    assert sim.wait_for_line("emulator ready", 60), sim.log()
    return sim


def _start_daemon(procs, cwd, endpoint: str, config_dir=None) -> Proc:
    """`hpfc daemon` on the same bus, answering on ``endpoint``; returns once it does.

    These tests are about the force experiment and bus recovery, not the timing policy
    (tests/service/test_daemon_failsafe.py, test_rt_loop.py, the fault campaign): late cycles,
    stalls and late frames of a loaded machine must not fault them. The emulator's time is
    counted in SYNCs, so a stall of the daemon stalls the plant too. ``config_dir``:
    ``hpfc --config-dir`` (default: the shipped config)."""
    daemon = procs.hpfc(
        *(("--config-dir", str(config_dir)) if config_dir else ()),
        "daemon",
        "--interface",
        "udp_multicast",
        "--listen",
        endpoint,
        "--missing-cycles",
        "500",  # the emulator's process may be off the CPU that long here; the kill below still faults
        "--overrun-limit",
        "100000",
        "--missed-limit",
        "100000",
        cwd=cwd,
    )

    def answers() -> dict | None:
        assert daemon.popen.poll() is None, daemon.log()
        rc, st = _cli("status", endpoint=endpoint)
        return st if rc == 0 else None

    st = wait_until(answers, 60, interval=0.5, what=f"the daemon to answer on {endpoint}")
    assert st["mode"] == "idle", st
    return daemon


def _force_on_once_settled(endpoint: str, fx: str = "2") -> None:
    """`hpfc force on`, retried while the daemon says the joint move has not settled."""

    def accepted() -> bool:
        rc, r = _cli("force", "on", "--fx", fx, endpoint=endpoint)
        assert rc == 0 or "not settled" in r.get("error", ""), r
        return rc == 0

    wait_until(accepted, 60, interval=0.5, what="force control to be accepted (the joint move to settle)")


def test_cli_runs_a_2n_force_experiment_against_separate_processes(tmp_path, procs, soft_config_dir):
    endpoint = socket_endpoint(tmp_path)
    # the mount appears 2 s (of the emulator's SYNC time) in, once the joint move has taken
    # the tip back from the stretched start pose
    sim = _start_sim(procs, tmp_path, "--mount-from", "2.0")
    daemon = _start_daemon(procs, tmp_path, endpoint, soft_config_dir)  # 10 mm/s, soft contact
    rrd = tmp_path / "dashboard.rrd"  # the dashboard, a process of its own, records the run
    dashboard = procs.hpfc(
        "dashboard", "--connect", endpoint, "--save", str(rrd), "--record-raw", str(tmp_path / "raw.bin")
    )
    samples: list[bytes] = []
    last = {"force": 0, "mode": ""}  # force-mode samples so far, and the latest mode

    def on_sample(s) -> None:
        b = bytes(s.payload.to_bytes())
        samples.append(b)
        mode = decode(b).mode
        last["mode"] = mode
        last["force"] += mode == "force"

    def six_seconds_of_force() -> bool:
        assert last["mode"] != "fault", f"the daemon faulted: {_cli('status', endpoint=endpoint)[1]}"
        assert daemon.popen.poll() is None, daemon.log()
        return last["force"] >= 6000

    session = zenoh.open(session_config(connect=[endpoint]))
    try:
        sub = session.declare_subscriber(TELEMETRY_KEY, on_sample)
        rc, r = _cli("position", endpoint=endpoint)
        assert rc == 0, r
        _force_on_once_settled(endpoint)
        wait_until(six_seconds_of_force, 60, interval=0.1, what="6000 force-mode samples in the telemetry")
        _, st = _cli("status", endpoint=endpoint)
        sub.undeclare()
    finally:
        session.close()
    dashboard.signal(signal.SIGTERM)  # sends what it still holds, closes the .rrd
    dash_rc = dashboard.wait(30)
    dash_out, dash_err = dashboard.stdout_text, dashboard.stderr_text
    daemon.signal(signal.SIGTERM)  # in force mode
    d_rc = daemon.wait(30)
    sim.signal(signal.SIGTERM)
    sim.wait(30)
    err = daemon.stderr_text
    sim_log = sim.stderr_text
    assert d_rc == 0, err
    assert st["mode"] == "force", st
    # the SIGTERM disabled the drives on the bus: controlword 0 (switch on disabled), NMT stopped
    assert (
        "drive states at exit: 1: switch on disabled, 2: switch on disabled, 3: switch on disabled" in sim_log
    )
    assert "NMT: 1: 0x04, 2: 0x04, 3: 0x04" in sim_log
    dec = [decode(s) for s in samples]
    force_phase = [d for d in dec if d.mode == "force"]
    last_f = np.array([d.force for d in force_phase[-1000:]])
    assert len(force_phase) > 3000
    assert last_f.mean() == pytest.approx(2.0, abs=0.05)
    assert all(
        abs(t) <= lim + 1e-6 for d in dec for t, lim in zip(d.tau, (20.736, 20.736, 12.672), strict=True)
    )
    # the dashboard got every cycle it saw, in order, and wrote them all to its .rrd
    assert dash_rc == 0, dash_err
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


def test_emulator_killed_mid_run_the_daemon_faults_stays_up_and_recovers_once_it_is_back(tmp_path, procs):
    endpoint = socket_endpoint(tmp_path)
    sim = _start_sim(procs, tmp_path)
    daemon = _start_daemon(procs, tmp_path, endpoint)
    rc, r = _cli("position", endpoint=endpoint)
    assert rc == 0, r
    c0 = _cli("status", endpoint=endpoint)[1]["cycles"]

    def a_second_in_position() -> bool:  # a second of cycles over the bus, in position mode
        rc, st = _cli("status", endpoint=endpoint)
        return rc == 0 and st["cycles"] >= c0 + 1000

    wait_until(a_second_in_position, 60, interval=0.25, what="1000 cycles in position mode")
    sim.kill_group()

    def faulted() -> tuple[int, dict] | None:
        rc, st = _cli("status", endpoint=endpoint)
        return (rc, st) if st.get("mode") == "fault" else None

    rc, st = wait_until(faulted, 60, interval=0.25, what="the daemon to fault once the emulator is gone")
    assert rc == 0 and st["mode"] == "fault" and FaultKind.TPDO_MISSING in st["fault_kinds"], st
    assert st["fault_files"], st  # the ring of the last cycles was written
    rc, r = _cli("fault-reset", endpoint=endpoint)
    assert rc == 1 and "the cause is still present" in r["error"]  # the drives are gone
    assert "bring-up to recover failed" in r["error"] and "no SDO response" in r["error"], r
    assert daemon.popen.poll() is None  # still up
    assert _cli("status", endpoint=endpoint)[1]["mode"] == "fault"

    _start_sim(procs, tmp_path)  # the emulator is back: pre-operational, no PDO mapping
    rc, r = _cli("fault-reset", endpoint=endpoint)
    assert rc == 0, r
    rc, st = _cli("status", endpoint=endpoint)
    assert st["mode"] == "idle" and st["fault"] == "", st
    rc, r = _cli("position", endpoint=endpoint)
    assert rc == 0, r
    _force_on_once_settled(endpoint)  # the joint move settled at q0_ref again
    assert _cli("status", endpoint=endpoint)[1]["mode"] == "force"
    daemon.signal(signal.SIGTERM)
    daemon.wait(30)
