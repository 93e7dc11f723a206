"""The daemon as two processes (docs/architecture.md, "The two processes"): the loop's
process (supervisor, controller, ArmIO, clock; systemd's main process) and the service
process (Zenoh, commands, status, telemetry), meeting through shared memory only.

Real processes (``hpfc daemon --sim``), real Zenoh sessions on its Unix socket, a fake
``NOTIFY_SOCKET`` (a Unix datagram socket this test reads); every process is killed with
its group at the end (the ``procs`` fixture), every wait is bounded, verdicts are on
states, counts and log lines."""

from __future__ import annotations

import json
import os
import signal
import socket
import time
from pathlib import Path

import pytest
import zenoh
from command_channel import socket_endpoint
from processes import group_members, wait_until

from hpfc_hil.service.zenoh_io import STATUS_KEY, TELEMETRY_KEY, NoDaemonError, command, session_config

START = 90  #: seconds a daemon may take to load PyBullet and bring the bus up on a loaded machine


def _status(client) -> dict | None:
    try:
        return command(client, "status", timeout=1.0)
    except NoDaemonError:
        return None


@pytest.fixture
def daemon(tmp_path, procs):
    """A daemon with the emulated arm, its fake notify socket, and a client session."""
    endpoint = socket_endpoint(tmp_path)  # the daemon's Unix socket, in a directory of this test's own
    sock_path = str(tmp_path / "notify.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(sock_path)
    srv.setblocking(False)
    env = {**os.environ, "NOTIFY_SOCKET": sock_path, "WATCHDOG_USEC": "200000", "WATCHDOG_PID": ""}
    d = procs.hpfc("daemon", "--sim", "--listen", endpoint, cwd=tmp_path, env=env)
    client = zenoh.open(session_config(connect=[endpoint]))
    try:
        wait_until(
            lambda: (s := _status(client)) is not None and s.get("mode") == "idle",
            START,
            interval=0.2,
            what=f"the daemon in idle\n{d.log(tail=40)}",
        )
        yield d, client, srv
    finally:
        client.close()
        srv.close()


def _environ(pid: int) -> list[bytes]:
    return Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")


def _notifications(srv: socket.socket) -> list[str]:
    out = []
    while True:
        try:
            out.append(srv.recv(4096).decode())
        except BlockingIOError:
            return out


def test_the_service_process_dies_the_loop_keeps_its_mode_and_a_new_one_attaches(daemon):
    d, client, _srv = daemon
    assert command(client, "position")["ok"]
    before = wait_until(
        lambda: (s := _status(client)) is not None and s["mode"] == "position" and s,
        30,
        what="the joint move to start",
    )
    old_pid = before["service"]["pid"]
    assert before["service"]["generation"] == 1 and before["loop_pid"] == d.pid
    assert old_pid != d.pid
    os.kill(old_pid, signal.SIGKILL)
    assert d.wait_for_line(f"service process {old_pid} ended (exit code -9)", 30), d.log(tail=20)
    after = wait_until(
        lambda: (s := _status(client)) is not None and s["service"]["pid"] != old_pid and s,
        60,
        interval=0.2,
        what=f"a new service process to answer\n{d.log(tail=20)}",
    )
    # the same loop, its cycle count carried on, its mode kept, no fault meanwhile
    assert after["loop_pid"] == d.pid and after["service"]["generation"] == 2
    assert after["cycles"] > before["cycles"], (before["cycles"], after["cycles"])
    assert after["mode"] in ("position", "hold") and after["fault"] == "", after
    assert d.running()
    # the new service process serves commands and telemetry
    got: list[bytes] = []
    sub = client.declare_subscriber(TELEMETRY_KEY, lambda s: got.append(bytes(s.payload.to_bytes())))
    try:
        wait_until(lambda: len(got) >= 50, 30, what="telemetry from the new service process")
    finally:
        sub.undeclare()
    assert command(client, "stop")["ok"]
    st = wait_until(
        lambda: (s := _status(client)) is not None and s["mode"] == "stopped" and s, 10, what="the stop"
    )
    assert st["cycles"] >= after["cycles"]


def test_the_loop_process_dies_the_service_process_reports_it_and_the_watchdog_falls_silent(daemon):
    d, client, srv = daemon
    wait_until(
        lambda: any("WATCHDOG=1" in m for m in _notifications(srv)),
        30,
        what="WATCHDOG=1 from the loop's process",
    )
    st = _status(client)
    assert st is not None
    service_pid = st["service"]["pid"]
    # only the loop's process can speak to systemd: the service process has no socket
    env = _environ(service_pid)
    assert not [v for v in env if v.startswith((b"NOTIFY_SOCKET=", b"WATCHDOG_USEC="))]
    assert any(v.startswith(b"NOTIFY_SOCKET=") for v in _environ(d.pid))
    last: list[dict] = []
    sub = client.declare_subscriber(STATUS_KEY, lambda s: last.append(json.loads(s.payload.to_string())))
    try:
        os.kill(d.pid, signal.SIGKILL)  # the loop's process: no shutdown, nothing said
        wait_until(
            lambda: any(s.get("loop_alive") is False for s in last),
            30,
            what=f"the service process to report the loop gone\n{d.log(tail=20)}",
        )
    finally:
        sub.undeclare()
    gone = next(s for s in last if s.get("loop_alive") is False)
    assert f"the loop process (pid {d.pid}) has ended" in gone["error"], gone
    # the service process exits after saying so; nothing of the daemon is left running
    wait_until(lambda: not group_members(d.pid), 30, what="the daemon's process group to be gone")
    assert f"the loop process (pid {d.pid}) has ended" in d.stderr_text, d.log(tail=10)
    # systemd's watchdog: no WATCHDOG=1 after the loop's process died (it would act after
    # WATCHDOG_USEC); the service process never had the socket
    _notifications(srv)  # what was sent before the kill
    time.sleep(0.5)
    assert not any("WATCHDOG=1" in m for m in _notifications(srv))


def test_a_service_process_asked_to_stop_alone_is_started_again_and_the_loop_runs_on(daemon):
    """SIGTERM to the service process alone (exit 0) is not the daemon's stop — only the
    loop's own shutdown ends the service process: a new one answers, and the
    loop is not affected (tests/service/test_command_path.py has the whole supervision)."""
    d, client, _srv = daemon
    assert command(client, "position")["ok"]
    st = wait_until(
        lambda: (s := _status(client)) is not None and s["mode"] in ("position", "hold") and s,
        30,
        what="the joint move to start",
    )
    pid = st["service"]["pid"]
    os.kill(pid, signal.SIGTERM)
    new = wait_until(
        lambda: (s := _status(client)) is not None and s["service"]["pid"] != pid and s,
        60,
        interval=0.2,
        what=f"a new service process to answer\n{d.log(tail=20)}",
    )
    assert new["service"]["generation"] == 2 and new["loop_pid"] == d.pid
    assert new["mode"] in ("position", "hold") and new["cycles"] > st["cycles"] and new["fault"] == "", new
    assert d.running()
