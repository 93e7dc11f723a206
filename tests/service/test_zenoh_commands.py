"""Commands and telemetry over real Zenoh sessions on a Unix socket, the daemon's kind of
channel (multicast scouting off, explicit ``unixsock-stream/`` endpoints in the test's
own directory)."""

from __future__ import annotations

import logging

import pytest
import zenoh
from bus_helpers import buses, supervised_lockstep
from processes import wait_until

from hpfc_hil.loop.supervisor import Mode
from hpfc_hil.service.commands import InProcessTarget
from hpfc_hil.service.telemetry import SAMPLE, PublisherThread, TelemetryQueue, decode
from hpfc_hil.service.zenoh_io import TELEMETRY_KEY, CommandServer, NoDaemonError, command, session_config


def _answers(client) -> bool:
    """Whether the server answers a status query (which changes nothing)."""
    try:
        command(client, "status", timeout=0.5)
    except NoDaemonError:
        return False
    return True


@pytest.fixture
def daemon(robot, ctrl_cfg, tmp_path):
    endpoint = f"unixsock-stream/{tmp_path / 'zenoh.sock'}"
    with buses(2) as (mbus, ebus):
        loop, _, _ = supervised_lockstep(robot, ctrl_cfg, mbus, ebus)
        server_session = zenoh.open(session_config(listen=[endpoint]))
        server = CommandServer(server_session, InProcessTarget(loop)).start()
        client = zenoh.open(session_config(connect=[endpoint]))
        try:
            wait_until(lambda: _answers(client), 30, what=f"the command server to answer on {endpoint}")
            yield loop, server, client
        finally:
            server.close()
            client.close()
            server_session.close()


def test_commands_are_validated_and_applied_at_the_cycle_boundary(daemon):
    loop, _, client = daemon
    assert command(client, "status")["mode"] == "idle"
    r = command(client, "force_on", {"fx": 2.0})
    assert not r["ok"] and "force control starts from a settled position" in r["error"]
    assert command(client, "force_on", {"fx": "two"})["error"] == "fx = 'two'; accepted: a finite number"
    assert command(client, "force_on", {"f": 2})["error"] == "force_on: unknown field 'f'; accepted: fx"
    assert "x = 0.9; accepted: [-0.05, 0.61]" in command(client, "ref", {"x": 0.9, "y": 0, "phi": 0})["error"]
    assert "tref: t_ref[2]" in command(client, "tref", {"t_ref": [1.0, 1.0, 0.001]})["error"]
    assert loop.supervisor.mode == Mode.IDLE  # nothing changed
    assert command(client, "position")["ok"]
    assert loop.supervisor.mode == Mode.IDLE  # not before the boundary
    loop.run(1)
    assert loop.supervisor.mode == Mode.POSITION
    assert command(client, "tref", {"t_ref": [1.2, 0.5, 0.7]})["ok"]
    loop.run(6000)  # the joint move settles to 2 mrad in a few seconds
    assert loop.controller.t_ref == (1.2, 0.5, 0.7)
    r = command(client, "force_on", {"fx": 2.0})
    assert r["ok"], r
    loop.run(1)
    st = command(client, "status")
    assert st["mode"] == "force" and st["cycles"] == 6002


def test_no_daemon_is_an_error_not_a_silent_success(tmp_path):
    client = zenoh.open(session_config(connect=[f"unixsock-stream/{tmp_path / 'nobody-here.sock'}"]))
    try:
        with pytest.raises(NoDaemonError, match="no daemon answered hpfc/cmd/status"):
            command(client, "status", timeout=0.5)
    finally:
        client.close()


def test_telemetry_arrives_complete_and_decodes(daemon):
    loop, server, client = daemon
    got: list[bytes] = []
    sub = client.declare_subscriber(TELEMETRY_KEY, lambda s: got.append(bytes(s.payload.to_bytes())))
    probe = server.session.declare_publisher(TELEMETRY_KEY)  # matched once the subscriber reached it
    try:
        wait_until(lambda: probe.matching_status.matching, 30, what="the subscriber to reach the server")
    finally:
        probe.undeclare()
    loop.telemetry = TelemetryQueue()
    pub = PublisherThread(loop.telemetry, server.publish_telemetry).start()
    command(client, "position")
    loop.run(2000)
    pub.stop()
    wait_until(lambda: len(got) >= 2000, 30, what="2000 telemetry samples")
    sub.undeclare()
    assert loop.telemetry.queued == loop.telemetry.published == 2000 and loop.telemetry.dropped == 0
    assert len(got) == 2000 and all(len(g) == SAMPLE.size for g in got)
    first, last = decode(got[0]), decode(got[-1])
    assert first.cycle == 1 and last.cycle == 2000 and last.mode == "position"
    assert [decode(g).cycle for g in got] == list(range(1, 2001))


def test_bad_commands_are_rejected_with_reasons_and_change_nothing(daemon):
    loop, _, client = daemon
    from hpfc_hil.service.zenoh_io import CMD_PREFIX  # noqa: PLC0415

    def raw(name: str, body: str) -> dict:
        import json  # noqa: PLC0415

        reply = next(iter(client.get(f"{CMD_PREFIX}/{name}", payload=body, timeout=2.0)))
        return json.loads(reply.ok.payload.to_string())

    before = (loop.supervisor.mode, loop.supervisor.refs)
    cases = [
        ("force_on", '{"fx": NaN}', "fx = nan; accepted: a finite number"),
        ("force_on", '{"fx": Infinity}', "fx = inf; accepted: a finite number"),
        ("force_on", '{"fx": 500}', "accepted: one value in (0, 20] N"),
        ("force_on", '{"fx": 2.0}', "force control starts from a settled position"),  # from idle
        ("ref", '{"x": 0.55, "y": 0.3, "phi": 1.0}', "accepted: a wrist distance in"),  # unreachable
        ("dance", "{}", "unknown command 'dance'; accepted: status, position"),
        ("ref", '{"x": 0.3,', "ref: the payload is not JSON"),
        ("ref_joint", "[1, 2, 3]", "the payload is list; accepted: a JSON object"),
    ]
    for name, body, msg in cases:
        r = raw(name, body)
        assert r["ok"] is False and msg in r["error"], (name, body, r)
    loop.run(3)
    assert (loop.supervisor.mode, loop.supervisor.refs) == before


def test_every_command_but_status_is_audited_with_its_verdict(daemon, caplog):
    loop, _, client = daemon
    with caplog.at_level(logging.INFO, logger="hpfc.audit"):
        command(client, "status")
        command(client, "force_on", {"fx": 2.0})  # refused: not settled
        command(client, "position")
        loop.run(1)
        command(client, "stop")
    lines = [r.getMessage() for r in caplog.records if r.name == "hpfc.audit"]
    assert len(lines) == 3, lines  # status is not audited
    assert lines[0].startswith("force_on from ") and "on hpfc/cmd/force_on: refused: force_on:" in lines[0]
    assert lines[1].startswith("position from ") and lines[1].endswith("accepted (cycle 0)")
    assert lines[2].startswith("stop from ") and lines[2].endswith("accepted (cycle 1)")
