"""The two processes' hand-off, both ends in this process: the loop's end
(:class:`~hpfc_hil.service.loop_channels.LoopChannels`, called at the cycle boundary of a
supervised lockstep loop against the emulated arm) and the service's end
(:class:`~hpfc_hil.service.service_process.MailboxTarget`) over the same POSIX
shared-memory segments the daemon's two processes use. Verdicts on supervisor states,
cycle counts, verdict texts and samples."""

from __future__ import annotations

import json
import os
import threading
import time

import pytest
from bus_helpers import buses, supervised_lockstep

from hpfc_hil.loop.supervisor import Mode
from hpfc_hil.service import commands
from hpfc_hil.service.loop_channels import LoopChannels
from hpfc_hil.service.service_process import MailboxTarget
from hpfc_hil.service.shm_mailbox import MailboxClient
from hpfc_hil.service.shm_ring import ShmRing
from hpfc_hil.service.status_block import StatusReader
from hpfc_hil.service.telemetry import decode


@pytest.fixture
def wired(robot, ctrl_cfg, tmp_path):
    """(loop, channels, target): the loop's boundary and telemetry wired to the channels,
    the service's end attached."""
    with buses(2) as (mbus, ebus):
        loop, _sup, _emu = supervised_lockstep(robot, ctrl_cfg, mbus, ebus, fault_dir=tmp_path)
        channels = LoopChannels(f"hpfc-test-{os.getpid()}-{id(loop)}", loop.controller)
        loop.boundary = channels.boundary
        loop.telemetry = channels.telemetry
        names = channels.names
        target = MailboxTarget(
            MailboxClient.attach(names.mailbox),
            StatusReader(names.status),
            ShmRing.attach(names.telemetry, start="newest"),
            loop.controller.name,
            True,
        )
        try:
            yield loop, channels, target
        finally:
            for seg in (target.mailbox, target.reader, target.telemetry):
                seg.close()
            channels.close()
            loop.close()


def _step(loop, channels, n: int = 1) -> None:
    for _ in range(n):
        loop.step()
        channels.after_cycle(loop)


def _ask(loop, channels, target, name: str, payload: str = "", cycles: int = 100) -> dict:
    """``name`` through the service's end on a thread while the loop runs its cycles, as
    the two processes do; the reply."""
    out: list[dict] = []
    t = threading.Thread(target=lambda: out.append(target.handle(name, payload)))
    t.start()
    for _ in range(cycles):
        _step(loop, channels)
        if out:
            break
    t.join(timeout=10)
    assert out, f"no reply to {name} within {cycles} cycles"
    return out[0]


def test_a_request_is_answered_with_the_cycle_it_was_accepted_at_and_applied_then(wired):
    loop, channels, target = wired
    _step(loop, channels, 5)
    r = _ask(loop, channels, target, "position")
    assert r["ok"] is True
    # accepted at the boundary of cycle r["cycle"] + 1, applied by that very cycle
    assert r["cycle"] >= 5 and loop.supervisor.mode == Mode.POSITION
    st = target.status()
    assert st["mode"] == "position" and st["cycles"] == loop.stats.cycles


def test_refusals_name_what_was_wrong_and_change_nothing(wired):
    loop, channels, target = wired
    _step(loop, channels)
    r = _ask(loop, channels, target, "force_on", '{"fx": 2.0}')
    assert r == {"ok": False, "error": r["error"]} and "settled position" in r["error"]
    assert target.handle("ref", '{"x": 0.9, "y": 0, "phi": 0}')["ok"] is False  # the service's check
    assert loop.supervisor.mode == Mode.IDLE and loop.supervisor.queued == 0


def test_a_stop_overtakes_the_requests_queued_before_it_and_they_are_cancelled(wired):
    loop, channels, target = wired
    _step(loop, channels)
    client = target.mailbox
    queued = [client.submit("position"), client.submit("joint", (0.1, 0.2, 0.3))]
    assert target.handle("stop", "")["ok"] is True  # never waits for a verdict
    after = client.submit("force_off")  # sent after the stop: served as usual
    _step(loop, channels)
    assert loop.supervisor.mode == Mode.STOPPED
    verdicts = {v.seq: v for v in client.collect()}
    for seq in queued:
        assert not verdicts[seq].ok and "cancelled by a stop sent after it" in verdicts[seq].message
    assert after in verdicts and channels.mailbox.cancelled == 2
    assert loop.supervisor.queued == 0


def test_tref_is_designed_off_the_loop_and_swapped_in_at_a_boundary(wired):
    loop, channels, target = wired
    _step(loop, channels)
    r = _ask(loop, channels, target, "tref", '{"t_ref": [1.2, 0.5, 0.7]}', cycles=10_000)
    assert r == {"ok": True}
    assert loop.controller.t_ref == (1.2, 0.5, 0.7)


def test_the_loop_checks_again_what_the_service_sends(wired):
    """A service process that skipped its checks (or was replaced by something else)
    still cannot hand the supervisor a malformed request or the PFC an illegal T_ref."""
    loop, channels, target = wired
    _step(loop, channels)
    client = target.mailbox
    bad_count = client.submit("joint", (0.1,))
    bad_tref = client.submit("tref", (100.0, 0.5, 0.5))
    t_before = loop.controller.t_ref
    verdicts: dict = {}
    for _ in range(2000):
        _step(loop, channels)
        verdicts.update({v.seq: v for v in client.collect()})
        if len(verdicts) == 2:
            break
    assert verdicts[bad_count].message == f"request {bad_count}: joint with 1 values"
    assert "tref: t_ref[0] = 100 s; accepted:" in verdicts[bad_tref].message
    assert not verdicts[bad_count].ok and not verdicts[bad_tref].ok
    assert loop.controller.t_ref == t_before and loop.supervisor.mode == Mode.IDLE


def test_status_through_shared_memory_is_the_in_process_status(wired):
    loop, channels, target = wired
    _step(loop, channels, 20)
    ring, loop.telemetry = loop.telemetry, None  # the in-process status of the same loop
    here = commands.status(loop)
    loop.telemetry = ring
    there = target.status()
    for key in set(here) - {"telemetry"}:
        assert there[key] == here[key], key
    assert there["telemetry"]["queued"] == 20 and there["loop_pid"] == os.getpid()


def test_the_fault_kinds_through_shared_memory_are_the_supervisors(wired):
    loop, channels, target = wired
    _step(loop, channels, 5)
    loop.supervisor.set_command_path_lost("the service process could not be started again")
    _step(loop, channels)
    st = target.status()
    assert st["mode"] == "fault" and st["fault_kinds"] == ["command_path"]
    assert commands.fault_kinds(loop.supervisor) == st["fault_kinds"]
    assert st["fault"] == loop.supervisor.fault_reason  # the sentence too, for people


def test_a_status_write_under_way_gives_the_last_status_with_its_true_age_not_starting(wired):
    """The loop's process preempted in the middle of a status write (the sequence left
    odd, as on a loaded machine): the service answers with the last status it read whole,
    aged as it is, never ``starting`` as if the loop had not begun."""
    loop, channels, target = wired
    _step(loop, channels, 20)
    before = target.status()
    assert before["mode"] == "idle" and before["cycles"] == 20
    channels.status.block._seq[0] += 1  # a write begun and not finished
    try:
        during = target.status()
    finally:
        channels.status.block._seq[0] += 1
    assert during["mode"] == "idle" and during["cycles"] == 20, during
    assert target.reader.fallbacks == 1
    assert during["status_age_s"] >= before["status_age_s"]
    _step(loop, channels)
    after = target.status()
    assert after["cycles"] == 21 and target.reader.fallbacks == 1


def test_every_cycle_s_sample_reaches_the_service_in_order(wired):
    loop, channels, target = wired
    _step(loop, channels, 300)
    samples = [decode(r) for r in target.telemetry.drain()]
    assert [s.cycle for s in samples] == list(range(1, 301))
    assert target.telemetry.dropped == 0


def test_a_stop_does_not_wait_for_a_request_that_waits_for_its_verdict(wired):
    """The service's request lock and its stop are separate: with the loop not running a
    cycle (stalled), a ``position`` waits for its verdict on one thread while a ``stop``
    on another returns at once; the next boundary cancels the position."""
    loop, channels, target = wired
    _step(loop, channels)
    out: list[dict] = []
    t = threading.Thread(target=lambda: out.append(target.handle("position", "")))
    t.start()
    deadline = time.monotonic() + 10
    while target.mailbox.requests.written == 0 and time.monotonic() < deadline:
        time.sleep(0.001)  # the position is in the ring, its thread waiting
    r = target.handle("stop", "")
    assert r["ok"] is True and r["confirmed"] is False and "not reported it" in r["note"]
    assert not out  # the position is still waiting: the stop did not queue behind it
    _step(loop, channels)
    t.join(timeout=10)
    assert out[0] == {"ok": False, "error": "position: cancelled by a stop sent after it"}
    assert loop.supervisor.mode == Mode.STOPPED
    assert target.status()["stops_seen"] == 1


def test_a_tref_designed_while_a_stop_came_is_not_swapped_in(wired):
    loop, channels, target = wired
    _step(loop, channels)
    client = target.mailbox
    seq = client.submit("tref", (1.2, 0.5, 0.7))
    _step(loop, channels)  # taken: the designer works on it
    client.stop()
    deadline = time.monotonic() + 10
    while channels._designer.done is None and time.monotonic() < deadline:
        time.sleep(0.001)
    t_before = loop.controller.t_ref
    _step(loop, channels)
    (v,) = [v for v in client.collect() if v.seq == seq]
    assert not v.ok and v.message == "tref: cancelled by a stop sent while it was designed"
    assert loop.controller.t_ref == t_before and loop.supervisor.mode == Mode.STOPPED


def test_status_text_fields_stay_valid_json_within_their_room():
    from hpfc_hil.service.status_block import TEXT_BYTES, _encode_text  # noqa: PLC0415

    files = [f"runs/faults/fault-20261217T000000.{i:06d}Z-cycle{i}.npz" for i in range(200)]
    kinds = ["collision", "tpdo_missing"]
    raw = _encode_text("x" * 5000, ["cause " * 100] * 20, "zero torque", files, kinds)
    assert len(raw) <= TEXT_BYTES
    d = json.loads(raw)
    assert d["reaction"] == "zero torque" and d["fault"].startswith("xxx")
    assert d["fault_kinds"] == kinds  # never shortened: what clients decide on
    small = json.loads(_encode_text("reason", ["a"], "quick stop", files[:3]))
    assert small == {
        "fault": "reason",
        "causes": ["a"],
        "fault_kinds": [],
        "reaction": "quick stop",
        "fault_files": files[:3],
    }


def test_over_zenoh_a_stop_is_answered_while_an_earlier_request_of_the_same_client_waits(wired, tmp_path):
    """Zenoh runs one connection's query callbacks one at a time; the command server
    answers ``stop`` in the callback and hands waiting requests to its worker, so the
    stop's reply does not queue behind a request that waits for its verdict."""
    import zenoh  # noqa: PLC0415

    from hpfc_hil.service.zenoh_io import CommandServer, command, session_config  # noqa: PLC0415

    loop, channels, target = wired
    _step(loop, channels)
    endpoint = f"unixsock-stream/{tmp_path / 'zenoh.sock'}"  # the daemon's kind of channel
    server_session = zenoh.open(session_config(listen=[endpoint]))
    server = CommandServer(server_session, target).start()
    client = zenoh.open(session_config(connect=[endpoint]))
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # the session is up once status answers
            try:
                command(client, "status", timeout=0.5)
                break
            except Exception:
                time.sleep(0.1)
        out: list[dict] = []
        t = threading.Thread(target=lambda: out.append(command(client, "position", timeout=10)))
        t.start()
        while target.mailbox.requests.written == 0 and time.monotonic() < deadline:
            time.sleep(0.001)
        r = command(client, "stop", timeout=10)  # the same session as the waiting position
        assert r["ok"] is True and not out
        _step(loop, channels)
        t.join(timeout=15)
        assert out == [{"ok": False, "error": "position: cancelled by a stop sent after it"}]
        assert loop.supervisor.mode == Mode.STOPPED
    finally:
        server.close()
        client.close()
        server_session.close()
