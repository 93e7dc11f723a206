"""The lab profile: the daemon listening off loopback with mTLS both ways and an ACL by
certificate common name (``hpfc auth init --lab``). A real daemon on ``tls/0.0.0.0``
(inside the private network namespace the suite runs in: lo alone), real Zenoh TLS
sessions, certificates from the project's own CA and from another; verdicts on replies
and silences, and on the audit log."""

from __future__ import annotations

import json
import os

import pytest
import yaml
import zenoh
from processes import wait_until

from drivers.bus_open import only_loopback
from hpfc_base.paths import default_config_dir
from hpfc_hil.service import access
from hpfc_hil.service.lab_certs import issue, make_ca
from hpfc_hil.service.loopback import free_port
from hpfc_hil.service.zenoh_io import NoDaemonError, command, session_config

pytestmark = pytest.mark.skipif(
    not only_loopback()[0],
    reason="listens on 0.0.0.0: only inside a private network namespace with lo alone (`.ci/run` uses one)",
)
START = 90


def _session(endpoint: str, user: str, tls: dict):
    cfg = session_config(connect=[endpoint])
    access.apply_client(cfg, user, tls)
    return zenoh.open(cfg)


def _creds(auth, user: str) -> dict:
    return access.read_credentials(auth / f"{user}.cred")[1]  # type: ignore[return-value]


@pytest.fixture
def lab_daemon(procs, tmp_path):
    auth = tmp_path / "auth"
    made = access.init(auth, ["alice"], ["bob"], lab=True)
    assert {p.name for p in made} >= {
        "ca.pem",
        "ca.key",
        "hpfc-daemon.pem",
        "alice.pem",
        "alice.key",
        "bob.cred",
    }
    assert all(oct(p.stat().st_mode & 0o777) == "0o600" for p in made if p.suffix in (".key", ".cred"))
    port = free_port()
    d = yaml.safe_load((default_config_dir() / "service.yaml").read_text())
    d["auth_dir"] = str(auth)
    d["zenoh_listen"] = [f"tls/0.0.0.0:{port}"]  # off loopback: accepted because mTLS + ACL are on
    svc = tmp_path / "service.yaml"
    svc.write_text(yaml.safe_dump(d))
    (tmp_path / "zenoh.json5").write_text((default_config_dir() / "zenoh.json5").read_text())
    dm = procs.hpfc("daemon", "--sim", "--config", str(svc), cwd=tmp_path, env=dict(os.environ))
    endpoint = f"tls/localhost:{port}"
    alice = _session(endpoint, "alice", _creds(auth, "alice"))

    def idle() -> bool:
        try:
            return command(alice, "status", timeout=1.0, user="alice").get("mode") == "idle"
        except NoDaemonError:
            return False

    try:
        wait_until(idle, START, interval=0.5, what="the lab daemon to answer alice over mTLS")
        yield dm, auth, endpoint, alice
    finally:
        alice.close()


def test_operator_observer_and_a_certificate_of_another_ca(lab_daemon, tmp_path):
    dm, auth, endpoint, alice = lab_daemon
    assert "roles (lab: mTLS, certificate names): operators alice, observers bob" in dm.stderr_text
    assert command(alice, "position", timeout=5, user="alice")["ok"] is True
    assert dm.wait_for_line("position from alice (operator) on hpfc/cmd/position/alice: accepted", 10)
    bob = _session(endpoint, "bob", _creds(auth, "bob"))
    try:
        assert command(bob, "status", timeout=5, user="bob")["ok"] is True
        with pytest.raises(NoDaemonError, match="user 'bob' is not authorised"):
            command(bob, "stop", timeout=1.0, user="bob")
    finally:
        bob.close()
    # a client certificate named alice, but from another CA: no connection, no answer
    other = tmp_path / "other"
    make_ca(other, "another CA")
    cert, key = issue(other, "alice", server=False)
    forged = _session(endpoint, "alice", {"ca": str(auth / "ca.pem"), "cert": str(cert), "key": str(key)})
    try:
        with pytest.raises(NoDaemonError):
            command(forged, "stop", timeout=1.0, user="alice")
    finally:
        forged.close()
    assert "stop from" not in dm.stderr_text


def test_a_client_refuses_an_impostor_daemon_with_a_certificate_of_another_ca(lab_daemon, tmp_path):
    _dm, auth, _endpoint, _alice = lab_daemon
    other = tmp_path / "impostor"
    make_ca(other, "impostor CA")
    cert, key = issue(other, "hpfc-daemon", server=True)
    port = free_port()
    cfg = session_config(listen=[f"tls/localhost:{port}"])
    tls = {
        "root_ca_certificate": str(other / "ca.pem"),
        "listen_certificate": str(cert),
        "listen_private_key": str(key),
        "enable_mtls": False,
    }
    cfg.insert_json5("transport/link/tls", json.dumps(tls))
    impostor = zenoh.open(cfg)
    answered: list[str] = []

    def answer(q) -> None:
        answered.append(str(q.key_expr))
        q.reply(q.key_expr, json.dumps({"ok": True, "cycle": 0}))

    qs = impostor.declare_queryable("hpfc/cmd/**", answer)
    client = _session(f"tls/localhost:{port}", "alice", _creds(auth, "alice"))
    try:
        with pytest.raises(NoDaemonError):
            command(client, "position", timeout=1.5, user="alice")
        assert answered == []  # the client never talked to it
    finally:
        client.close()
        qs.undeclare()
        impostor.close()
