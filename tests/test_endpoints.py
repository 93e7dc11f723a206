"""Who can reach the command channel (hpfc_hil/service/endpoints.py): the local socket's
directory, loopback, and the refusal to listen off loopback without mTLS and the ACL.
Real sockets, real Zenoh configs; verdicts on the texts and on the files."""

from __future__ import annotations

import json
import os
import socket
import stat

import pytest
import zenoh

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


def _cfg(**inserts) -> zenoh.Config:
    cfg = session_config(listen=[])
    for key, value in inserts.items():
        cfg.insert_json5(key.replace("__", "/"), json.dumps(value))
    return cfg


def test_listening_off_loopback_needs_tls_mtls_and_the_acl():
    assert ep.exposure_problem(["tcp/127.0.0.1:7447", "local"], _cfg()) is None
    p = ep.exposure_problem(["tcp/0.0.0.0:7447"], _cfg())
    assert p is not None and p.startswith("tcp/0.0.0.0:7447 is not loopback and not encrypted")
    p = ep.exposure_problem(["tls/0.0.0.0:7447"], _cfg())
    assert p is not None and "lacks mTLS" in p and "enable_mtls: true" in p and "root_ca_certificate" in p
    tls = {
        "enable_mtls": True,
        "root_ca_certificate": "ca.pem",
        "listen_certificate": "d.pem",
        "listen_private_key": "d.key",
    }
    p = ep.exposure_problem(["tls/0.0.0.0:7447"], _cfg(transport__link__tls=tls))
    assert p is not None and "no access control" in p
    cfg = _cfg(transport__link__tls=tls, access_control__enabled=True)
    assert ep.exposure_problem(["tls/0.0.0.0:7447"], cfg) is None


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
