"""A stop outranks every request in flight and latches until ``resume`` (issue 23; the
restart rule of stop functions, IEC 60204-1 §9.2.5.3).

Three levels, each the code production runs:

* the supervisor: after a stop every motion request is refused until ``resume``, which
  moves nothing;
* the mailbox between the service process and the loop (real shared-memory segments):
  a request that arrived before a stop is cancelled at the loop whenever it reaches the
  ring, even after the stop word;
* real ``hpfc daemon --sim`` processes over real Zenoh sessions on the daemon's Unix
  socket: requests sent before a stop to a stalled loop, and a flood from several clients
  beside two busy processes, are never applied after it; the mode stays ``stopped``
  until ``resume``.

Every process is killed with its group at the end (the ``procs`` fixture), every wait is
bounded, verdicts are on states, counts and cycle numbers."""

from __future__ import annotations

import json
import os
import signal
import threading
from collections import Counter

import pytest
from processes import wait_until

from hpfc_hil.config import load_controller, load_robot
from hpfc_hil.loop.faults import FaultKind
from hpfc_hil.loop.supervisor import MOTION, CycleInput, Mode, Request, Supervisor, Verdict
from hpfc_hil.paper import q0_reference
from hpfc_hil.service.shm_mailbox import MailboxClient, MailboxServer, create_mailbox

START = 90  #: s a daemon may take to load PyBullet and bring the bus up on a loaded machine
STOPPED = "stopped: send resume first"


@pytest.fixture
def sup() -> Supervisor:
    robot = load_robot()
    return Supervisor(robot, q0_reference(robot, load_controller().ik.elbow))


def _cycle(s: Supervisor, n: int = 1) -> tuple[float, float, float]:
    tau = (0.0, 0.0, 0.0)
    for _ in range(n):
        s.begin_cycle()
        q = s.q0_ref
        tau = s.end_cycle(CycleInput(q, (0.0, 0.0, 0.0), 0.0, (True,) * 4), (1.0, 1.0, 1.0))
    return tau


MOTION_REQUESTS = (
    Request("position"),
    Request("joint", (0.9, -1.2, 0.9)),
    Request("workspace", (0.4, 0.0, 0.0)),
    Request("force_on", (2.0,)),
    Request("force_off"),
    Request("excite", (1, 0.1, 0.2, 1.0, 5.0)),  # hpfc identify's excitation
)


def test_every_motion_kind_is_named_and_refused_after_a_stop_until_resume(sup):
    assert {r.kind for r in MOTION_REQUESTS} == MOTION
    assert sup.submit(Request("position")).ok
    _cycle(sup, 3)
    assert sup.submit(Request("stop")).ok
    for r in MOTION_REQUESTS:  # refused from the moment the stop is accepted, before its boundary
        assert sup.submit(r) == Verdict(False, f"{r.kind}: {STOPPED}"), r
    assert _cycle(sup, 5) == (0.0, 0.0, 0.0) and sup.mode == Mode.STOPPED
    for r in MOTION_REQUESTS:
        assert sup.submit(r) == Verdict(False, f"{r.kind}: {STOPPED}"), r
    assert sup.queued == 0 and sup.stop_latched


def test_resume_moves_nothing_and_a_new_position_moves_again(sup):
    assert sup.submit(Request("position")).ok
    _cycle(sup)
    assert sup.submit(Request("stop")).ok
    assert sup.submit(Request("resume")) == Verdict(
        False, "resume: a stop is being applied at this cycle boundary; try again"
    )
    _cycle(sup)
    assert sup.submit(Request("resume")).ok
    assert _cycle(sup, 3) == (0.0, 0.0, 0.0)
    assert sup.mode == Mode.IDLE and not sup.stop_latched
    assert sup.submit(Request("position")).ok
    assert _cycle(sup, 2) == (1.0, 1.0, 1.0) and sup.mode == Mode.POSITION


def test_resume_without_a_stop_is_refused(sup):
    assert sup.submit(Request("resume")) == Verdict(
        False, "resume: no stop to resume from (resume clears a stop)"
    )


def test_a_request_accepted_just_before_a_stop_is_never_applied(sup):
    assert sup.submit(Request("position")).ok  # queued, not yet at a boundary
    assert sup.submit(Request("stop")).ok
    _cycle(sup, 3)
    assert sup.mode == Mode.STOPPED and sup.dropped == 0 and sup.queued == 0


def test_a_stop_in_fault_stays_latched_through_the_fault_reset(sup):
    sup.submit(Request("position"))
    sup.begin_cycle()
    sup.end_cycle(CycleInput(sup.q0_ref, (0.0,) * 3, 99.0, (True,) * 4), (0.0,) * 3)  # a collision
    assert sup.mode == Mode.FAULT
    assert sup.submit(Request("stop")).ok
    _cycle(sup)
    assert sup.mode == Mode.FAULT
    assert sup.submit(Request("resume")).error.startswith("resume: the supervisor is in fault")
    assert sup.submit(Request("fault_reset")).ok
    _cycle(sup)
    assert sup.mode == Mode.IDLE
    assert sup.submit(Request("position")) == Verdict(False, f"position: {STOPPED}")
    assert sup.submit(Request("resume")).ok
    _cycle(sup)
    assert sup.submit(Request("position")).ok


def test_a_lost_command_path_faults_with_the_reaction_and_clears_for_a_reset(sup):
    sup.submit(Request("position"))
    _cycle(sup, 2)
    sup.set_command_path_lost("the service process could not be started 5 times")
    assert _cycle(sup) == (0.0, 0.0, 0.0)
    assert sup.mode == Mode.FAULT and sup.fault_kinds == {FaultKind.COMMAND_PATH}
    assert "the service process could not be started 5 times" in sup.fault_reason  # the reason given
    assert sup.submit(Request("fault_reset")).error.startswith("fault_reset: the cause is still present")
    sup.set_command_path_lost("")
    _cycle(sup)
    assert sup.submit(Request("fault_reset")).ok
    _cycle(sup)
    assert sup.mode == Mode.IDLE


# --- the mailbox: a request that waited in the service while a stop overtook it -----------


@pytest.fixture
def mailbox():
    prefix = f"hpfc-test-latch-{os.getpid()}-{id(object())}"
    server = create_mailbox(prefix)
    client = MailboxClient.attach(server.names)
    try:
        yield server, client
    finally:
        client.close()
        server.close()


def test_a_request_written_after_the_stop_word_but_sent_before_it_is_cancelled(mailbox):
    server: MailboxServer
    server, client = mailbox
    arrived = client.stops_sent  # the command arrives: its stop count is taken (Zenoh's callback)
    client.stop()  # a stop from another client overtakes it in the service's queue
    seq = client.submit("position", (), timeout=5.0, stops=arrived)  # only now into the ring
    later = client.submit("position", (), timeout=5.0)  # one sent after the stop
    assert seq is not None and later is not None
    assert server.stop_requested()
    taken = server.take()
    assert [r.seq for r in taken] == [later] and taken[0].stops == 1
    (v,) = client.collect()
    assert v.seq == seq and not v.ok and v.message == "position: cancelled by a stop sent after it"
    assert server.cancelled == 1


def test_a_request_sent_after_every_stop_reaches_the_loop(mailbox):
    server, client = mailbox
    client.stop()
    assert server.stop_requested()
    seq = client.submit("joint", (0.9, -1.2, 0.9), timeout=5.0)
    (r,) = server.take()
    assert r.seq == seq and r.kind == "joint" and r.values == (0.9, -1.2, 0.9) and r.stops == 1


# --- real daemons over real Zenoh sessions --------------------------------------------------


@pytest.fixture
def daemon(tmp_path, procs):
    """``hpfc daemon --sim`` on its Unix socket in a runtime dir of its own, in idle; and a
    function that opens a client session to it (closed at the end)."""
    import zenoh  # noqa: PLC0415

    from hpfc_hil.service.zenoh_io import session_config  # noqa: PLC0415

    runtime = tmp_path / "run"
    env = {**os.environ, "HPFC_RUNTIME_DIR": str(runtime)}
    # soft: a stop in mid-move leaves the arm (J_n, the soft profile's friction) at rest
    # inside the workspace; on the lighter, freer paper-fit arm it coasts out of it and the
    # supervisor adds a workspace fault to the stop, which is right but not this test's point
    d = procs.hpfc("daemon", "--sim", "--sim-profile", "soft", cwd=tmp_path, env=env)
    endpoint = f"unixsock-stream/{runtime / 'zenoh.sock'}"
    sessions: list = []

    def session():
        s = zenoh.open(session_config(connect=[endpoint]))
        sessions.append(s)
        return s

    try:
        client = session()
        wait_until(lambda: _mode(client) == "idle", START, interval=0.2, what=f"idle\n{d.log(tail=30)}")
        yield d, session
    finally:
        for s in sessions:
            s.close()


def _status(client) -> dict:
    from hpfc_hil.service.zenoh_io import NoDaemonError, command  # noqa: PLC0415

    try:
        return command(client, "status", timeout=2.0)
    except NoDaemonError:
        return {}


def _mode(client) -> str | None:
    return _status(client).get("mode")


def _stays_stopped(client, cycles: int) -> None:
    """The mode is ``stopped`` at every look until the loop has run ``cycles`` more."""
    start = _status(client)["cycles"]

    def done() -> bool:
        st = _status(client)
        assert st.get("mode") == "stopped", st
        return st["cycles"] >= start + cycles

    wait_until(done, 60, interval=0.02, what=f"{cycles} cycles in stopped")


def _resume_then_move(client) -> None:
    from hpfc_hil.service.zenoh_io import command  # noqa: PLC0415

    r = command(client, "position", timeout=10)
    assert r == {"ok": False, "error": f"position: {STOPPED}"}, r
    assert _status(client)["stop_latched"] is True
    assert command(client, "resume", timeout=10)["ok"]
    wait_until(lambda: _mode(client) == "idle", 30, what="idle after resume")
    assert _status(client)["stop_latched"] is False
    assert command(client, "position", timeout=10)["ok"]
    wait_until(lambda: _mode(client) == "position", 30, what="position after resume")


def _in_flight(session, name: str, payload: dict | None, n: int) -> list:
    """``n`` queries sent at once, no reply awaited: their receivers."""
    from hpfc_hil.service.access import command_key  # noqa: PLC0415

    body = json.dumps(payload or {})
    return [session.get(command_key(name, None), payload=body, timeout=20) for _ in range(n)]


def _replies(receivers: list) -> list[dict]:
    out = []
    for rx in receivers:
        got = [json.loads(r.ok.payload.to_string()) for r in rx if r.ok is not None]
        out.append(got[0] if got else {"ok": False, "error": "no reply"})
    return out


CANCELLED = (
    "position: cancelled by a stop sent after it",
    f"position: {STOPPED}",
    "position: expired before the loop could take it; not applied",
)


def test_requests_sent_to_a_stalled_loop_before_a_stop_are_never_applied(daemon):
    """The loop's process is frozen (SIGSTOP, as a VM pause would), three positions are
    sent, then a stop; the loop goes on: none of them is applied, the arm stays stopped."""
    from hpfc_hil.service.zenoh_io import command  # noqa: PLC0415

    _d, session = daemon
    client, stopper = session(), session()
    loop_pid = _status(client)["loop_pid"]
    os.kill(loop_pid, signal.SIGSTOP)
    try:
        pending = _in_flight(client, "position", None, 3)
        wait_until(
            lambda: _status(client).get("cycles") is not None, 10, what="the service answering"
        )  # the worker has them by now, or will after the stop: either way they came first
        stop = command(stopper, "stop", timeout=10)
    finally:
        os.kill(loop_pid, signal.SIGCONT)
    assert stop["ok"], stop
    replies = _replies(pending)
    assert all(not r["ok"] and r["error"] in CANCELLED for r in replies), replies
    _stays_stopped(client, 500)
    _resume_then_move(client)


def _busy(procs, n: int) -> list:
    return [procs.spawn(["sh", "-c", "while :; do :; done"]) for _ in range(n)]


def test_a_flood_from_several_clients_beside_two_busy_processes_never_moves_the_arm_after_a_stop(
    daemon, procs
):
    """Three clients each keep 30 references or positions in flight (never waiting for a reply before
    sending more) while two busy processes load both cores; a stop from a fourth client.
    Every accepted reference was accepted before the cycle the loop stopped in; after
    the stop the mode stays ``stopped`` however many references keep coming."""
    from hpfc_hil.service.telemetry import decode  # noqa: PLC0415
    from hpfc_hil.service.zenoh_io import TELEMETRY_KEY, command  # noqa: PLC0415

    _d, session = daemon
    client = session()
    modes: list[tuple[int, str]] = []
    client.declare_subscriber(TELEMETRY_KEY, lambda s: modes.append(_cycle_mode(decode, s)))
    assert command(client, "position", timeout=10)["ok"]
    wait_until(lambda: _mode(client) == "position", 30, what="position")
    busy = _busy(procs, 2)
    stop_at = threading.Event()
    results: list[dict] = []
    lock = threading.Lock()

    def flood(k: int) -> None:
        s = session()
        rounds = 0
        while rounds < 8:  # 8 bursts of 30 per client; the stop comes after the second round
            q = [0.9, -1.2 - 1e-4 * (k + rounds), 0.9]
            # a reference, or a position: the request that would leave stopped without the latch
            kind = ("ref_joint", {"q": q}) if (k + rounds) % 2 else ("position", None)
            got = _replies(_in_flight(s, *kind, 30))
            with lock:
                results.extend(got)
            rounds += 1
            if rounds == 2:
                stop_at.set()

    threads = [threading.Thread(target=flood, args=(k,), daemon=True) for k in range(3)]
    for t in threads:
        t.start()
    try:
        assert stop_at.wait(120), "the flood did not start"
        stop = command(session(), "stop", timeout=10)
        assert stop["ok"], stop
        for t in threads:
            t.join(300)
        assert not any(t.is_alive() for t in threads)
    finally:
        for b in busy:
            b.kill_group()
    stopped_in = wait_until(
        lambda: next((c for c, m in list(modes) if m == "stopped"), None), 30, what="stopped in telemetry"
    )
    accepted = [r["cycle"] for r in results if r.get("ok")]
    refused = [r["error"] for r in results if not r.get("ok")]
    print(f"\n{Counter(refused)}")
    print(
        f"\n{len(accepted)} accepted (last at cycle {max(accepted, default=None)}), {len(refused)} refused; "
        f"stopped in cycle {stopped_in}"
    )
    assert all(c < stopped_in for c in accepted), (stopped_in, sorted(accepted)[-5:])
    assert set(m for c, m in list(modes) if c >= stopped_in) == {"stopped"}
    assert refused and all(
        e.endswith(("cancelled by a stop sent after it", STOPPED, "try again", "not applied"))
        for e in refused
    ), sorted(set(refused))
    _stays_stopped(client, 500)
    _resume_then_move(client)


def _cycle_mode(decode, sample) -> tuple[int, str]:
    x = decode(bytes(sample.payload.to_bytes()))
    return x.cycle, x.mode


def test_the_cli_resume_verb_clears_a_stop(daemon, tmp_path, procs):
    """``hpfc stop`` then ``hpfc position`` is refused (exit 1) until ``hpfc resume``."""
    env = {**os.environ, "HPFC_RUNTIME_DIR": str(tmp_path / "run")}

    def cli(*args: str) -> tuple[int, dict]:
        p = procs.hpfc(*args, "--json", cwd=tmp_path, env=env)
        rc = p.wait(60)
        out = p.stdout_text
        return rc, json.loads(out) if out.strip() else {"stderr": p.stderr_text}

    assert cli("stop")[0] == 0
    rc, out = cli("position")
    assert rc == 1 and out.get("error") == f"position: {STOPPED}", (rc, out)
    assert cli("resume")[0] == 0
    rc, out = cli("position")
    assert rc == 0 and out["ok"], (rc, out)
