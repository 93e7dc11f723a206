"""The daemon as systemd runs it: notify protocol on a real datagram socket, SIGTERM
handling, and the unit file checked by systemd-analyze."""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from command_channel import runtime_env

from hpfc_hil.service.sd_notify import Notifier

ROOT = Path(__file__).resolve().parents[2]


def test_notify_sends_datagrams_to_the_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as srv:
        srv.bind(path)
        n = Notifier(path)
        assert n.notify(READY=1, STATUS="mode idle")
        assert srv.recv(1024) == b"READY=1\nSTATUS=mode idle"
        n.close()
    assert not Notifier("").notify(READY=1)  # outside systemd: a no-op


def test_a_reader_that_is_behind_never_blocks_the_sender(tmp_path):
    """Nobody reads the socket: its queue fills, and every later notify returns False at
    once (counted) instead of blocking the loop thread that sends it."""
    import threading  # noqa: PLC0415

    path = str(tmp_path / "notify.sock")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as srv:
        srv.bind(path)
        n = Notifier(path)
        results: list[bool] = []
        t = threading.Thread(target=lambda: results.extend(n.notify(WATCHDOG=1) for _ in range(5000)))
        t.start()
        t.join(30)
        assert not t.is_alive(), "notify blocked on a full socket"
        assert len(results) == 5000 and results[0] is True
        assert n.dropped == results.count(False) > 0
        n.close()


def test_abstract_socket_names(tmp_path):
    name = f"hpfc-test-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as srv:
        srv.bind("\0" + name)
        Notifier("@" + name).notify(WATCHDOG=1)
        assert srv.recv(64) == b"WATCHDOG=1"


def test_daemon_notifies_and_stops_cleanly_on_sigterm(tmp_path, procs):
    path = str(tmp_path / "notify.sock")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as srv:
        srv.bind(path)
        # the default channel (local), its socket in a runtime directory of this test's own
        env = runtime_env(
            tmp_path, {**os.environ, "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000", "WATCHDOG_PID": ""}
        )
        daemon = procs.hpfc("daemon", "--sim", env=env, cwd=tmp_path)
        msgs: list[str] = []
        deadline = time.monotonic() + 60  # for READY=1 and a WATCHDOG=1, together

        def receive_until(what: str) -> None:
            while not any(what in m for m in msgs):
                left = deadline - time.monotonic()
                if daemon.popen.poll() is not None:
                    raise AssertionError(f"the daemon exited before {what}; got {msgs}\n{daemon.log()}")
                if left <= 0:
                    raise AssertionError(f"no {what} within 60 s of the start; got {msgs}\n{daemon.log()}")
                srv.settimeout(min(left, 1.0))
                with contextlib.suppress(TimeoutError):
                    msgs.append(srv.recv(4096).decode())

        receive_until("READY=1")
        assert msgs[0].startswith("READY=1"), msgs
        receive_until("WATCHDOG=1")
        t0 = time.monotonic()
        daemon.signal(signal.SIGTERM)
        rc = daemon.wait(30)
        stop_s = time.monotonic() - t0
        srv.settimeout(1)
        for _ in range(10_000):  # what it sent before it exited
            try:
                msgs.append(srv.recv(4096).decode())
            except TimeoutError:
                break
    err = daemon.stderr_text
    assert rc == 0, err
    assert any(m.startswith("STATUS=mode idle") for m in msgs), msgs
    assert any(m.startswith("STOPPING=1") for m in msgs), msgs
    assert "daemon stopped after" in err
    print(f"SIGTERM to exit: {stop_s:.3f} s")  # reported; no wall-clock assertion


def _unit_here(tmp_path: Path) -> Path:
    """The shipped unit, with its /opt/hpfc-hil prefix pointed at this checkout."""
    unit = (
        (ROOT / "config" / "hpfc.service")
        .read_text()
        .replace("/opt/hpfc-hil/.venv/bin/hpfc", str(Path(sys.executable).parent / "hpfc"))
        .replace("/opt/hpfc-hil", str(ROOT))
    )
    path = tmp_path / "hpfc.service"
    path.write_text(unit)
    return path


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_unit_file_passes_systemd_analyze_verify(tmp_path):
    path = _unit_here(tmp_path)
    unit = path.read_text()
    r = subprocess.run(["systemd-analyze", "verify", str(path)], capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    assert "Type=notify" in unit and "WatchdogSec=" in unit and "LimitMEMLOCK=infinity" in unit


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_the_unit_is_hardened_and_scores_ok(tmp_path):
    path = _unit_here(tmp_path)
    text = path.read_text()
    # the loop thread alone asks for FIFO: no process-wide policy in the unit
    assert "CPUSchedulingPolicy" not in text and "User=hpfc" in text
    assert "AmbientCapabilities=CAP_SYS_NICE CAP_IPC_LOCK" in text and "RuntimeDirectory=hpfc" in text
    r = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", str(path)],
        capture_output=True,
        text=True,
        check=False,
    )
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+) (\w+)", r.stdout)
    assert m is not None, r.stdout[-2000:] + r.stderr
    print(f"systemd-analyze security: exposure {m[1]} {m[2]}")
    assert float(m[1]) <= 3.0 and m[2] == "OK", r.stdout[-1500:]
