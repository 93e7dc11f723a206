"""The daemon as a process when things go wrong: it fails early (before any drive is
touched) on what can be checked without the bus, exits with its documented code and no
traceback, keeps feeding the watchdog in fault, and recovers from a stall by
``fault-reset``. ``hpfc daemon --sim`` (the emulator in the daemon's process) runs
anywhere; the cases that need an emulator of their own run in the private network
namespace, as the end-to-end tests do. Every process is killed with its group when the
test ends (the ``procs`` fixture), every wait is bounded, verdicts are on exit codes,
logs, states and counts."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from command_channel import auth_init, socket_endpoint
from processes import wait_until

from drivers.bus_open import only_loopback
from hpfc_hil.config import default_config_dir
from hpfc_hil.loop.faults import FaultKind

in_private_netns = pytest.mark.skipif(
    not only_loopback()[0],
    reason="needs a private network namespace with lo alone; `.ci/run` runs the suite inside `unshare -n`",
)

START = 90  #: seconds a daemon may take to load PyBullet and bring the bus up on a loaded machine


def _cli(*args: str, endpoint: str, timeout: float = 5.0) -> tuple[int, dict]:
    """``hpfc ARGS --connect ENDPOINT --json``: its exit code and its last JSON line."""
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "hpfc_hil.cli",
            *args,
            "--connect",
            endpoint,
            "--json",
            "--timeout",
            str(timeout),
        ],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    lines = r.stdout.strip().splitlines()
    return r.returncode, json.loads(lines[-1]) if lines else {}


def _service_file(tmp_path: Path, **overrides) -> Path:
    """config/service.yaml with some values replaced (top-level or supervisor.*), and its
    Zenoh config beside it."""
    import yaml  # noqa: PLC0415

    d = yaml.safe_load((default_config_dir() / "service.yaml").read_text())
    for key, value in overrides.items():
        if key.startswith("supervisor_"):
            d["supervisor"][key.removeprefix("supervisor_")] = value
        else:
            d[key] = value
    path = tmp_path / "service.yaml"
    path.write_text(yaml.safe_dump(d))
    if "zenoh_config" not in overrides:
        (tmp_path / "zenoh.json5").write_text((default_config_dir() / "zenoh.json5").read_text())
    return path


def _no_traceback(text: str) -> None:
    assert "Traceback" not in text, text


def test_a_port_taken_before_start_exits_6_before_any_drive_is_touched(procs, tmp_path):
    """Another process listens on the daemon's port first (it could answer the CLI in the
    daemon's place): the daemon — on loopback TCP, so with the roles of `hpfc auth init`
    (usrpwd and the access control list) — exits 6 at once, saying why, before the bus is
    opened."""
    auth = auth_init(tmp_path)
    with socket.socket() as squatter:
        squatter.bind(("127.0.0.1", 0))
        squatter.listen()
        port = squatter.getsockname()[1]
        d = procs.hpfc(
            "daemon",
            "--sim",
            "--config",
            str(auth.service_file),
            "--listen",
            f"tcp/127.0.0.1:{port}",
            cwd=tmp_path,
        )
        rc = d.wait(START)
    err = d.stderr_text
    assert rc == 6, err
    assert (
        f"zenoh: the session cannot open on tcp/127.0.0.1:{port}" in err and "Address already in use" in err
    )
    assert "no drive was touched" in err
    assert "bring-up" not in err and "daemon ready" not in err
    _no_traceback(err)


def test_a_fault_dir_that_cannot_be_written_exits_3_before_the_bus(procs, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    cfg = _service_file(tmp_path, fault_dir=str(blocker / "faults"))
    d = procs.hpfc("daemon", "--sim", "--config", str(cfg), "--listen", socket_endpoint(tmp_path))
    rc = d.wait(START)
    err = d.stderr_text
    assert rc == 3, err
    assert f"fault_dir '{blocker / 'faults'}' is not writable" in err and "nothing was started" in err
    _no_traceback(err)


def test_a_broken_zenoh_config_exits_6_before_the_bus(procs, tmp_path):
    (tmp_path / "broken.json5").write_text("{ listen: [ this is not json5 ")
    cfg = _service_file(tmp_path, zenoh_config="broken.json5")
    d = procs.hpfc("daemon", "--sim", "--config", str(cfg))
    rc = d.wait(START)
    err = d.stderr_text
    assert rc == 6 and "zenoh: the session cannot open" in err and "no drive was touched" in err, err
    _no_traceback(err)


def test_a_missing_can_interface_exits_5_without_a_traceback(procs, tmp_path):
    d = procs.hpfc(
        "daemon",
        "--interface",
        "socketcan",
        "--channel",
        "hpfcnosuch0",
        "--listen",
        socket_endpoint(tmp_path),
        cwd=tmp_path,
    )
    rc = d.wait(START)
    err = d.stderr_text
    assert rc == 5 and "bus: cannot open the bus (socketcan hpfcnosuch0)" in err, err
    _no_traceback(err)


def test_a_stall_faults_the_loop_which_keeps_the_watchdog_fed_and_recovers_by_fault_reset(procs, tmp_path):
    """SIGSTOP the daemon for 200 ms (the loop, and the emulator in its process, stall):
    after SIGCONT the loop skips the deadlines that passed (counted in status), faults on
    them, keeps sending WATCHDOG=1 in fault, and `hpfc fault-reset` brings it back to idle
    once the loop is on time again."""
    # the cause clears after one on-time cycle (the clear count is tested in test_supervisor;
    # a loaded machine may not give 100 in a row); only the stall faults, not late cycles
    cfg = _service_file(
        tmp_path,
        supervisor_missed_limit=50,
        supervisor_overrun_clear_cycles=1,
        supervisor_overrun_limit=100_000,
        supervisor_missing_cycles=1000,
    )
    endpoint = socket_endpoint(tmp_path)
    sock_path = str(tmp_path / "notify.sock")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as srv:
        srv.bind(sock_path)
        srv.settimeout(0.2)
        env = {**os.environ, "NOTIFY_SOCKET": sock_path, "WATCHDOG_USEC": "200000", "WATCHDOG_PID": ""}
        d = procs.hpfc(
            "daemon",
            "--sim",
            "--config",
            str(cfg),
            "--missed-limit",
            "50",
            "--listen",
            endpoint,
            cwd=tmp_path,
            env=env,
        )
        msgs: list[str] = []

        def got(text: str) -> bool:
            """Drain what has come (for at most 0.5 s: a daemon whose loop keeps pace sends
            WATCHDOG=1 every 0.1 s, so the socket may never fall silent for the 0.2 s the
            timeout needs), then look for ``text``."""
            end = time.monotonic() + 0.5
            try:
                while time.monotonic() < end:
                    msgs.append(srv.recv(4096).decode())
            except TimeoutError:
                pass
            return any(text in m for m in msgs)

        wait_until(lambda: got("READY=1"), START, what=f"READY=1 from the daemon\n{d.log(tail=40)}")

        def idle() -> dict | None:
            """The daemon in idle (reset first if a stall of the loaded machine faulted it)."""
            _rc, s = _cli("status", endpoint=endpoint)
            if s.get("mode") == "fault":
                _cli("fault-reset", endpoint=endpoint)
            return s if s.get("mode") == "idle" else None

        before = wait_until(idle, 60, interval=0.2, what="the daemon in idle")
        d.signal(signal.SIGSTOP)
        time.sleep(0.2)
        d.signal(signal.SIGCONT)
        st = wait_until(
            lambda: (s := _cli("status", endpoint=endpoint)[1]).get("mode") == "fault" and s,
            30,
            what="the daemon to report the stall as a fault",
        )
        assert FaultKind.OVERRUNS in st["fault_kinds"], st
        # a 200 ms stop: at least 190 deadlines skipped (counted), in at least one more stall
        assert st["missed"] - before["missed"] >= 190 and st["stalls"] > before["stalls"], (before, st)
        assert st["longest_stall_cycles"] >= 150, st
        # the watchdog is fed in fault: WATCHDOG=1 keeps coming while the loop runs
        msgs.clear()
        wait_until(
            lambda: got("WATCHDOG=1") and sum("WATCHDOG=1" in m for m in msgs) >= 3,
            30,
            what="WATCHDOG=1 in fault",
        )
        assert _cli("status", endpoint=endpoint)[1]["mode"] == "fault"
        _rc, _r = wait_until(
            lambda: (x := _cli("fault-reset", endpoint=endpoint))[0] == 0 and x,
            30,
            interval=0.2,
            what="fault-reset to be accepted",
        )
        # idle after the reset; a freeze of this VM may fault the loop again meanwhile (a
        # stall of its own, seen in a run with two busy processes): reset that one too
        wait_until(idle, 60, interval=0.2, what="idle after fault-reset")
        d.signal(signal.SIGTERM)
        assert d.wait(60) == 0, d.log(tail=40)
    _no_traceback(d.stderr_text)
    assert (
        "drive states at shutdown: 1: switch on disabled, 2: switch on disabled, 3: switch on disabled"
        in d.stderr_text
    )


@in_private_netns
def test_a_daemon_with_nobody_on_the_bus_exits_5_naming_the_node(procs, tmp_path):
    d = procs.hpfc(
        "daemon", "--interface", "udp_multicast", "--listen", socket_endpoint(tmp_path), cwd=tmp_path
    )
    rc = d.wait(START)
    err = d.stderr_text
    assert rc == 5 and "bring-up failed: node 1" in err and "no SDO response" in err, err
    _no_traceback(err)


@in_private_netns
def test_a_port_taken_leaves_the_emulated_drives_untouched(procs, tmp_path):
    """The same port squatter (and the daemon with the same roles), with the emulator in a
    process of its own: it never saw a SYNC, an NMT start or an enable."""
    auth = auth_init(tmp_path)
    sim = procs.hpfc("sim", "--interface", "udp_multicast", cwd=tmp_path)
    assert sim.wait_for_line("emulator ready", START), sim.log(tail=40)
    with socket.socket() as squatter:
        squatter.bind(("127.0.0.1", 0))
        squatter.listen()
        port = squatter.getsockname()[1]
        d = procs.hpfc(
            "daemon",
            "--interface",
            "udp_multicast",
            "--config",
            str(auth.service_file),
            "--listen",
            f"tcp/127.0.0.1:{port}",
            cwd=tmp_path,
        )
        assert d.wait(START) == 6, d.log(tail=40)
    sim.signal(signal.SIGTERM)
    assert sim.wait(60) == 0
    log = sim.stderr_text
    assert "emulator stopped after 0 SYNCs" in log, log
    assert "operation enabled" not in log.split("drive states at exit:")[-1], log


def test_stop_over_zenoh_amid_10000_requests_is_applied_within_2_cycles(procs, tmp_path):
    """Three clients flood the daemon with 10 000 joint references between them; half-way
    a fourth sends stop. The stop's reply names the cycle it was accepted in; telemetry
    shows STOPPED at most 2 cycles later, and the references that keep coming after it
    are refused (the arm stays stopped)."""
    import threading  # noqa: PLC0415

    import zenoh  # noqa: PLC0415

    from hpfc_hil.service.telemetry import decode  # noqa: PLC0415
    from hpfc_hil.service.zenoh_io import TELEMETRY_KEY, NoDaemonError, command, session_config  # noqa: PLC0415

    endpoint = socket_endpoint(tmp_path)
    d = procs.hpfc("daemon", "--sim", "--listen", endpoint, cwd=tmp_path)
    wait_until(
        lambda: _cli("status", endpoint=endpoint)[1].get("mode") == "idle",
        START,
        what=f"idle\n{d.log(tail=20)}",
    )
    samples: list[tuple[int, str]] = []
    session = zenoh.open(session_config(connect=[endpoint]))
    # telemetry on a session of its own: a reader that falls behind 1 kHz delays only the
    # replies on its own link (tests/service/test_slow_reader.py), never the flood's
    watcher = zenoh.open(session_config(connect=[endpoint]))
    try:

        def keep(sample) -> None:
            x = decode(bytes(sample.payload.to_bytes()))
            samples.append((x.cycle, x.mode))

        watcher.declare_subscriber(TELEMETRY_KEY, keep)
        assert command(session, "position", timeout=10)["ok"]
        sent = [0]
        verdicts: list[bool] = []
        lost: list[str] = []  #: requests no reply came to (a flood thread must not die on one)
        lock = threading.Lock()

        def flood() -> None:
            while True:
                with lock:
                    if sent[0] >= 10_000:
                        return
                    sent[0] += 1
                    k = sent[0]
                try:
                    r = command(session, "ref_joint", {"q": [0.9, -1.2 - 1e-5 * (k % 100), 0.9]}, timeout=10)
                except NoDaemonError as e:
                    lost.append(str(e))
                    continue
                verdicts.append(r["ok"])

        threads = [threading.Thread(target=flood) for _ in range(3)]
        for t in threads:
            t.start()
        wait_until(lambda: sent[0] >= 5000, 300, what="5000 requests sent")
        stop_session = zenoh.open(session_config(connect=[endpoint]))
        try:
            r = command(stop_session, "stop", timeout=10)
        finally:
            stop_session.close()
        assert r["ok"], r
        for t in threads:
            t.join(300)
        assert not any(t.is_alive() for t in threads)
        assert not lost, f"{len(lost)} requests got no reply, e.g. {lost[0]}\n{d.log(tail=30)}"
        stopped = wait_until(
            lambda: next((c for c, m in list(samples) if m == "stopped"), None),
            30,
            what="STOPPED in telemetry",
        )
        print(
            f"\nstop accepted after cycle {r['cycle']}, STOPPED in cycle {stopped}: "
            f"{stopped - r['cycle']} cycle(s)"
        )
        assert r["cycle"] < stopped <= r["cycle"] + 2, (r, stopped)
        after = [m for c, m in list(samples) if c >= stopped]
        assert after and set(after) == {"stopped"}
        assert verdicts.count(True) > 0 and verdicts.count(False) > 0  # accepted before, refused after
    finally:
        watcher.close()
        session.close()
    d.signal(signal.SIGTERM)
    assert d.wait(60) == 0
