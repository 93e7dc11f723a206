"""The fault campaign (tools/fault_campaign.py), every row of the fault table with short
runs: `hpfc sim` and `hpfc daemon` as processes on the netns udp_multicast bus, started
through the ``procs`` fixture (killed at teardown), the fault injected, then detection,
zero torque, the daemon still up, the drives disabled at the end, the fault reset and the
telemetry stream checked. Runs where the suite runs in a private network namespace (CI);
skips elsewhere, saying why.

The daemon runs at SCHED_FIFO 80 as config/hpfc.service runs it (the emulator at 70),
with ``--missing-cycles 50`` as in tests/end_to_end/test_end_to_end.py and ``--missed-limit 50``: on
a loaded 2-core VM the emulator's frames come more than the shipped 3 cycles late now and
then, and the hypervisor freezes the whole VM for a second or so every ten (steal time),
and these tests are about the fault table, not those two limits (the tool's own run uses
the shipped values). 50 is still far below the stall case's 200 ms. The tool makes an injection again
when such a freeze faulted the daemon before the fault under test (see its docstring)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest

from drivers.bus_open import only_loopback
from hpfc_hil.loop.faults import FaultKind

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
import fault_campaign as fc  # tools/fault_campaign.py

needs_netns = pytest.mark.skipif(
    not only_loopback()[0],
    reason="needs a private network namespace with lo alone; `.ci/run` runs the suite inside `unshare -n`",
)

MISSING_CYCLES = 50
MISSED_LIMIT = 50
SECONDS_AFTER = 1.0  #: cycles watched after the injection: 1000, longer than every cause below
#: shorter runs than the tool's: earlier injections (after the joint move has settled),
#: shorter causes
SHORT: dict[str, dict] = {
    "tpdo_lost": {"inject_at": 4000, "length": 100},
    "drive_fault": {"inject_at": 4000, "length": 50},
    "load_cell_frozen": {"inject_at": 4000, "length": 300},
    "collision": {"inject_at": 0},
    "stall": {"inject_at": 0},  # as soon as the position has settled
    "sim_killed": {"inject_at": 0},
}
CASES = {c.name: dataclasses.replace(c, **SHORT[c.name]) for c in fc.CASES}


def test_every_case_of_the_tool_is_covered_here():
    assert set(SHORT) == {c.name for c in fc.CASES}


def test_every_case_expects_a_fault_kind():
    assert all(isinstance(c.expect, FaultKind) for c in fc.CASES)
    assert {c.name: c.expect for c in fc.CASES} == {
        "tpdo_lost": FaultKind.TPDO_MISSING,
        "drive_fault": FaultKind.DRIVE_FAULT,
        "load_cell_frozen": FaultKind.CELL_STALE,
        "collision": FaultKind.COLLISION,
        "stall": FaultKind.OVERRUNS,
        "sim_killed": FaultKind.TPDO_MISSING,
    }


def _status(kinds: list[str], fault: str = "reworded: nothing reads this sentence") -> dict:
    return {"mode": "fault", "fault": fault, "causes": [fault], "fault_kinds": kinds}


@pytest.mark.parametrize(
    ("case", "kinds", "expected", "stall_first"),
    [
        ("tpdo_lost", ["tpdo_missing"], True, False),
        ("tpdo_lost", ["drive_fault", "tpdo_missing"], True, False),
        ("tpdo_lost", ["overruns"], False, True),  # the VM froze first: made again afresh
        ("tpdo_lost", ["overruns", "tpdo_missing"], True, False),  # the fault under test is there too
        ("collision", ["cell_tension"], False, False),  # another fault: noted, not made again
        ("stall", ["overruns"], True, False),  # the stall is the fault under test
        ("stall", ["tpdo_missing"], False, False),
        ("load_cell_frozen", ["cell_stale"], True, False),
        ("load_cell_frozen", [], False, False),
    ],
)
def test_the_fault_is_judged_by_its_kinds_not_its_sentence(case, kinds, expected, stall_first):
    c = CASES[case]
    for fault in ("", "deadlines missed in one stall", "drive 2 TPDO missing 3 cycles"):
        got = fc.status_fault_kinds(_status(kinds, fault))
        assert got == frozenset(kinds) and all(isinstance(k, FaultKind) for k in got)
        assert (c.expect in got) is expected
        assert fc.stall_came_first(c, got) is stall_first


def test_a_status_with_a_kind_this_tool_does_not_know_is_an_error_not_a_guess():
    with pytest.raises(ValueError, match="fault kind 'gremlins'; accepted: tpdo_missing, "):
        fc.status_fault_kinds(_status(["gremlins"]))
    assert fc.status_fault_kinds({"mode": "idle"}) == frozenset()  # no fault: no kinds


def _run(name: str, procs, tmp_path) -> fc.Result:
    r = fc.run_case(
        CASES[name],
        seconds_after=SECONDS_AFTER,
        missing_cycles=MISSING_CYCLES,
        missed_limit=MISSED_LIMIT,
        spawn_=procs.spawn,
        workdir=tmp_path,
    )
    print(fc.table([r]), r, sep="\n")  # shown with a failing test's report
    assert r.error == "", r
    assert r.start_state_ok, r  # injected from the starting state (position or force mode)
    assert r.daemon_alive, r
    # SIGTERM to the daemon disabled the drives: the emulator's states at its exit
    assert r.daemon_exit == 0 and r.sim_exit == 0, r
    assert r.drive_states == ["switch on disabled"] * 3, r
    # every cycle's sample reached the subscriber; none dropped in the daemon
    assert r.samples > 1000 and r.lost_at_subscriber == 0 and r.daemon_dropped == 0, r
    return r


def _detected_and_recovered(r: fc.Result) -> None:
    assert r.fault_cycle is not None, r
    assert r.expected_cause and CASES[r.case].expect in r.fault_kinds, r
    assert r.zero_torque_after is not None and r.zero_torque_after - r.detected_after <= 1, r
    assert r.recovered, r
    assert r.position_after_reset, r


@needs_netns
def test_a_drives_tpdos_lost(procs, tmp_path):
    r = _run("tpdo_lost", procs, tmp_path)
    _detected_and_recovered(r)
    assert FaultKind.TPDO_MISSING in r.fault_kinds, r
    assert "drive 2" in r.fault_text and "drive 1" not in r.fault_text, r  # the reason names the node
    # missing in cycles inj .. inj + N - 1; a frame of the cycle before arriving late
    # counts as this cycle's, hence the margin
    assert MISSING_CYCLES - 1 <= r.detected_after <= MISSING_CYCLES + 10, r


@needs_netns
def test_a_drive_fault(procs, tmp_path):
    r = _run("drive_fault", procs, tmp_path)
    _detected_and_recovered(r)
    assert FaultKind.DRIVE_FAULT in r.fault_kinds and "drive 3" in r.fault_text, r
    assert r.detected_after <= 3, r  # the EMCY of SYNC inj, read in that cycle or the next


@needs_netns
def test_a_frozen_load_cell(procs, tmp_path):
    r = _run("load_cell_frozen", procs, tmp_path)
    _detected_and_recovered(r)
    assert FaultKind.CELL_STALE in r.fault_kinds, r
    assert r.detected_after <= 3, r  # the status bit of the first frozen sample, read that cycle or the next


@needs_netns
def test_a_collision(procs, tmp_path):
    r = _run("collision", procs, tmp_path)
    _detected_and_recovered(r)
    # in the cycle the raw force (the daemon's fault dump) first went above the threshold
    assert r.threshold_cycle is not None and r.fault_cycle - r.threshold_cycle <= 1, r


@needs_netns
def test_a_stall_of_the_daemon(procs, tmp_path):
    r = _run("stall", procs, tmp_path)
    _detected_and_recovered(r)
    assert FaultKind.OVERRUNS in r.fault_kinds, r
    assert r.stall_cycles is not None and r.stall_cycles >= 150, r  # SIGSTOP 200 ms: the longest stall


@needs_netns
def test_the_emulator_killed_and_restarted(procs, tmp_path):
    r = _run("sim_killed", procs, tmp_path)
    _detected_and_recovered(r)
    # while it was gone: refused, the bring-up without SDO answers failing
    assert "the cause is still present" in r.reset_refused_while_gone, r
    assert "no SDO response" in r.reset_refused_while_gone, r
