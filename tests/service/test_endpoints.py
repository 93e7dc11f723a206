"""Who can reach the command channel (hpfc_hil/service/endpoints.py): the local socket
(its directory, its own mode, no symbolic links), and the rule for every other endpoint —
listen and connect, loopback included — authentication and the access control list.
Real sockets, real Zenoh configs (with what `access.apply_server` inserts from an
`hpfc auth init` directory); verdicts on the texts and on the files."""

from __future__ import annotations

import json
import os
import re
import socket
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from hpfc_base.paths import default_config_dir
from hpfc_hil.service import access
from hpfc_hil.service import endpoints as ep
from hpfc_hil.service.zenoh_io import session_config


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("local", True),
        ("unixsock-stream//run/hpfc/zenoh.sock", True),
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.3.2.1:7447?iface=lo", True),
        ("tcp/localhost:7447", True),
        ("tcp/[::1]:7447", True),
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:7447", False),
        ("tcp/192.168.1.10:7447", False),
        ("tls/daemon.example.org:7447", False),
        ("udp/10.0.0.2:7447", False),
    ],
)
def test_what_counts_as_loopback(endpoint, loopback):
    assert ep.is_loopback(endpoint) is loopback


def _cfg(listen: list[str] | None = None, **inserts) -> zenoh.Config:
    """The shipped Zenoh config as the daemon builds it, with ``inserts`` (``a__b`` for
    the key ``a/b``) as JSON."""
    cfg = session_config(listen=listen or [])
    for key, value in inserts.items():
        cfg.insert_json5(key.replace("__", "/"), json.dumps(value))
    return cfg


@pytest.fixture(scope="module")
def auth_dirs(tmp_path_factory) -> dict[str, Path]:
    """What `hpfc auth init` writes: ``usrpwd`` (passwords) and ``lab`` (mTLS)."""
    base = tmp_path_factory.mktemp("auth")
    access.init(base / "usrpwd", ["alice"], ["bob"])
    access.init(base / "lab", ["alice"], ["bob"], lab=True)
    return {"usrpwd": base / "usrpwd", "lab": base / "lab"}


def _with_roles(cfg: zenoh.Config, auth: Path) -> zenoh.Config:
    """What the daemon does with ``auth_dir`` before it calls exposure_problem."""
    access.apply_server(cfg, auth, access.load_roles(auth))
    return cfg


LOOPBACK = [
    "tcp/127.0.0.1:7447",
    "tcp/localhost:7447",
    "tcp/[::1]:7447",
    "tcp/127.3.2.1:7447?iface=lo",
    "udp/127.0.0.1:7447",
    "tls/127.0.0.1:7447",
    "quic/localhost:7447",
]


@pytest.mark.parametrize("endpoint", LOOPBACK)
def test_loopback_without_authentication_is_refused(endpoint):
    p = ep.exposure_problem([endpoint], _cfg([endpoint]))
    proto = endpoint.partition("/")[0]
    assert p is not None and p.startswith(
        f"listen endpoint {endpoint} is loopback {proto.upper()} without authentication"
    ), p
    assert "any local user could connect" in p
    assert "accepted: the local Unix socket (local), or auth_dir from `hpfc auth init`" in p
    assert ("or mTLS" in p) == (proto in ("tls", "quic"))  # mTLS is offered where it applies


def test_only_unix_sockets_need_no_authentication(tmp_path):
    unix = [f"unixsock-stream/{tmp_path / 'zenoh.sock'}", "unixsock-stream//run/hpfc/zenoh.sock"]
    assert ep.exposure_problem(["local", *unix], _cfg(unix)) is None


@pytest.mark.parametrize("endpoint", LOOPBACK)
def test_loopback_with_the_usrpwd_roles_of_auth_init_is_accepted(endpoint, auth_dirs):
    cfg = _with_roles(_cfg([endpoint]), auth_dirs["usrpwd"])
    usrpwd = json.loads(cfg.get_json("transport/auth/usrpwd"))
    acl = json.loads(cfg.get_json("access_control"))
    assert usrpwd["dictionary_file"] == str(auth_dirs["usrpwd"] / "users.txt")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert ep.exposure_problem([endpoint], cfg) is None


def test_authentication_without_the_access_control_list_is_refused(auth_dirs):
    endpoint = "tcp/127.0.0.1:7447"
    usrpwd = {"user": "d", "password": "p", "dictionary_file": str(auth_dirs["usrpwd"] / "users.txt")}
    p = ep.exposure_problem([endpoint], _cfg([endpoint], transport__auth__usrpwd=usrpwd))
    assert p == (
        f"listen endpoint {endpoint} is authenticated but the Zenoh config has no access control "
        "(access_control.enabled: true); accepted: the access control list that auth_dir adds "
        "(`hpfc auth init`)"
    )
    cfg = _cfg([endpoint], transport__auth__usrpwd=usrpwd, access_control={"enabled": True})
    assert ep.exposure_problem([endpoint], cfg) is None  # Zenoh's default permission: deny
    cfg.insert_json5("access_control/default_permission", '"allow"')
    p = ep.exposure_problem([endpoint], cfg)
    assert p is not None and "access_control.default_permission is 'allow', not 'deny'" in p


def test_the_lab_roles_authenticate_tls_and_quic_but_not_tcp_or_udp(auth_dirs):
    for endpoint in ("tls/127.0.0.1:7447", "quic/localhost:7447", "tls/0.0.0.0:7447", "quic/[::]:7447"):
        assert ep.exposure_problem([endpoint], _with_roles(_cfg([endpoint]), auth_dirs["lab"])) is None
    for endpoint in ("tcp/127.0.0.1:7447", "udp/127.0.0.1:7447"):
        p = ep.exposure_problem([endpoint], _with_roles(_cfg([endpoint]), auth_dirs["lab"]))
        proto = endpoint.partition("/")[0]
        assert p is not None and f"the config's mTLS applies to tls/ and quic/ only, not to {proto}/" in p


def test_off_loopback_only_tls_or_quic_with_mtls_and_the_acl_is_accepted(auth_dirs):
    p = ep.exposure_problem(["tcp/0.0.0.0:7447"], _cfg())
    assert p is not None and p.startswith(
        "listen endpoint tcp/0.0.0.0:7447 is not loopback and not encrypted"
    )
    assert "accepted off loopback: tls/ or quic/ endpoints with mTLS and the access control list" in p
    # usrpwd is not enough off loopback: a password over plain TCP to the network
    p = ep.exposure_problem(["tcp/0.0.0.0:7447"], _with_roles(_cfg(), auth_dirs["usrpwd"]))
    assert p is not None and "is not loopback and not encrypted" in p
    p = ep.exposure_problem(["tls/0.0.0.0:7447"], _with_roles(_cfg(), auth_dirs["usrpwd"]))
    assert p is not None and "lacks mTLS" in p
    p = ep.exposure_problem(["tls/0.0.0.0:7447"], _cfg())
    assert p is not None and "lacks mTLS" in p and "enable_mtls: true" in p and "root_ca_certificate" in p
    tls = {
        "enable_mtls": True,
        "root_ca_certificate": "ca.pem",
        "listen_certificate": "d.pem",
        "listen_private_key": "d.key",
    }
    p = ep.exposure_problem(["tls/0.0.0.0:7447"], _cfg(transport__link__tls=tls))
    assert p is not None and "is not loopback but the Zenoh config has no access control" in p
    cfg = _cfg(transport__link__tls=tls, access_control__enabled=True)
    assert ep.exposure_problem(["tls/0.0.0.0:7447"], cfg) is None


def test_the_configs_listen_endpoints_count_too_per_mode_or_not():
    cfg = _cfg()
    cfg.insert_json5("listen/endpoints", json.dumps({"peer": ["tcp/127.0.0.1:7447"], "router": []}))
    p = ep.exposure_problem([], cfg)
    assert p is not None and p.startswith("listen endpoint tcp/127.0.0.1:7447 is loopback TCP")
    cfg.insert_json5("listen/endpoints", json.dumps({"peer": [], "router": ["tcp/127.0.0.1:7447"]}))
    assert ep.exposure_problem([], cfg) is None  # a peer does not open the router's


def test_connect_endpoints_off_the_local_socket_need_the_same(auth_dirs, tmp_path):
    """What the session connects to can query it: the connect endpoints pass the same
    rule as the listen ones (`connect: [tcp/127.0.0.1:7460, tcp/192.0.2.1:7447]`
    with `zenoh_listen: [local]`)."""
    unix = f"unixsock-stream/{tmp_path / 'zenoh.sock'}"
    connect = ["tcp/127.0.0.1:7460", "tcp/192.0.2.1:7447"]
    p = ep.exposure_problem([unix], _cfg([unix], connect__endpoints=connect))
    assert p is not None and p.startswith(
        "connect endpoint tcp/127.0.0.1:7460 (mode peer: the session connects there, and what answers "
        "can query it) is loopback TCP without authentication (no usrpwd): any local user could listen there"
    ), p
    cfg = _with_roles(_cfg([unix], connect__endpoints=connect), auth_dirs["usrpwd"])
    p = ep.exposure_problem([unix], cfg)
    assert p is not None and p.startswith("connect endpoint tcp/192.0.2.1:7447 (mode peer")
    assert "is not loopback and not encrypted" in p
    cfg = _with_roles(_cfg([unix], connect__endpoints=connect[:1]), auth_dirs["usrpwd"])
    assert ep.exposure_problem([unix], cfg) is None
    per_mode = {"peer": ["udp/127.0.0.1:7461"], "client": []}
    p = ep.exposure_problem([unix], _cfg([unix], connect__endpoints=per_mode))
    assert p is not None and p.startswith("connect endpoint udp/127.0.0.1:7461 (mode peer")
    assert ep.exposure_problem([unix], _cfg([unix], connect__endpoints=[unix])) is None


def test_a_unix_socket_the_session_connects_to_must_be_in_a_directory_of_its_own(tmp_path):
    """Whoever could make the socket there could answer, and query the daemon: a connect
    endpoint's directory is checked as the CLI checks the daemon's."""
    ours = tmp_path / "ours"
    ours.mkdir(mode=0o700)
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    ok = f"unixsock-stream/{ours / 'peer.sock'}"
    assert ep.exposure_problem([], _cfg(connect__endpoints=[ok])) is None
    bad = f"unixsock-stream/{shared / 'peer.sock'}"
    p = ep.exposure_problem([], _cfg(connect__endpoints=[bad]))
    assert p is not None and p.startswith(f"connect endpoint {bad} (mode peer: the session connects there")
    assert f"socket directory {shared} is writable by group or others (mode 777)" in p
    missing = f"unixsock-stream/{tmp_path / 'nowhere' / 'peer.sock'}"
    p = ep.exposure_problem([], _cfg(connect__endpoints=[missing]))
    assert p is not None and f"its directory {tmp_path / 'nowhere'} does not exist" in p


def test_a_client_session_needs_connect_endpoints_that_pass(auth_dirs, tmp_path):
    unix = f"unixsock-stream/{tmp_path / 'zenoh.sock'}"
    p = ep.exposure_problem([unix], _cfg([unix], mode="client"))
    assert p == (
        "the Zenoh session is in mode client with no connect endpoints: a client takes its queries "
        "from the router it connects to and none is named; accepted: mode peer (config/zenoh.json5), "
        "or mode client with connect endpoints that pass these checks"
    )
    cfg = _cfg([unix], mode="client", connect__endpoints=["tcp/127.0.0.1:7447"])
    p = ep.exposure_problem([unix], cfg)
    assert p is not None and p.startswith(
        "connect endpoint tcp/127.0.0.1:7447 (mode client: the session takes its queries from the router "
        "there) is loopback TCP without authentication"
    ), p
    assert ep.exposure_problem([unix], _with_roles(cfg, auth_dirs["usrpwd"])) is None
    assert ep.exposure_problem([unix], _cfg([unix], mode="client", connect__endpoints=[unix])) is None


@pytest.mark.parametrize("name", ["zenoh.json5", "zenoh-lab.json5"])
def test_the_shipped_zenoh_configs_pass_on_the_local_socket(name):
    cfg = session_config(listen=[ep.local_endpoint()], path=default_config_dir() / name)
    assert ep.session_mode(cfg) == "peer" and ep.config_endpoints(cfg, "connect/endpoints") == []
    assert ep.exposure_problem([ep.local_endpoint()], cfg) is None


def test_the_daemon_makes_its_socket_directory_for_its_user_alone(tmp_path):
    d = tmp_path / "run"
    endpoint = f"unixsock-stream/{d / 'zenoh.sock'}"
    ep.prepare_for_daemon(endpoint)
    assert stat.S_IMODE(d.stat().st_mode) == 0o700 and d.stat().st_uid == os.getuid()
    ep.check_for_client(endpoint)  # the client accepts it


def test_a_directory_others_may_write_is_refused_by_daemon_and_client(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    d.chmod(0o777)
    endpoint = f"unixsock-stream/{d / 'zenoh.sock'}"
    with pytest.raises(ep.EndpointError, match="writable by group or others \\(mode 777\\)"):
        ep.prepare_for_daemon(endpoint)
    with pytest.raises(ep.EndpointError, match="not talking to whatever listens there"):
        ep.check_for_client(endpoint)


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to give a directory to another user")
def test_a_directory_of_another_user_is_refused_by_daemon_and_client(tmp_path):
    d = tmp_path / "run"
    d.mkdir(mode=0o755)
    os.chown(d, 54321, 54321)
    endpoint = f"unixsock-stream/{d / 'zenoh.sock'}"
    with pytest.raises(ep.EndpointError, match="belongs to uid 54321, not to this user"):
        ep.prepare_for_daemon(endpoint)
    with pytest.raises(
        ep.EndpointError, match="belongs to uid 54321 \\(accepted: this user, root or 'hpfc'\\)"
    ):
        ep.check_for_client(endpoint)


def test_a_socket_left_by_a_dead_daemon_is_removed_and_a_live_one_refused(tmp_path):
    d = tmp_path / "run"
    d.mkdir(mode=0o700)
    path = d / "zenoh.sock"
    endpoint = f"unixsock-stream/{path}"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(path))
    stale.close()  # bound, never listening: what a killed daemon leaves
    ep.prepare_for_daemon(endpoint)
    assert not path.exists()
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as live:
        live.bind(str(path))
        live.listen(1)
        with pytest.raises(ep.EndpointError, match=r"a process already listens on .*another daemon running"):
            ep.prepare_for_daemon(endpoint)
    path.unlink()
    path.write_text("not a socket")
    with pytest.raises(ep.EndpointError, match="exists and is not a socket"):
        ep.prepare_for_daemon(endpoint)


def test_the_local_endpoint_follows_the_runtime_directory(tmp_path, monkeypatch):
    monkeypatch.setenv("HPFC_RUNTIME_DIR", str(tmp_path / "rt"))
    assert ep.local_endpoint() == f"unixsock-stream/{tmp_path / 'rt' / 'zenoh.sock'}"
    assert ep.resolve(["local", "tcp/127.0.0.1:1"]) == [ep.local_endpoint(), "tcp/127.0.0.1:1"]
    monkeypatch.delenv("HPFC_RUNTIME_DIR")
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "xdg"))
    if not os.path.isdir("/run/hpfc"):
        assert ep.runtime_dir() == tmp_path / "xdg" / "hpfc"


def test_a_symlinked_socket_directory_is_refused_by_daemon_and_client(tmp_path):
    """HPFC_RUNTIME_DIR (or any socket directory) that is a symbolic link — to a good
    directory, or to nothing — is refused: the link's target is not what was checked."""
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    for target in (real, tmp_path / "nowhere"):
        link = tmp_path / f"link-to-{target.name}"
        link.symlink_to(target)
        endpoint = f"unixsock-stream/{link / 'zenoh.sock'}"
        link_re, target_re = re.escape(str(link)), re.escape(str(target))
        what = rf"{link_re} is a symbolic link \(to {target_re}\); accepted: a directory"
        with pytest.raises(
            ep.EndpointError, match=rf"^the socket directory {what}, not a link to one; refused$"
        ):
            ep.prepare_for_daemon(endpoint)
        with pytest.raises(
            ep.EndpointError,
            match=rf"^the daemon's socket directory {what}.* not talking to whatever listens there$",
        ):
            ep.check_for_client(endpoint)
    assert not (tmp_path / "nowhere").exists()  # the daemon made nothing through the dangling link


def test_a_symlink_in_place_of_the_socket_is_refused_by_daemon_and_client(tmp_path):
    d = tmp_path / "run"
    d.mkdir(mode=0o700)
    path = d / "zenoh.sock"
    path.symlink_to(tmp_path / "elsewhere.sock")
    endpoint = f"unixsock-stream/{path}"
    with pytest.raises(
        ep.EndpointError,
        match=f"^{re.escape(str(path))} is a symbolic link; accepted: nothing there, or a socket",
    ):
        ep.prepare_for_daemon(endpoint)
    with pytest.raises(
        ep.EndpointError, match=f"^the daemon's socket {re.escape(str(path))} is a symbolic link"
    ):
        ep.check_for_client(endpoint)
    assert path.is_symlink()  # not removed: it is not the daemon's to remove


def _python(code: str, endpoint: str) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter (its own umask) with ``endpoint`` as argv[1]."""
    return subprocess.run(
        [sys.executable, "-c", code, endpoint], capture_output=True, text=True, timeout=60, check=False
    )


def test_a_socket_directory_made_under_umask_000_is_0700(tmp_path):
    code = (
        "import os, sys; os.umask(0); from hpfc_hil.service import endpoints as ep; "
        "ep.prepare_for_daemon(sys.argv[1])"
    )
    d = tmp_path / "rt"
    r = _python(code, f"unixsock-stream/{d / 'zenoh.sock'}")
    assert r.returncode == 0, r.stderr
    assert stat.S_IMODE(d.stat().st_mode) == 0o700


def _bound_socket(path: Path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(path))
    s.listen(1)
    return s


@pytest.mark.parametrize(("dir_mode", "umask", "mode"), [(0o700, 0o077, 0o600), (0o750, 0o007, 0o660)])
def test_the_socket_gets_its_mode_from_its_directory_not_from_the_umask(tmp_path, dir_mode, umask, mode):
    """A socket born 0777 (as under umask 000) ends 0600, or 0660 in a directory that lets
    its group in (the unit's /run/hpfc: hpfc-operators, 0750)."""
    d = tmp_path / "run"
    d.mkdir()
    d.chmod(dir_mode)
    path = d / "zenoh.sock"
    endpoint = f"unixsock-stream/{path}"
    assert ep.socket_umask(endpoint) == umask
    with _bound_socket(path):
        path.chmod(0o777)
        ep.restrict_socket(endpoint)
        assert stat.S_IMODE(path.lstat().st_mode) == mode and stat.S_ISSOCK(path.lstat().st_mode)
    ep.restrict_socket("tcp/127.0.0.1:7447")  # no socket file: nothing to do
    assert ep.socket_umask("tcp/127.0.0.1:7447") == 0o077
    assert ep.session_umask([endpoint, "tcp/127.0.0.1:7447"]) == 0o077 and ep.session_umask([]) == 0o077
    assert ep.session_umask([endpoint]) == umask


def test_a_socket_bound_under_the_session_umask_is_never_born_wider(tmp_path):
    """Under umask 000, a socket bound with :func:`socket_umask` in force is born without
    the bits for others (and, in a 0700 directory, for its group)."""
    code = """
import os, socket, stat, sys
from hpfc_hil.service import endpoints as ep
os.umask(0)
endpoint = sys.argv[1]
old = os.umask(ep.socket_umask(endpoint))
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.bind(str(ep.socket_path(endpoint)))
os.umask(old)
born = stat.S_IMODE(os.lstat(ep.socket_path(endpoint)).st_mode)
ep.restrict_socket(endpoint)
print(oct(born), oct(stat.S_IMODE(os.lstat(ep.socket_path(endpoint)).st_mode)))
"""
    for dir_mode, born, final in ((0o700, "0o700", "0o600"), (0o750, "0o770", "0o660")):
        d = tmp_path / f"run-{dir_mode:o}"
        d.mkdir()
        d.chmod(dir_mode)
        r = _python(code, f"unixsock-stream/{d / 'zenoh.sock'}")
        assert r.returncode == 0, r.stderr
        assert r.stdout.split() == [born, final]


def test_restrict_socket_refuses_what_is_not_the_sessions_socket(tmp_path):
    d = tmp_path / "run"
    d.mkdir(mode=0o700)
    path = d / "zenoh.sock"
    endpoint = f"unixsock-stream/{path}"
    with pytest.raises(
        ep.EndpointError, match=f"the socket {re.escape(str(path))} cannot be found to set its mode"
    ):
        ep.restrict_socket(endpoint)
    path.write_text("")
    path.chmod(0o644)
    with pytest.raises(
        ep.EndpointError, match=rf"^{re.escape(str(path))} is not a socket \(mode -rw-r--r--\); refused$"
    ):
        ep.restrict_socket(endpoint)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644  # left as it was
    path.unlink()
    with _bound_socket(tmp_path / "elsewhere.sock"):
        (tmp_path / "elsewhere.sock").chmod(0o777)
        path.symlink_to(tmp_path / "elsewhere.sock")
        with pytest.raises(
            ep.EndpointError, match=f"^{re.escape(str(path))} is a symbolic link, not the session's socket"
        ):
            ep.restrict_socket(endpoint)
        assert stat.S_IMODE((tmp_path / "elsewhere.sock").lstat().st_mode) == 0o777  # not followed
