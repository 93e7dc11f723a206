"""Roles on the command channel (hpfc_hil/service/access.py), enforced by the daemon's
Zenoh session: usrpwd authentication and an access control list. A real daemon
(``hpfc daemon --sim``), real Zenoh client sessions and the real CLI over its Unix
socket; verdicts on replies, silences (a denied query gets no reply), states, log lines
and file modes."""

from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
import zenoh
from processes import wait_until

from hpfc_base.paths import default_config_dir
from hpfc_hil.service import access
from hpfc_hil.service.endpoints import local_endpoint
from hpfc_hil.service.zenoh_io import TELEMETRY_KEY, NoDaemonError, command, session_config

START = 90


def test_auth_init_writes_private_files_and_refuses_bad_names(tmp_path):
    made = access.init(tmp_path / "auth", ["alice"], ["bob"])
    assert [p.name for p in made] == ["users.txt", "roles.json", "alice.cred", "bob.cred"]
    assert stat.S_IMODE((tmp_path / "auth").stat().st_mode) == 0o700
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in made)
    user, pw = access.read_credentials(tmp_path / "auth" / "alice.cred")
    assert user == "alice" and f"alice:{pw}\n" in (tmp_path / "auth" / "users.txt").read_text()
    assert access.load_roles(tmp_path / "auth") == access.Roles(("alice",), ("bob",))
    with pytest.raises(access.AccessError, match="'eve' is both operator and observer"):
        access.init(tmp_path / "x", ["eve"], ["eve"])
    with pytest.raises(access.AccessError, match="user name 'Eve!'; accepted: a-z first"):
        access.init(tmp_path / "x", ["Eve!"], [])
    (tmp_path / "auth" / "bob.cred").chmod(0o644)
    with pytest.raises(access.AccessError, match="readable by others \\(mode 644\\); accepted: 0600"):
        access.read_credentials(tmp_path / "auth" / "bob.cred")


def _client(creds: Path | None, password: str | None = None):
    cfg = session_config(connect=[local_endpoint()])
    user = None
    if creds is not None:
        user, pw = access.read_credentials(creds)
        access.apply_client(cfg, user, password or pw)
    return zenoh.open(cfg), user


@pytest.fixture
def daemon_with_roles(procs, tmp_path, monkeypatch):
    auth = tmp_path / "auth"
    access.init(auth, ["alice"], ["bob"])
    d = yaml.safe_load((default_config_dir() / "service.yaml").read_text())
    d["auth_dir"] = str(auth)
    svc = tmp_path / "service.yaml"
    svc.write_text(yaml.safe_dump(d))
    (tmp_path / "zenoh.json5").write_text((default_config_dir() / "zenoh.json5").read_text())
    monkeypatch.setenv("HPFC_RUNTIME_DIR", str(tmp_path / "rt"))
    dm = procs.hpfc("daemon", "--sim", "--config", str(svc), cwd=tmp_path, env=dict(os.environ))
    alice, _ = _client(auth / "alice.cred")
    try:
        wait_until(
            lambda: _answer(alice, "status", "alice").get("mode") == "idle",
            START,
            interval=0.5,
            what=f"the daemon to answer alice\n{dm.log(tail=20)}",
        )
        yield dm, auth, alice
    finally:
        alice.close()


def _answer(session, name: str, user: str | None, payload: dict | None = None) -> dict:
    try:
        return command(session, name, payload, timeout=1.0, user=user)
    except NoDaemonError:
        return {}


def test_operators_command_observers_read_and_nobody_else_gets_an_answer(daemon_with_roles):
    dm, auth, alice = daemon_with_roles
    # the operator: every command
    r = command(alice, "position", timeout=5, user="alice")
    assert r["ok"] is True
    assert dm.wait_for_line("position from alice (operator) on hpfc/cmd/position/alice: accepted (cycle", 10)
    # the observer: status and telemetry, nothing that moves the arm
    bob, _ = _client(auth / "bob.cred")
    try:
        assert command(bob, "status", timeout=5, user="bob")["mode"] in ("position", "hold")
        for name, payload in (("stop", None), ("force_on", {"fx": 2.0}), ("tref", {"t_ref": [1, 1, 1]})):
            with pytest.raises(NoDaemonError, match="user 'bob' is not authorised"):
                command(bob, name, payload, timeout=1.0, user="bob")
        # nor in the operator's name: the ACL lets bob use only keys ending in /bob
        with pytest.raises(NoDaemonError):
            command(bob, "stop", timeout=1.0, user="alice")
        got: list[bytes] = []
        sub = bob.declare_subscriber(TELEMETRY_KEY, lambda s: got.append(bytes(s.payload.to_bytes())))
        wait_until(lambda: len(got) >= 20, 30, what="telemetry for the observer")
        sub.undeclare()
    finally:
        bob.close()
    # without credentials, or with a wrong password: silence, and nothing changed
    for creds, pw in ((None, None), (auth / "alice.cred", "wrong")):
        s, user = _client(creds, pw)
        try:
            with pytest.raises(NoDaemonError, match="is not authorised"):
                command(s, "stop", timeout=1.0, user=user)
        finally:
            s.close()
    assert command(alice, "status", timeout=5, user="alice")["mode"] in ("position", "hold")
    assert "stop from" not in dm.stderr_text  # no stop ever reached the daemon


def test_the_cli_uses_its_credentials_and_says_what_silence_may_mean(daemon_with_roles):
    _dm, auth, _alice = daemon_with_roles

    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "hpfc_hil.cli", *args, "--json", "--timeout", "2"],
            capture_output=True,
            text=True,
            check=False,
            timeout=60,
        )

    r = cli("status", "--credentials", str(auth / "bob.cred"))
    assert r.returncode == 0 and json.loads(r.stdout.splitlines()[-1])["mode"] == "idle", r.stderr
    r = cli("position", "--credentials", str(auth / "bob.cred"))
    assert r.returncode == 4
    silence = "no daemon answered hpfc/cmd/position/bob within 2 s: no daemon there, or user 'bob'"
    assert f"{silence} is not authorised" in r.stderr
    r = cli("status")
    assert r.returncode == 4 and "this client (no credentials) is not authorised" in r.stderr
    assert "Traceback" not in r.stderr


def test_the_dashboard_of_an_observer_receives_telemetry_with_its_credentials(
    daemon_with_roles, procs, tmp_path
):
    """An observer's dashboard gets the stream; without credentials it gets no answer
    from the daemon and says so (exit 4)."""
    _dm, auth, _alice = daemon_with_roles
    rrd = tmp_path / "bob.rrd"
    dash = procs.hpfc(
        "dashboard", "--credentials", str(auth / "bob.cred"), "--save", str(rrd), "--seconds", "3"
    )
    assert dash.wait(120) == 0, dash.log(tail=20)
    m = re.search(r"dashboard: (\d+) samples received", dash.stderr_text)
    assert m is not None and int(m[1]) > 100, dash.log(tail=20)
    assert rrd.stat().st_size > 0
    anon = procs.hpfc("dashboard", "--save", str(tmp_path / "anon.rrd"), "--seconds", "3")
    assert anon.wait(120) == 4, anon.log(tail=20)
    assert "hpfc dashboard: no daemon answered on unixsock-stream/" in anon.stderr_text
    assert "or this client is not authorised (--credentials" in anon.stderr_text
