"""Every endpoint but the Unix socket is authenticated, loopback included
(hpfc_hil/service/endpoints.py): loopback TCP or UDP without credentials is refused at
start; with the roles of `hpfc auth init` it is served to their users and to nobody else
(this user without credentials or with a wrong password, another user, a peer the daemon
connects to); the Zenoh config's connect endpoints and mode are checked like the listen
endpoints; the socket file's mode does not follow the umask; a symbolic link in place of
the runtime directory is refused.

Real processes (``hpfc daemon --sim``, the ``hpfc`` CLI, raw Zenoh clients in processes of
their own, as the ``nobody`` user where this test can switch users), real sessions on
loopback TCP inside the private network namespace the suite runs in. Each process is
killed with its group at the end (``procs``); every wait is bounded; verdicts on exit
codes, messages, reply counts, states and file modes."""

from __future__ import annotations

import json
import os
import pwd
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from command_channel import auth_init, runtime_dir, runtime_env, service_file, socket_endpoint
from processes import wait_until

from drivers.bus_open import only_loopback
from hpfc_hil.service.loopback import free_port

pytestmark = pytest.mark.skipif(
    not only_loopback()[0],
    reason="listens on loopback TCP: only inside a private network namespace with lo alone "
    "(`.ci/run` uses one)",
)
START = 90  #: seconds a daemon may take to load PyBullet and bring the bus up on a loaded machine

#: a raw Zenoh client: argv endpoint, credentials file or "", password override or "",
#: the keys to query as JSON [[key, payload or null], …], seconds to wait for a status
_CLIENT = r"""
import json, os, sys, time
from pathlib import Path
import zenoh
from hpfc_hil.service import access
from hpfc_hil.service.zenoh_io import session_config
endpoint, cred, password = sys.argv[1:4]
keys, wait = json.loads(sys.argv[4]), float(sys.argv[5])
cfg = session_config(connect=[endpoint])
if cred:
    user, pw = access.read_credentials(Path(cred))
    access.apply_client(cfg, user, password or pw)
s = zenoh.open(cfg)
try:
    status = []
    sub = s.declare_subscriber("hpfc/status", lambda x: status.append(1))
    replies = {k: sum(1 for r in s.get(k, payload=p, timeout=1.0) if r.ok) for k, p in keys}
    end = time.monotonic() + wait
    while not status and time.monotonic() < end:
        time.sleep(0.05)
    sub.undeclare()
    print(json.dumps({"uid": os.getuid(), "replies": replies, "status": len(status)}))
finally:
    s.close()
"""

#: everything a client could try, in every name: nothing here may be answered without credentials
HOSTILE = [
    ["hpfc/cmd/position", None],
    ["hpfc/cmd/position/alice", None],
    ["hpfc/cmd/force_on/alice", '{"fx": 2.0}'],
    ["hpfc/cmd/stop", None],
    ["hpfc/cmd/stop/alice", None],
    ["hpfc/cmd/status", None],
    ["hpfc/cmd/status/alice", None],
    ["hpfc/cmd/status/bob", None],
]


def _raw_client(
    endpoint: str,
    keys: list,
    cred: Path | None = None,
    password: str = "",
    wait: float = 2.0,
    as_user: list[str] | None = None,
) -> dict:
    """Run :data:`_CLIENT` (as ``as_user``'s command prefix, if given); its JSON verdict."""
    argv = [*(as_user or []), sys.executable, "-c", _CLIENT, endpoint, str(cred or ""), password]
    argv += [json.dumps(keys), str(wait)]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120, check=False, cwd="/")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.splitlines()[-1])


def _cli(
    endpoint: str, *args: str, cred: Path | None = None, env: dict | None = None
) -> tuple[int, dict, str]:
    argv = [sys.executable, "-m", "hpfc_hil.cli", *args, "--connect", endpoint, "--json", "--timeout", "2"]
    argv += ["--credentials", str(cred)] if cred else []
    r = subprocess.run(argv, capture_output=True, text=True, timeout=60, check=False, env=env)
    lines = r.stdout.strip().splitlines()
    return r.returncode, json.loads(lines[-1]) if lines else {}, r.stderr


def _nothing_started(err: str) -> None:
    assert "nothing was started" in err, err
    assert "bring-up" not in err and "service process" not in err and "Traceback" not in err, err


def _other_user() -> list[str] | None:
    """A command prefix that runs a command as ``nobody`` (no groups), or None."""
    if os.geteuid() != 0:
        return None
    try:
        nobody = pwd.getpwnam("nobody")
    except KeyError:
        return None
    for prefix in (
        ["setpriv", f"--reuid={nobody.pw_uid}", f"--regid={nobody.pw_gid}", "--clear-groups"],
        ["runuser", "-u", "nobody", "--"],
    ):
        if shutil.which(prefix[0]) is None:
            continue
        r = subprocess.run([*prefix, "id", "-u"], capture_output=True, text=True, timeout=30, check=False)
        if r.returncode == 0 and r.stdout.strip() == str(nobody.pw_uid):
            return prefix
    return None


# --- refused at start ------------------------------------------------------------------


@pytest.mark.parametrize(
    "listen", ["tcp/127.0.0.1:{port}", "tcp/localhost:{port}", "udp/127.0.0.1:{port}", "tcp/[::1]:{port}"]
)
def test_loopback_without_credentials_is_refused_at_start(procs, tmp_path, listen):
    endpoint = listen.format(port=free_port())
    d = procs.hpfc("daemon", "--sim", "--listen", endpoint, cwd=tmp_path, env=runtime_env(tmp_path))
    rc = d.wait(START)
    err = d.stderr_text
    assert rc == 3, err
    proto = endpoint.partition("/")[0].upper()
    assert f"listen endpoint {endpoint} is loopback {proto} without authentication (no usrpwd)" in err, err
    assert "any local user could connect; accepted: the local Unix socket (local), or auth_dir" in err
    _nothing_started(err)
    assert not runtime_dir(tmp_path).exists()  # refused before the socket directory was made


def test_loopback_in_service_yaml_is_refused_beside_the_local_socket(procs, tmp_path):
    svc = service_file(tmp_path, zenoh_listen=["local", "tcp/127.0.0.1:7447"])
    d = procs.hpfc("daemon", "--sim", "--config", str(svc), cwd=tmp_path, env=runtime_env(tmp_path))
    rc = d.wait(START)
    err = d.stderr_text
    assert rc == 3 and "listen endpoint tcp/127.0.0.1:7447 is loopback TCP without authentication" in err, err
    _nothing_started(err)


def _zenoh_file(tmp_path: Path, **values) -> str:
    """A Zenoh config as config/zenoh.json5 (peer, no listen endpoints, scouting off) with
    top-level ``values`` replaced, as zenoh-test.json5 in ``tmp_path``; its name."""
    cfg = {
        "mode": "peer",
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    (tmp_path / "zenoh-test.json5").write_text(json.dumps({**cfg, **values}, indent=1) + "\n")
    return "zenoh-test.json5"


@pytest.mark.parametrize("with_roles", [False, True], ids=["no-auth", "auth_dir"])
def test_connect_endpoints_off_the_local_socket_are_refused_with_listen_local(procs, tmp_path, with_roles):
    """`connect: [tcp/127.0.0.1:7460, tcp/192.0.2.1:7447]` and `zenoh_listen: [local]`:
    refused, naming the first connect endpoint that fails — without auth_dir the loopback
    one (no authentication); with it the other one (usrpwd is not enough off loopback)."""
    zfile = _zenoh_file(tmp_path, connect={"endpoints": ["tcp/127.0.0.1:7460", "tcp/192.0.2.1:7447"]})
    values = {"zenoh_config": zfile, "zenoh_listen": ["local"]}
    svc = auth_init(tmp_path, **values).service_file if with_roles else service_file(tmp_path, **values)
    d = procs.hpfc("daemon", "--sim", "--config", str(svc), cwd=tmp_path, env=runtime_env(tmp_path))
    rc = d.wait(START)
    err = d.stderr_text
    assert rc == 3, err
    if with_roles:
        assert "connect endpoint tcp/192.0.2.1:7447 (mode peer: the session connects there" in err, err
        assert "is not loopback and not encrypted" in err
    else:
        assert "connect endpoint tcp/127.0.0.1:7460 (mode peer: the session connects there" in err, err
        assert "is loopback TCP without authentication (no usrpwd): any local user could listen there" in err
    _nothing_started(err)


def test_a_client_mode_session_without_connect_endpoints_is_refused(procs, tmp_path):
    svc = service_file(tmp_path, zenoh_config=_zenoh_file(tmp_path, mode="client"))
    d = procs.hpfc("daemon", "--sim", "--config", str(svc), cwd=tmp_path, env=runtime_env(tmp_path))
    rc = d.wait(START)
    err = d.stderr_text
    assert rc == 3 and "the Zenoh session is in mode client with no connect endpoints" in err, err
    _nothing_started(err)


# --- served with credentials, to their users alone ----------------------------------------


@pytest.fixture
def tcp_daemon(procs, tmp_path):
    """A daemon on loopback TCP with the roles of `hpfc auth init` (alice operator, bob
    observer), answering alice; yields (daemon, auth, endpoint)."""
    auth = auth_init(tmp_path, ("alice",), ("bob",))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    argv = ["daemon", "--sim", "--config", str(auth.service_file), "--listen", endpoint]
    d = procs.hpfc(*argv, cwd=tmp_path, env=runtime_env(tmp_path))
    wait_until(
        lambda: (
            (x := _cli(endpoint, "status", cred=auth.cred("alice")))[0] == 0 and x[1].get("mode") == "idle"
        ),
        START,
        interval=0.5,
        what=f"the daemon to answer alice on {endpoint}\n{d.log(tail=20)}",
    )
    return d, auth, endpoint


def test_loopback_tcp_with_credentials_serves_their_users_and_nobody_else(tcp_daemon):
    d, auth, endpoint = tcp_daemon
    # the raw client reaches the daemon: with alice's credentials, status is answered
    ok = _raw_client(endpoint, [["hpfc/cmd/status/alice", None]], cred=auth.cred("alice"), wait=10.0)
    assert ok["replies"] == {"hpfc/cmd/status/alice": 1} and ok["status"] > 0, ok
    # without credentials, and with alice's name but a wrong password: nothing at all
    for cred, password in ((None, ""), (auth.cred("alice"), "wrong")):
        got = _raw_client(endpoint, HOSTILE, cred=cred, password=password)
        assert got["replies"] == {k: 0 for k, _ in HOSTILE} and got["status"] == 0, (cred, got)
    # the CLI without credentials: silence, exit 4
    rc, _, err = _cli(endpoint, "position")
    assert rc == 4 and "this client (no credentials) is not authorised" in err, err
    rc, st, _ = _cli(endpoint, "status", cred=auth.cred("alice"))
    assert rc == 0 and st["mode"] == "idle", st  # nothing reached the loop
    assert " from a client" not in d.stderr_text and "position from" not in d.stderr_text
    # alice, the operator, moves the arm
    rc, r, err = _cli(endpoint, "position", cred=auth.cred("alice"))
    assert rc == 0 and r["ok"] is True, err
    assert d.wait_for_line("position from alice (operator) on hpfc/cmd/position/alice: accepted", 10)
    d.signal(signal.SIGTERM)
    assert d.wait(60) == 0, d.log(tail=20)


def test_another_user_without_credentials_gets_nothing_on_loopback_tcp(tcp_daemon):
    """As ``nobody`` (the issue's attacker): nothing accepted, no status; the same user
    with a copy of alice's credentials is answered, so the route was there."""
    as_nobody = _other_user()
    if as_nobody is None:
        pytest.skip("needs root and setpriv or runuser to run a client as the user nobody")
    d, auth, endpoint = tcp_daemon
    got = _raw_client(endpoint, HOSTILE, as_user=as_nobody)
    assert got["uid"] == pwd.getpwnam("nobody").pw_uid
    assert got["replies"] == {k: 0 for k, _ in HOSTILE} and got["status"] == 0, got
    rc, st, _ = _cli(endpoint, "status", cred=auth.cred("alice"))
    assert rc == 0 and st["mode"] == "idle", st
    assert " from a client" not in d.stderr_text and "stop from" not in d.stderr_text
    nobody = pwd.getpwnam("nobody")
    with tempfile.TemporaryDirectory(prefix="hpfc-nobody-") as td:  # alice's file, given to nobody
        cred = Path(td) / "alice.cred"
        shutil.copy(auth.cred("alice"), cred)
        for p in (Path(td), cred):
            os.chown(p, nobody.pw_uid, nobody.pw_gid)
        ok = _raw_client(endpoint, [["hpfc/cmd/status/alice", None]], cred=cred, wait=10.0, as_user=as_nobody)
    assert ok["uid"] == nobody.pw_uid and ok["replies"] == {"hpfc/cmd/status/alice": 1}, ok


_ROGUE = r"""
import json, sys, time
import zenoh
from hpfc_hil.service.zenoh_io import session_config
s = zenoh.open(session_config(listen=[sys.argv[1]]))
keys = json.loads(sys.argv[2])
try:
    for n in range(int(sys.argv[3])):
        replies = sum(1 for k, p in keys for r in s.get(k, payload=p, timeout=1.0) if r.ok)
        peers = len(list(s.info.peers_zid()))
        print(json.dumps({"round": n, "replies": replies, "peers": peers}), flush=True)
        time.sleep(0.5)
finally:
    s.close()
"""


def test_a_peer_the_daemon_connects_to_gets_nothing(procs, tmp_path):
    """The issue's attack on `connect`: a peer (as nobody where possible) listens on the
    loopback port the daemon's Zenoh config connects to. With auth_dir the daemon starts
    (usrpwd and the ACL cover connect endpoints too) and the peer gets no reply to
    anything, in every round after the daemon answered alice."""
    port = free_port()
    zfile = _zenoh_file(tmp_path, connect={"endpoints": [f"tcp/127.0.0.1:{port}"]})
    auth = auth_init(tmp_path, zenoh_config=zfile, zenoh_listen=["local"])
    rounds = 120  # at most ~3 min: ended by the test once it has what it needs
    argv = [sys.executable, "-c", _ROGUE, f"tcp/127.0.0.1:{port}", json.dumps(HOSTILE), str(rounds)]
    rogue = procs.spawn([*(_other_user() or []), *argv], cwd="/")
    env = runtime_env(tmp_path)
    d = procs.hpfc("daemon", "--sim", "--config", str(auth.service_file), cwd=tmp_path, env=env)
    local = socket_endpoint(tmp_path)
    wait_until(
        lambda: (
            (x := _cli(local, "status", cred=auth.cred("alice"), env=env))[0] == 0
            and x[1].get("mode") == "idle"
        ),
        START,
        interval=0.5,
        what=f"the daemon to answer alice on its socket\n{d.log(tail=20)}",
    )

    def rounds_done() -> list[dict]:
        return [json.loads(line) for line in rogue.stdout_text.splitlines() if line.startswith("{")]

    seen = len(rounds_done())
    wait_until(
        lambda: len(rounds_done()) >= seen + 3, 120, what=f"3 rounds of the rogue peer\n{rogue.log(tail=20)}"
    )
    done = rounds_done()
    assert all(r["replies"] == 0 for r in done), done
    rc, st, _ = _cli(local, "status", cred=auth.cred("alice"), env=env)
    assert rc == 0 and st["mode"] == "idle", st
    assert " from a client" not in d.stderr_text and "stop from" not in d.stderr_text
    rogue.kill_group()
    d.signal(signal.SIGTERM)
    assert d.wait(60) == 0, d.log(tail=20)


# --- the local socket ------------------------------------------------------------------


@pytest.mark.parametrize(("dir_mode", "socket_mode"), [(None, 0o600), (0o750, 0o660)], ids=["made", "0750"])
def test_under_umask_000_the_socket_is_0600_or_0660_with_a_group_directory(
    procs, tmp_path, dir_mode, socket_mode
):
    """The daemon started under ``umask 000``: its socket ends 0600 in the directory it
    makes (0700), 0660 in one that lets its group in (the unit's /run/hpfc, 0750)."""
    rt = runtime_dir(tmp_path)
    if dir_mode is not None:
        rt.mkdir()
        rt.chmod(dir_mode)
    env = runtime_env(tmp_path)
    d = procs.spawn(
        ["sh", "-c", 'umask 000 && exec "$0" -m hpfc_hil.cli daemon --sim', sys.executable],
        cwd=tmp_path,
        env=env,
    )
    wait_until(
        lambda: (
            (x := _cli(socket_endpoint(tmp_path), "status", env=env))[0] == 0 and x[1].get("mode") == "idle"
        ),
        START,
        interval=0.5,
        what=f"the daemon to answer on its socket\n{d.log(tail=20)}",
    )
    sock = rt / "zenoh.sock"
    assert stat.S_ISSOCK(sock.lstat().st_mode)
    assert stat.S_IMODE(rt.stat().st_mode) == (dir_mode or 0o700)
    assert stat.S_IMODE(sock.lstat().st_mode) == socket_mode, oct(sock.lstat().st_mode)
    d.signal(signal.SIGTERM)
    assert d.wait(60) == 0, d.log(tail=20)


def test_a_symlinked_runtime_directory_is_refused_by_daemon_and_cli(procs, tmp_path):
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    link = tmp_path / "rt-link"
    link.symlink_to(real)
    env = {**os.environ, "HPFC_RUNTIME_DIR": str(link)}
    d = procs.hpfc("daemon", "--sim", cwd=tmp_path, env=env)
    rc = d.wait(START)
    err = d.stderr_text
    assert rc == 6, err
    assert f"zenoh: the socket directory {link} is a symbolic link (to {real}); accepted: a directory" in err
    assert "no drive was touched" in err and "bring-up" not in err and "Traceback" not in err
    r = subprocess.run(
        [sys.executable, "-m", "hpfc_hil.cli", "status", "--json", "--timeout", "2"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        env=env,
    )
    assert r.returncode == 4, r.stderr
    assert f"hpfc status: the daemon's socket directory {link} is a symbolic link (to {real})" in r.stderr
    assert list(real.iterdir()) == []
