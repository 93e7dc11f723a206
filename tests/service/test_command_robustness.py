"""Careless and hostile commands: every payload gets an answer at once, no handler does
work that grows with its input, a stop never waits behind queued requests, and a fault
dump that cannot be written never stops the loop. In-process (the supervised lockstep
loop on a virtual bus); the same handler serves Zenoh queries in the daemon."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from bus_helpers import buses, supervised_lockstep

from hpfc_hil.loop.faults import FaultKind
from hpfc_hil.loop.supervisor import Mode, Request
from hpfc_hil.service import commands
from sim_bus.faults import DriveFault, FaultPlan

#: CPU time of the handling thread, not wall time: the same on a loaded machine
CPU_BUDGET_S = 0.1


@pytest.fixture
def loop(robot, ctrl_cfg):
    with buses(2) as (mbus, ebus):
        lp, _, _ = supervised_lockstep(robot, ctrl_cfg, mbus, ebus)
        yield lp


def _handle(lp, name: str, payload) -> tuple[dict, float]:
    t0 = time.thread_time()
    reply = commands.handle(lp, name, payload)
    return reply, time.thread_time() - t0


HOSTILE = [
    (
        "force_on",
        '{"fx": ' + "9" * 400 + "}",
        "fx = 9999999999999999999999999999999999999999… (400 characters); accepted: a finite number",
    ),
    (
        "force_on",
        '{"fx": ' + "1" * 300 + "}",
        "force_on: fx = 1.11111e+299; accepted: one value in (0, 20] N",
    ),
    ("force_on", "[" * 100_000, "the payload is 100000 bytes; accepted: at most 4096"),
    ("force_on", "[" * 4000 + "]" * 4000, "the payload is 8000 bytes; accepted: at most 4096"),
    ("force_on", '{"fx": ' + "[" * 2000 + "]" * 2000 + "}", "nests too deep"),
    ("force_on", b"\xff\xfe{}", "the payload is not UTF-8 (byte 0)"),
    ("force_on", '{"fx": 1e999}', "fx = inf; accepted: a finite number"),
    ("force_on", '{"fx": NaN}', "fx = nan; accepted: a finite number"),
    ("ref_joint", '{"q": [1, 2]}', "q = [1, 2]; accepted: a list of 3 finite numbers"),
    ("ref_joint", '{"q": "' + "x" * 3000 + '"}', "characters); accepted: a list of 3 finite numbers"),
    ("tref", '{"t_ref": [1e4, 1e4, 1e4]}', "tref: t_ref[0] = 10000 s; accepted: [0.01, 60] s"),
    ("tref", '{"t_ref": [1e6, 1, 1]}', "tref: t_ref[0] = 1e+06 s; accepted: [0.01, 60] s"),
    ("tref", '{"t_ref": [1, 1, 0.0099]}', "tref: t_ref[2] = 0.0099 s; accepted: [0.01, 60] s"),
    ("tref", '{"t_ref": [1, 60.0001, 1]}', "tref: t_ref[1] = 60.0001 s; accepted: [0.01, 60] s"),
    ("dance", "{}", "unknown command 'dance'"),
    ("status", '"just a string"', "accepted: a JSON object"),
]


@pytest.mark.parametrize(
    ("name", "payload", "error"), HOSTILE, ids=[f"{n}-{i}" for i, (n, _, _) in enumerate(HOSTILE)]
)
def test_a_hostile_payload_gets_an_error_reply_at_once_and_changes_nothing(loop, name, payload, error):
    before = (loop.supervisor.mode, loop.supervisor.refs, loop.controller.t_ref, loop.supervisor.queued)
    reply, cpu = _handle(loop, name, payload)
    assert reply["ok"] is False and error in reply["error"], reply
    assert len(reply["error"]) < 300  # the payload is not echoed back
    json.dumps(reply)  # the reply is serialisable as it is
    assert cpu < CPU_BUDGET_S, cpu
    loop.run(2)
    assert (
        loop.supervisor.mode,
        loop.supervisor.refs,
        loop.controller.t_ref,
        loop.supervisor.queued,
    ) == before


def test_tref_on_the_bounds_is_accepted_and_designed_off_the_loop(loop):
    """60 s and 0.01 s (the config's bounds) are accepted; the designs are made by the
    command (closed form), the loop only swaps them in at the boundary."""
    reply, cpu = _handle(loop, "tref", '{"t_ref": [60, 0.01, 60]}')
    assert reply == {"ok": True} and cpu < CPU_BUDGET_S
    assert loop.pending_pfc is not None and loop.controller.t_ref == (1.0, 1.0, 1.0)
    loop.run(1)
    assert loop.controller.t_ref == (60.0, 0.01, 60.0) and loop.pending_pfc is None
    assert loop.controller.pfc[0].design.h == (20_000, 30_000, 60_000)


def test_an_exception_in_a_handler_becomes_an_error_reply(loop, monkeypatch):
    def boom(req):
        raise RuntimeError("the supervisor broke")

    monkeypatch.setattr(loop.supervisor, "submit", boom)
    reply = commands.handle(loop, "position", None)
    assert reply["ok"] is False
    assert (
        reply["error"]
        == "position: internal error (RuntimeError: the supervisor broke); see the daemon's log"
    )


def test_stop_after_10000_accepted_commands_is_applied_at_the_next_boundary(loop):
    """10 000 ref_joint commands through the command handler while the loop runs one
    cycle per 100 of them, then stop: STOPPED at the very next cycle."""
    assert commands.handle(loop, "position", None)["ok"]
    loop.run(1)
    for k in range(10_000):
        q = [0.9, -1.2 - 1e-5 * (k % 100), 0.9]
        assert commands.handle(loop, "ref_joint", json.dumps({"q": q}))["ok"]
        if k % 100 == 99:
            loop.run(1)
    assert loop.supervisor.queued <= 1
    assert commands.handle(loop, "stop", None)["ok"]
    loop.run(1)
    assert loop.supervisor.mode == Mode.STOPPED
    assert loop.ring.last("tau").tolist() == [0.0, 0.0, 0.0]
    loop.run(100)
    assert loop.supervisor.mode == Mode.STOPPED  # nothing queued before the stop comes back


def test_status_reports_the_queue_stalls_and_dropped_requests(loop):
    st = commands.handle(loop, "status", None)
    for key in ("missed", "stalls", "longest_stall_cycles", "requests_queued", "requests_dropped"):
        assert st[key] == 0, key


def test_a_fault_dump_that_cannot_be_written_never_stops_the_loop(robot, ctrl_cfg, tmp_path):
    """The fault directory is a path under a regular file (every write fails, for root
    too): the drive fault still cuts the torque in its cycle and every cycle after, the
    failure is counted, and the loop runs on."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    plan = FaultPlan(drive_faults=(DriveFault(2, at_cycle=300, cause_cycles=10),))
    with buses(2) as (mbus, ebus):
        lp, sup, _ = supervised_lockstep(robot, ctrl_cfg, mbus, ebus, plan=plan, fault_dir=blocker / "faults")
        sup.submit(Request("position"))
        taus = []
        lp.run(600, on_cycle=lambda x: taus.append(x.ring.last("tau").copy()))
        lp.close()
        assert sup.mode == Mode.FAULT and FaultKind.DRIVE_FAULT in sup.fault_kinds
        assert lp.stats.cycles == 600  # none lost to the failed write
        first = next(i for i, t in enumerate(taus) if i > 10 and not np.any(t))
        assert all(not np.any(t) for t in taus[first:])
        assert lp.dumps.failed == 1 and lp.fault_files == []
        assert commands.handle(lp, "status", None)["fault_dumps_failed"] == 1


def test_fault_dumps_are_unique_across_restarts_and_capped(tmp_path):
    """Two writers (two daemon runs) on one directory, three faults each at the same
    cycle numbers: six distinct files, of which the newest ``keep`` = 4 remain."""
    from hpfc_hil.service.fault_dumps import FaultDumpWriter, Snapshot, now_utc  # noqa: PLC0415

    arrays = {"cycle": np.arange(5), "mode": np.array(["idle"] * 5)}
    names = []
    for _run in range(2):
        w = FaultDumpWriter(tmp_path, keep=4)
        for cycle in (100, 200, 300):
            snap = Snapshot(cycle, "test", arrays, now_utc())
            names.append(w.path_for(snap).name)
            w.submit(snap)
        w.close()
    assert len(set(names)) == 6
    left = sorted(p.name for p in Path(tmp_path).glob("fault-*.npz"))
    assert left == sorted(names)[-4:]
    d = np.load(tmp_path / left[-1])
    assert str(d["reason"]) == "test" and d["cycle"].tolist() == [0, 1, 2, 3, 4]
