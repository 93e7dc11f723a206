"""The request table (hpfc_hil/loop/requests.py): every kind in it once, each with the
names it goes by, the mailbox's codes unique and what they always were, every kind that
travels in the ring round-tripping through it, and the lists the supervisor, the commands
and the loop's process read from it what they were as lists of strings."""

from __future__ import annotations

import json
import os

import pytest

from hpfc_hil.loop import requests
from hpfc_hil.loop.requests import (
    BY_COMMAND,
    MAILBOX_KINDS,
    MOTION,
    REFERENCES,
    SPEC,
    SPECS,
    SUPERVISOR_KINDS,
    Request,
    RequestKind,
    RequestSpec,
    command_of,
    kind_of,
    spec_of,
)
from hpfc_hil.service import commands
from hpfc_hil.service.loop_channels import VALUE_COUNTS
from hpfc_hil.service.shm_mailbox import REQUEST, MailboxClient, MailboxNames, create_mailbox

K = RequestKind

#: the names each kind has always had: (command on Zenoh, code in the mailbox's records)
NAMES = {
    K.POSITION: ("position", 0),
    K.JOINT: ("ref_joint", 1),
    K.WORKSPACE: ("ref", 2),
    K.FORCE_ON: ("force_on", 3),
    K.FORCE_OFF: ("force_off", 4),
    K.FAULT_RESET: ("fault_reset", 5),
    K.TREF: ("tref", 6),
    K.RESUME: ("resume", 7),
    K.STOP: ("stop", None),  # the mailbox's control word, not a record
    K.EXCITE: (None, None),  # hpfc identify, in-process only
}


def test_every_kind_has_one_spec_and_the_values_are_the_strings_they_were():
    assert [s.kind for s in SPECS].count(K.JOINT) == 1
    assert sorted(s.kind for s in SPECS) == sorted(RequestKind)
    assert set(SPEC) == set(RequestKind)
    assert [k.value for k in RequestKind] == [
        "position",
        "joint",
        "workspace",
        "force_on",
        "force_off",
        "stop",
        "resume",
        "fault_reset",
        "excite",
        "tref",
    ]
    assert json.dumps({"kind": K.FAULT_RESET}) == '{"kind": "fault_reset"}'  # on the wire: the string


def test_every_kind_has_its_command_name_and_mailbox_code():
    assert {s.kind: (s.command, s.code) for s in SPECS} == NAMES
    assert command_of(K.JOINT) == "ref_joint"
    with pytest.raises(ValueError, match="excite: not a command"):
        command_of(K.EXCITE)


def test_the_mailbox_codes_are_unique_and_the_index_of_their_kind():
    codes = [s.code for s in SPECS if s.code is not None]
    assert len(codes) == len(set(codes))
    assert sorted(codes) == list(range(len(codes)))
    assert all(MAILBOX_KINDS[s.code] is s.kind for s in SPECS if s.code is not None)
    assert set(MAILBOX_KINDS) == set(RequestKind) - {K.STOP, K.EXCITE}


@pytest.mark.parametrize("codes", [(0, 2), (0, 0), (1, 2)])
def test_a_table_whose_codes_are_not_0_to_n_minus_1_is_refused(codes):
    specs = tuple(RequestSpec(k, k.value, c) for k, c in zip((K.POSITION, K.JOINT), codes, strict=True))
    with pytest.raises(ValueError, match=r"mailbox codes \[.*\]; accepted: 0 to n - 1, each once"):
        requests._mailbox_kinds(specs)


@pytest.fixture
def mailbox():
    prefix = f"hpfc-test-{os.getpid()}-requests"
    server = create_mailbox(prefix, capacity=16)
    client = MailboxClient.attach(MailboxNames.for_prefix(prefix))
    yield server, client
    client.close()
    server.close()


@pytest.mark.parametrize("kind", MAILBOX_KINDS, ids=str)
def test_every_mailbox_kind_round_trips_through_the_ring_with_its_code(mailbox, kind):
    server, client = mailbox
    values = tuple(0.25 * (i + 1) for i in range(SPEC[kind].values))
    client.submit(kind, values)
    raw = server.requests.pop()  # the record as the loop's process reads it
    assert raw is not None and REQUEST.unpack(raw)[3] == NAMES[kind][1] == SPEC[kind].code
    seq = client.submit(kind, values)
    (got,) = server.take()
    assert got.seq == seq and got.kind is kind and got.values == values
    client.submit(kind.value, values)  # a plain string of the kind's value: the same record
    (again,) = server.take()
    assert again.kind is kind and again.values == values


def test_the_request_record_holds_the_code_where_it_always_was():
    rec = REQUEST.pack(1, 0, 0, SPEC[K.JOINT].code, 3, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    assert rec[24] == 1 and REQUEST.size == 80  # seq, deadline, stops (u64), then the code


def test_a_kind_that_does_not_travel_in_the_ring_is_refused_by_the_client(mailbox):
    _, client = mailbox
    for kind in (K.STOP, K.EXCITE, "dance"):
        with pytest.raises(ValueError, match=r"accepted: position, joint, workspace, force_on, force_off, "):
            client.submit(kind)


def test_the_commands_fields_and_values_come_from_the_table():
    assert list(commands.FIELDS) == ["status", *BY_COMMAND]
    for name, spec in BY_COMMAND.items():
        assert commands.FIELDS[name] == spec.fields
    payloads = {
        "ref": {"x": 0.4, "y": 0.1, "phi": 0.2},
        "ref_joint": {"q": [0.9, -1.2, 0.9]},
        "force_on": {"fx": 2},
        "tref": {"t_ref": [1, 1, 0.7]},
    }
    for name, spec in BY_COMMAND.items():
        values = spec.read(payloads.get(name, {}))
        assert len(values) == spec.values and all(type(x) is float for x in values), name
    assert VALUE_COUNTS == {
        K.POSITION: 0,
        K.JOINT: 3,
        K.WORKSPACE: 3,
        K.FORCE_ON: 1,
        K.FORCE_OFF: 0,
        K.FAULT_RESET: 0,
        K.TREF: 3,
        K.RESUME: 0,
    }


@pytest.mark.parametrize("name", [n for n, s in BY_COMMAND.items() if s.supervisor])
def test_every_supervisor_command_becomes_a_request_of_its_kind(name):
    d = {
        "ref": {"x": 0.4, "y": 0.1, "phi": 0.2},
        "ref_joint": {"q": [0.9, -1.2, 0.9]},
        "force_on": {"fx": 2.0},
    }.get(name, {})
    req = commands.request_of(name, d)
    assert req.kind is BY_COMMAND[name].kind and len(req.values) == BY_COMMAND[name].values


def test_value_names_name_every_value_where_given():
    for s in SPECS:
        assert s.value_names == () or len(s.value_names) == s.values, s.kind


def test_the_supervisor_lists_are_what_they_were():
    assert SUPERVISOR_KINDS == (
        "position",
        "joint",
        "workspace",
        "force_on",
        "force_off",
        "stop",
        "resume",
        "fault_reset",
        "excite",
    )
    assert frozenset({"position", "joint", "workspace"}) == REFERENCES
    assert REFERENCES | {"force_on", "force_off", "excite"} == MOTION
    families = {s.kind: s.replaces for s in SPECS if s.replaces}
    assert families == {
        K.POSITION: {K.POSITION, K.JOINT},
        K.JOINT: {K.POSITION, K.JOINT},
        K.WORKSPACE: {K.WORKSPACE},
        K.FORCE_ON: {K.FORCE_ON},
        K.FORCE_OFF: {K.FORCE_OFF, K.FORCE_ON},  # force_off cancels a queued force_on
    }
    assert all(k in fam for k, fam in families.items())  # a newer one replaces its own kind


def test_a_request_of_a_kinds_string_is_that_kind_and_any_other_string_is_kept():
    assert Request("joint", (1.0, 2.0, 3.0)).kind is K.JOINT
    assert Request("joint") == Request(K.JOINT)
    assert Request("dance").kind == "dance" and not isinstance(Request("dance").kind, RequestKind)
    assert kind_of("resume") is K.RESUME and kind_of("ref_joint") is None
    assert spec_of("tref") is SPEC[K.TREF] and spec_of("dance") is None
