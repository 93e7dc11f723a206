"""Who can reach the daemon : the default channel is the daemon's
Unix socket in a directory only its user can write; an impostor on that path stops the
daemon before any drive is touched; listening off loopback without mTLS and access
control is refused at start. (The unit's `systemd-analyze security`: tests/service/test_daemon.py.)

Real processes (``hpfc daemon --sim``, the ``hpfc`` CLI), real Unix sockets; each
process is killed with its group at the end (``procs``), every wait is bounded."""

from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from processes import wait_until

from hpfc_hil.service.loopback import free_port

ROOT = Path(__file__).resolve().parents[2]
START = 90  #: seconds a daemon may take to load PyBullet and bring the bus up on a loaded machine


def _cli(env: dict, *args: str) -> tuple[int, dict, str]:
    r = subprocess.run(
        [sys.executable, "-m", "hpfc_hil.cli", *args, "--json", "--timeout", "2"],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
        env=env,
    )
    lines = r.stdout.strip().splitlines()
    return r.returncode, json.loads(lines[-1]) if lines else {}, r.stderr


def test_the_default_channel_is_the_daemons_own_unix_socket(procs, tmp_path):
    """No --listen, no --connect: the daemon makes its socket directory (0700) and the
    CLI finds it; the socket is gone once the daemon stopped."""
    rt = tmp_path / "rt"
    env = {**os.environ, "HPFC_RUNTIME_DIR": str(rt)}
    d = procs.hpfc("daemon", "--sim", cwd=tmp_path, env=env)
    st = wait_until(
        lambda: (x := _cli(env, "status"))[0] == 0 and x[1].get("mode") == "idle" and x[1],
        START,
        interval=0.5,
        what=f"the daemon to answer on its socket\n{d.log(tail=20)}",
    )
    assert st["loop_pid"] == d.pid
    assert stat.S_IMODE(rt.stat().st_mode) == 0o700 and rt.stat().st_uid == os.getuid()
    assert stat.S_ISSOCK((rt / "zenoh.sock").stat().st_mode)
    assert f"zenoh on unixsock-stream/{rt / 'zenoh.sock'}" in d.stderr_text
    d.signal(15)
    assert d.wait(60) == 0, d.log(tail=20)
    assert not (rt / "zenoh.sock").exists()


def test_an_impostor_on_the_socket_path_stops_the_daemon_before_any_drive_is_touched(procs, tmp_path):
    rt = tmp_path / "rt"
    rt.mkdir(mode=0o700)
    path = rt / "zenoh.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as impostor:
        impostor.bind(str(path))
        impostor.listen(1)
        d = procs.hpfc("daemon", "--sim", cwd=tmp_path, env={**os.environ, "HPFC_RUNTIME_DIR": str(rt)})
        rc = d.wait(START)
    err = d.stderr_text
    assert rc == 6, err
    assert (
        f"zenoh: a process already listens on {path} (another daemon running?); no drive was touched" in err
    )
    assert "bring-up" not in err and "service process" not in err and "Traceback" not in err


def test_a_client_refuses_a_socket_directory_others_may_write(tmp_path):
    rt = tmp_path / "rt"
    rt.mkdir()
    rt.chmod(0o777)
    rc, _, err = _cli({**os.environ, "HPFC_RUNTIME_DIR": str(rt)}, "status")
    assert rc == 4, err
    assert f"hpfc status: the daemon's socket directory {rt} is writable by group or others (mode 777)" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("listen", ["tcp/0.0.0.0:{port}", "tcp/[::]:{port}", "tls/0.0.0.0:{port}"])
def test_listening_off_loopback_without_mtls_and_acl_is_refused_at_start(procs, tmp_path, listen):
    endpoint = listen.format(port=free_port())
    d = procs.hpfc("daemon", "--sim", "--listen", endpoint, cwd=tmp_path)
    rc = d.wait(START)
    err = d.stderr_text
    assert rc == 3, err
    assert "config: " in err and f"listen endpoint {endpoint} is not loopback" in err, err
    assert "nothing was started" in err
    assert ("not encrypted" in err) == endpoint.startswith("tcp/")
    assert ("lacks mTLS" in err) == endpoint.startswith("tls/")
    assert "bring-up" not in err and "service process" not in err and "Traceback" not in err
