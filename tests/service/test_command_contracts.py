"""Contract tests of the operator commands (:mod:`hpfc_hil.service.commands`), written to kill the
mutants listed in docs/mutation.md: a refused command names the field and says what is
accepted, an accepted one reaches the supervisor as exactly the request it describes,
and ``status`` carries every key the dashboard and the operators read.

The handler is driven in-process: a loop stand-in with a real :class:`Supervisor` and a
real controller (the handler only reads ``supervisor``, ``controller``, ``stats``,
``fault_files`` and the optional ``dumps``, ``telemetry``, ``fault_reset_slot``,
``last_reading``), and once the supervised lockstep loop on a virtual bus."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from types import SimpleNamespace

import pytest
from bus_helpers import buses, supervised_lockstep

from hpfc_hil.control import make_controller
from hpfc_hil.loop import requests
from hpfc_hil.loop.control_loop import LoopStats
from hpfc_hil.loop.faults import FaultKind
from hpfc_hil.loop.supervisor import CycleInput, Mode, Request, Supervisor, SupervisorLimits
from hpfc_hil.paper import q0_reference
from hpfc_hil.service import commands

#: the command names of the module docstring's table, in its order
COMMANDS = ("status", "position", "ref", "ref_joint", "force_on", "force_off", "tref", "stop", "fault_reset")


@pytest.fixture
def lp(robot, ctrl_cfg):
    """A loop stand-in: the real supervisor (idle at q0_ref) and proposed controller, and
    the loop's counters; ``lp.sent`` records every request handed to the supervisor."""
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    sup = Supervisor(robot, q0, SupervisorLimits(settle_cycles=100))
    sent: list[Request] = []
    submit = sup.submit
    sup.submit = lambda req: sent.append(req) or submit(req)
    return SimpleNamespace(
        q0=q0,
        supervisor=sup,
        controller=make_controller("proposed", robot, ctrl_cfg),
        stats=LoopStats(cycles=1234),
        fault_files=[],
        pending_pfc=None,
        last_reading=None,
        sent=sent,
    )


def _refused(lp, name: str, payload) -> str:
    """The error of a refused command; checks that the reply is exactly {ok, error} and
    that nothing reached the supervisor."""
    reply = commands.handle(lp, name, payload)
    assert set(reply) == {"ok", "error"} and reply["ok"] is False, reply
    assert "internal error" not in reply["error"], reply
    assert lp.sent == [] and lp.supervisor.queued == 0 and lp.pending_pfc is None
    return reply["error"]


def _accepted(lp, name: str, payload) -> Request:
    """The one request an accepted command handed to the supervisor; the reply carries the
    loop's cycle count."""
    reply = commands.handle(lp, name, payload)
    assert reply == {"ok": True, "cycle": 1234}, reply
    assert len(lp.sent) == 1
    return lp.sent.pop()


def _cycle(lp, force: float = 0.0, drive_fault=(False, False, False)) -> None:
    """One cycle of the supervisor with the arm at rest at q0_ref."""
    lp.supervisor.begin_cycle()
    inp = CycleInput(q=lp.q0, dq=(0.0, 0.0, 0.0), force=force, fresh=(True,) * 4, drive_fault=drive_fault)
    lp.supervisor.end_cycle(inp, (0.0, 0.0, 0.0))


def _in_position(lp, settled: bool = False) -> None:
    """Position mode, as after ``position`` and one cycle boundary (and, if ``settled``,
    the settle cycles at rest at q0_ref)."""
    assert lp.supervisor.submit(Request("position")).ok
    for _ in range(100 if settled else 1):
        _cycle(lp)
    assert lp.supervisor.mode == Mode.POSITION
    lp.sent.clear()


def _fault(lp, **cause) -> None:
    """A fault with ``cause`` for one cycle, then a cycle with the cause gone."""
    _cycle(lp, **cause)
    assert lp.supervisor.mode == Mode.FAULT
    _cycle(lp)
    lp.sent.clear()


# --- parse: the fields ----------------------------------------------------------------------


def test_the_fields_of_each_command_are_those_of_the_table():
    assert commands.FIELDS == {
        "status": (),
        "position": (),
        "ref": ("x", "y", "phi"),
        "ref_joint": ("q",),
        "force_on": ("fx",),
        "force_off": (),
        "tref": ("t_ref",),
        "stop": (),
        "resume": (),
        "fault_reset": (),
    }


def test_an_unknown_command_is_refused_with_the_list_of_commands(lp):
    assert _refused(lp, "dance", "{}") == (
        "unknown command 'dance'; accepted: status, position, ref, ref_joint, force_on, force_off, tref, "
        "stop, resume, fault_reset"
    )


@pytest.mark.parametrize(
    ("name", "payload", "error"),
    [
        ("ref_joint", '{"q": [0.9, -1.2, 0.9], "qq": 1}', "ref_joint: unknown field 'qq'; accepted: q"),
        ("ref", '{"x": 0.3, "y": 0, "phi": 0, "z": 0}', "ref: unknown field 'z'; accepted: x, y, phi"),
        # the first unknown field in sorted order, whatever the order in the payload
        ("force_on", '{"fx": 2, "zz": 1, "aa": 1}', "force_on: unknown field 'aa'; accepted: fx"),
        # an unknown field is named even when a field is missing as well
        ("ref_joint", '{"qq": [0.9, -1.2, 0.9]}', "ref_joint: unknown field 'qq'; accepted: q"),
        ("stop", '{"now": true}', "stop: unknown field 'now'; accepted: none"),
        ("position", '{"q": [0, 0, 0]}', "position: unknown field 'q'; accepted: none"),
    ],
)
def test_an_unknown_field_is_refused_naming_it_and_the_accepted_fields(lp, name, payload, error):
    assert _refused(lp, name, payload) == error


@pytest.mark.parametrize(
    ("name", "payload", "error"),
    [
        ("ref_joint", "{}", "ref_joint: missing field 'q'; accepted: q"),
        ("ref_joint", None, "ref_joint: missing field 'q'; accepted: q"),
        ("force_on", b"", "force_on: missing field 'fx'; accepted: fx"),
        ("tref", "{}", "tref: missing field 't_ref'; accepted: t_ref"),
        ("ref", '{"x": 0.3, "y": 0}', "ref: missing field 'phi'; accepted: x, y, phi"),
        # the first missing field in the table's order
        ("ref", '{"phi": 0}', "ref: missing field 'x'; accepted: x, y, phi"),
        ("ref", '{"x": 0.3, "phi": 0}', "ref: missing field 'y'; accepted: x, y, phi"),
    ],
)
def test_a_missing_field_is_refused_naming_it_not_as_an_internal_error(lp, name, payload, error):
    assert _refused(lp, name, payload) == error


@pytest.mark.parametrize("payload", [None, "", b"", "   ", b" \n\t", "{}", b"{}", " {} "])
def test_no_payload_an_empty_or_blank_one_and_an_empty_object_are_no_fields(payload):
    for name in COMMANDS:
        if not commands.FIELDS[name]:
            assert commands.parse(name, payload) == {}


def test_parse_returns_the_fields_as_sent():
    assert commands.parse("ref", b'{"phi": 0.5, "x": 0.3, "y": -0.1}') == {"x": 0.3, "y": -0.1, "phi": 0.5}
    assert commands.parse("ref_joint", '{"q": [1, 2, "a"]}') == {"q": [1, 2, "a"]}  # values: later


@pytest.mark.parametrize(
    ("payload", "error"),
    [
        ('"a string"', "status: the payload is str; accepted: a JSON object"),
        ("[1, 2]", "status: the payload is list; accepted: a JSON object"),
        ("3", "status: the payload is int; accepted: a JSON object"),
        ("null", "status: the payload is NoneType; accepted: a JSON object"),
        ('{"a": }', "status: the payload is not JSON (Expecting value at character 6)"),
        (
            "{",
            "status: the payload is not JSON (Expecting property name enclosed in double quotes"
            " at character 1)",
        ),
        (b'{"a": "\xc3\x28"}', "status: the payload is not UTF-8 (byte 7)"),
        (b"  \xff", "status: the payload is not UTF-8 (byte 2)"),
        ("[" * 3000 + "]" * 1000, "status: the payload nests too deep; accepted: a flat JSON object"),
    ],
)
def test_a_payload_that_is_not_a_json_object_is_refused_saying_what_it_is(lp, payload, error):
    assert _refused(lp, "status", payload) == error


# --- parse: the size limit ------------------------------------------------------------------


def _padded(n: int) -> bytes:
    """A valid force_on payload of exactly ``n`` bytes (JSON allows the blanks)."""
    core = b'{"fx": 2.0}'
    return core[:-1] + b" " * (n - len(core)) + b"}"


def test_a_payload_of_exactly_max_payload_bytes_is_read_one_more_is_refused(lp):
    assert commands.MAX_PAYLOAD == 4096  # the documented limit
    assert len(_padded(4096)) == 4096
    assert commands.parse("force_on", _padded(4096)) == {"fx": 2.0}
    assert _refused(lp, "force_on", _padded(4097)) == (
        "force_on: the payload is 4097 bytes; accepted: at most 4096"
    )
    # a blank payload at the limit is still no fields; one byte more is too long
    assert commands.parse("stop", b" " * 4096) == {}
    with pytest.raises(ValueError, match=r"^stop: the payload is 4097 bytes; accepted: at most 4096$"):
        commands.parse("stop", b" " * 4097)


def test_a_str_payload_is_measured_in_utf8_bytes_not_characters():
    """'é' is 2 bytes in UTF-8: 2048 of them are exactly 4096 bytes, 2049 are 4098 bytes
    (refused although only 2049 characters)."""
    assert _refused_parse("stop", "é" * 2049) == "stop: the payload is 4098 bytes; accepted: at most 4096"
    assert (
        _refused_parse("stop", "é" * 2048) == "stop: the payload is not JSON (Expecting value at character 0)"
    )
    # a lone surrogate cannot be UTF-8: refused with the character's index, not a crash
    assert _refused_parse("stop", " \ud800") == "stop: the payload is not UTF-8 (character 1)"
    assert commands.parse("force_on", '{"fx": 2.5}') == {"fx": 2.5}


def _refused_parse(name: str, payload: str) -> str:
    with pytest.raises(ValueError) as e:
        commands.parse(name, payload)
    return str(e.value)


def test_an_unknown_name_is_refused_before_the_size_is_read():
    with pytest.raises(ValueError, match=r"^unknown command 'x'"):
        commands.parse("x", b" " * 5000)  # an unknown name first: no size read


# --- numbers and vectors --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("payload", "error"),
    [
        ('{"fx": "2"}', "fx = '2'; accepted: a finite number"),
        ('{"fx": true}', "fx = True; accepted: a finite number"),
        ('{"fx": false}', "fx = False; accepted: a finite number"),
        ('{"fx": null}', "fx = None; accepted: a finite number"),
        ('{"fx": [2]}', "fx = [2]; accepted: a finite number"),
        ('{"fx": {"v": 2}}', "fx = {'v': 2}; accepted: a finite number"),
        ('{"fx": Infinity}', "fx = inf; accepted: a finite number"),
        ('{"fx": -Infinity}', "fx = -inf; accepted: a finite number"),
        ('{"fx": NaN}', "fx = nan; accepted: a finite number"),
    ],
)
def test_a_value_that_is_not_a_finite_number_is_refused_naming_the_field(lp, payload, error):
    assert _refused(lp, "force_on", payload) == error


@pytest.mark.parametrize(
    ("payload", "error"),
    [
        ('{"x": "0.3", "y": 0, "phi": 0}', "x = '0.3'; accepted: a finite number"),
        ('{"x": 0.3, "y": true, "phi": 0}', "y = True; accepted: a finite number"),
        ('{"x": 0.3, "y": 0, "phi": null}', "phi = None; accepted: a finite number"),
    ],
)
def test_each_coordinate_of_ref_is_checked_under_its_own_name(lp, payload, error):
    _in_position(lp)
    assert _refused(lp, "ref", payload) == error


@pytest.mark.parametrize(
    ("payload", "error"),
    [
        ('{"q": [0.9, "a", 0.9]}', "q[1] = 'a'; accepted: a finite number"),
        ('{"q": [true, -1.2, 0.9]}', "q[0] = True; accepted: a finite number"),
        ('{"q": [0.9, -1.2, NaN]}', "q[2] = nan; accepted: a finite number"),
        ('{"q": [0.9, -1.2, [0.9]]}', "q[2] = [0.9]; accepted: a finite number"),
        ('{"q": [0.9, -1.2]}', "q = [0.9, -1.2]; accepted: a list of 3 finite numbers"),
        ('{"q": [0.9, -1.2, 0.9, 0]}', "q = [0.9, -1.2, 0.9, 0]; accepted: a list of 3 finite numbers"),
        ('{"q": []}', "q = []; accepted: a list of 3 finite numbers"),
        ('{"q": 0.9}', "q = 0.9; accepted: a list of 3 finite numbers"),
        ('{"q": "abc"}', "q = 'abc'; accepted: a list of 3 finite numbers"),
        (
            '{"q": {"0": 1, "1": 2, "2": 3}}',
            "q = {'0': 1, '1': 2, '2': 3}; accepted: a list of 3 finite numbers",
        ),
    ],
)
def test_a_joint_vector_is_refused_naming_the_element_and_what_is_accepted(lp, payload, error):
    assert _refused(lp, "ref_joint", payload) == error


def test_tref_values_are_checked_as_a_vector_named_t_ref(lp):
    assert _refused(lp, "tref", '{"t_ref": [1, 1]}') == "t_ref = [1, 1]; accepted: a list of 3 finite numbers"
    assert _refused(lp, "tref", '{"t_ref": [1, "2", 1]}') == "t_ref[1] = '2'; accepted: a finite number"


def test_integers_are_numbers_and_become_floats():
    assert requests.number("fx", 2) == 2.0 and type(requests.number("fx", 2)) is float
    assert requests.number("fx", -0.5) == -0.5
    v = requests.vector("q", [1, -2, 0.25])
    assert v == (1.0, -2.0, 0.25) and all(type(x) is float for x in v)


def test_an_integer_too_large_for_a_float_is_refused_as_not_finite():
    with pytest.raises(
        ValueError, match=r"^fx = 1" + "0" * 39 + r"… \(401 characters\); accepted: a finite number$"
    ):
        requests.number("fx", 10**400)
    # too long even to print (sys.set_int_max_str_digits): not repeated, not an exception
    with pytest.raises(
        ValueError, match=r"^fx = an integer of more than 40 digits; accepted: a finite number$"
    ):
        requests.number("fx", 10**5000)


def test_a_value_is_shown_in_full_up_to_40_characters_and_cut_after():
    exactly = "x" * 38  # repr: 40 characters with the quotes
    assert requests.show(exactly) == repr(exactly)
    longer = "x" * 39  # repr: 41 characters
    assert requests.show(longer) == "'" + "x" * 39 + "… (41 characters)"
    assert requests.show("ab", limit=3) == "'ab… (4 characters)"
    assert requests.show("a", limit=3) == "'a'"


def test_the_value_in_an_error_is_untruncated_at_exactly_the_limit(lp):
    exactly = "x" * 38
    assert (
        _refused(lp, "force_on", json.dumps({"fx": exactly}))
        == f"fx = '{exactly}'; accepted: a finite number"
    )
    longer = "y" * 39
    assert _refused(lp, "force_on", json.dumps({"fx": longer})) == (
        "fx = '" + "y" * 39 + "… (41 characters); accepted: a finite number"
    )


# --- accepted commands reach the supervisor as the request they describe -------------------


def test_ref_joint_becomes_a_joint_request_with_the_three_angles(lp):
    req = _accepted(lp, "ref_joint", '{"q": [0.9, -1.2, 1]}')
    assert req == Request("joint", (0.9, -1.2, 1.0))
    lp.supervisor.begin_cycle()
    assert lp.supervisor.mode == Mode.POSITION and lp.supervisor.refs.q == (0.9, -1.2, 1.0)


def test_ref_becomes_a_workspace_request_in_x_y_phi_order(lp):
    _in_position(lp)
    req = _accepted(lp, "ref", b'{"phi": 0.1, "y": -0.05, "x": 0.35}')
    assert req == Request("workspace", (0.35, -0.05, 0.1))
    lp.supervisor.begin_cycle()
    assert lp.supervisor.mode == Mode.HOLD and lp.supervisor.refs.X == (0.35, -0.05, 0.1)


def test_force_on_carries_fx_and_the_supervisors_refusal_is_passed_on(lp):
    _in_position(lp, settled=True)
    assert _accepted(lp, "force_on", '{"fx": 2}') == Request("force_on", (2.0,))
    lp.supervisor.begin_cycle()
    assert lp.supervisor.mode == Mode.FORCE and lp.supervisor.refs.fx == 2.0
    reply = commands.handle(lp, "force_on", '{"fx": 0}')
    assert reply == {"ok": False, "error": "force_on: fx = 0; accepted: one value in (0, 20] N"}
    assert lp.sent == [Request("force_on", (0.0,))]


@pytest.mark.parametrize(
    ("name", "kind"),
    [("position", "position"), ("force_off", "force_off"), ("fault_reset", "fault_reset")],
)
def test_the_commands_without_fields_become_their_request(lp, name, kind):
    reply = commands.handle(lp, name, None)
    assert lp.sent == [Request(kind)]
    if kind == "position":
        assert reply == {"ok": True, "cycle": 1234}
    else:  # idle: the supervisor refuses, and the reply carries its reason
        assert reply == {
            "ok": False,
            "error": f"{kind}: mode is idle, not {'force' if kind == 'force_off' else 'fault'}",
        }


def test_stop_becomes_a_stop_request_applied_at_the_next_boundary(lp):
    _in_position(lp)
    assert _accepted(lp, "stop", b"") == Request("stop")
    lp.supervisor.begin_cycle()
    assert lp.supervisor.mode == Mode.STOPPED


def test_position_is_applied_at_the_next_boundary_and_the_reply_has_the_cycle_of_acceptance(lp):
    lp.stats.cycles = 77
    assert commands.handle(lp, "position", "") == {"ok": True, "cycle": 77}
    assert lp.supervisor.mode == Mode.IDLE  # not before the boundary
    lp.supervisor.begin_cycle()
    assert lp.supervisor.mode == Mode.POSITION


def test_status_is_answered_by_the_handler_without_a_request(lp):
    reply = commands.handle(lp, "status", b"")
    assert reply["ok"] is True and reply["mode"] == "idle" and reply["cycles"] == 1234
    assert lp.sent == []


# --- tref -----------------------------------------------------------------------------------


def test_tref_for_a_controller_without_pfc_is_refused_naming_it(lp, robot, ctrl_cfg):
    for name in ("hpfc", "drac"):
        lp.controller = make_controller(name, robot, ctrl_cfg)
        assert _refused(lp, "tref", '{"t_ref": [1, 1, 1]}') == (
            f"tref: the {name} controller has no PFC; accepted only for proposed"
        )


def test_tref_designs_the_pfcs_for_the_loop_and_sends_nothing_to_the_supervisor(lp):
    assert commands.handle(lp, "tref", '{"t_ref": [2, 0.5, 3]}') == {"ok": True}
    assert lp.sent == [] and lp.controller.t_ref == (1.0, 1.0, 1.0)  # swapped in by the loop
    assert [d.T_ref for d in lp.pending_pfc] == [2.0, 0.5, 3.0]


def test_a_tref_the_pfc_cannot_be_designed_for_is_an_error_reply(lp, monkeypatch):
    def refuse(t):
        raise ValueError("t_ref[1]: no design")

    monkeypatch.setattr(lp.controller, "design_t_ref", refuse)
    assert _refused(lp, "tref", '{"t_ref": [1, 1, 1]}') == "tref: t_ref[1]: no design"


# --- fault_reset: the hand-over to the loop thread after a bus fault ------------------------


class _Slot:
    def __init__(self):
        self.requests = 0

    def request(self):
        self.requests += 1
        return {"ok": True, "via": "slot"}


def test_fault_reset_after_a_bus_fault_goes_through_the_slot(lp):
    lp.fault_reset_slot = slot = _Slot()
    _fault(lp, drive_fault=(False, True, False))
    assert commands.handle(lp, "fault_reset", None) == {"ok": True, "via": "slot"}
    assert slot.requests == 1 and lp.sent == []
    # other commands in that state still go to the supervisor, which refuses them
    assert commands.handle(lp, "position", None) == {
        "ok": False,
        "error": "position: the supervisor is in fault (drive 2 in fault); send fault_reset first",
    }
    assert slot.requests == 1 and lp.sent == [Request("position")]


def test_fault_reset_without_a_bus_cause_or_without_a_slot_is_the_supervisors(lp):
    _fault(lp, force=1000.0)  # a collision: no bus cause
    lp.fault_reset_slot = slot = _Slot()
    assert _accepted(lp, "fault_reset", None) == Request("fault_reset")  # no bus cause
    assert slot.requests == 0
    lp.supervisor.begin_cycle()
    assert lp.supervisor.mode == Mode.IDLE

    _fault(lp, drive_fault=(True, False, False))
    del lp.fault_reset_slot  # an in-process loop without the daemon's slot
    assert _accepted(lp, "fault_reset", None) == Request("fault_reset")
    lp.fault_reset_slot = None
    assert _accepted(lp, "fault_reset", None) == Request("fault_reset")


def test_a_slot_is_only_used_for_fault_reset_not_while_idle(lp):
    lp.fault_reset_slot = slot = _Slot()
    assert commands.handle(lp, "fault_reset", None) == {
        "ok": False,
        "error": "fault_reset: mode is idle, not fault",
    }
    assert slot.requests == 0


# --- internal errors ------------------------------------------------------------------------


def test_an_internal_error_is_cut_to_200_characters_and_logged_with_its_traceback(lp, monkeypatch, caplog):
    def boom(req):
        raise KeyError("k" * 300)

    monkeypatch.setattr(lp.supervisor, "submit", boom)
    with caplog.at_level(logging.ERROR, logger="hpfc_hil.service.commands"):
        reply = commands.handle(lp, "stop", None)
    text = str(KeyError("k" * 300))
    assert reply == {
        "ok": False,
        "error": f"stop: internal error (KeyError: {text[:200]}); see the daemon's log",
    }
    assert len(text) > 200
    [rec] = [r for r in caplog.records if r.name == "hpfc_hil.service.commands"]
    assert rec.levelno == logging.ERROR and rec.getMessage() == "command 'stop': internal error"
    assert rec.exc_info is not None and rec.exc_info[0] is KeyError


# --- status ---------------------------------------------------------------------------------


def _status_loop(**extra):
    """A loop whose every counter has a value of its own, so that a key that shows the
    wrong counter is seen."""
    sup = SimpleNamespace(
        mode=Mode.FAULT,
        fault_reason="drive 2 in fault",
        causes=("drive 2 in fault", "TPDO missing 3 cycles"),
        fault_kinds=frozenset({FaultKind.TPDO_MISSING, FaultKind.DRIVE_FAULT}),
        reaction="quick stop",
        recovering=True,
        stop_latched=True,
        queued=4,
        dropped=5,
    )
    stats = LoopStats(
        cycles=1000, overruns=25, missed=11, stalls=2, max_missed=7, incomplete_reads=3, last100_met=97
    )
    return SimpleNamespace(
        supervisor=sup, stats=stats, fault_files=[Path("/var/x/fault-1.npz"), Path("f2.npz")], **extra
    )


BASE_STATUS = {
    "mode": "fault",
    "fault": "drive 2 in fault",
    "causes": ["drive 2 in fault", "TPDO missing 3 cycles"],
    "fault_kinds": ["drive_fault", "tpdo_missing"],  # sorted; plain strings, as JSON has them
    "reaction": "quick stop",
    "recovering": True,
    "stop_latched": True,
    "cycles": 1000,
    "overruns": 25,
    "deadline_met_last_100": 97,
    "deadline_met_share": 0.975,  # 1 - 25/1000
    "incomplete_reads": 3,
    "missed": 11,
    "stalls": 2,
    "longest_stall_cycles": 7,
    "requests_queued": 4,
    "requests_dropped": 5,
    "fault_files": ["/var/x/fault-1.npz", "f2.npz"],
}


def _same(st: dict, want: dict) -> bool:
    """``st == want``, the share (a quotient) to 1e-12."""
    st, want = dict(st), dict(want)
    return (
        st.pop("deadline_met_share") == pytest.approx(want.pop("deadline_met_share"), abs=1e-12)
        and st == want
    )


def test_status_has_every_key_with_its_own_counter():
    st = commands.status(_status_loop())
    assert list(st) == list(BASE_STATUS)
    assert _same(st, BASE_STATUS)
    assert type(st["causes"]) is list and all(type(p) is str for p in st["fault_files"])
    assert all(type(k) is str for k in st["fault_kinds"])
    json.dumps(st)  # serialisable as it is


def test_status_adds_the_dump_failures_and_the_telemetry_counters_when_there_are_any():
    lp = _status_loop(
        dumps=SimpleNamespace(failed=6),
        telemetry=SimpleNamespace(queued=8, published=900, dropped=9),
    )
    st = commands.status(lp)
    telemetry = {"queued": 8, "published": 900, "dropped": 9}
    assert _same(st, {**BASE_STATUS, "fault_dumps_failed": 6, "telemetry": telemetry})
    lp.dumps = lp.telemetry = None  # the loop's attributes when not configured
    assert set(commands.status(lp)) == set(BASE_STATUS)


@pytest.mark.parametrize(
    ("cycles", "overruns", "share"), [(0, 0, 1.0), (1, 0, 1.0), (1, 1, 0.0), (4, 1, 0.75), (3, 2, 1 / 3)]
)
def test_the_deadline_share_is_one_minus_overruns_per_cycle(cycles, overruns, share):
    lp = _status_loop()
    lp.stats.cycles, lp.stats.overruns = cycles, overruns
    assert commands.status(lp)["deadline_met_share"] == pytest.approx(share, abs=1e-12)


def test_status_of_the_running_loop(robot, ctrl_cfg):
    """The supervised lockstep loop on a virtual bus, 50 cycles in position mode."""
    with buses(2) as (mbus, ebus):
        loop, _, _ = supervised_lockstep(robot, ctrl_cfg, mbus, ebus)
        assert commands.handle(loop, "position", None) == {"ok": True, "cycle": 0}
        loop.run(50)
        st = commands.handle(loop, "status", None)
        loop.close()
    assert st.pop("ok") is True
    assert st == {
        "mode": "position",
        "fault": "",
        "causes": [],
        "fault_kinds": [],
        "reaction": "",
        "recovering": False,
        "stop_latched": False,
        "cycles": 50,
        "overruns": 0,
        "deadline_met_last_100": 100,
        "deadline_met_share": 1.0,
        "incomplete_reads": 0,
        "missed": 0,
        "stalls": 0,
        "longest_stall_cycles": 0,
        "requests_queued": 0,
        "requests_dropped": 0,
        "fault_files": [],
    }
