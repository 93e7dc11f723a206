"""The operator requests for the loop: their kinds (:class:`RequestKind`) and one table,
:data:`SPECS`, that says for each kind every name it goes by and how it is handled.

One request has several names: ``hpfc ref --joint`` on the command line, the command
``ref_joint`` on Zenoh (JSON, :mod:`hpfc_hil.service.commands`), the supervisor's kind
``joint`` (the enum's value: what messages and logs say), and code 1 in a request record
of the mailbox between the two processes (:mod:`hpfc_hil.service.shm_mailbox`). Every one
of them is read from the table (the command line's too: :mod:`hpfc_hil.cli.client`), so
that a kind cannot be added to one list and forgotten in another.

:class:`RequestKind` is a :class:`~enum.StrEnum`: a member equals its value, so the JSON
on the wire, the status and the mailbox's bytes are what they were when the kinds were
plain strings, and a string still works wherever a kind is looked up.

The readers of a command's JSON payload (:func:`number`, :func:`vector` and the one per
kind in :attr:`RequestSpec.read`) live here too: they are the per-kind validation of a
command, and need no loop state (the service process runs them before anything reaches
the loop).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any


class RequestKind(StrEnum):
    """What an operator can ask the loop for; the value is the supervisor's name of it.

    The member order is the supervisor's (its "accepted:" list); :data:`SPECS` is in the
    order of the command table (docs, :mod:`hpfc_hil.service.commands`)."""

    POSITION = "position"  #: joint move to q0_ref
    JOINT = "joint"  #: a joint reference [rad]
    WORKSPACE = "workspace"  #: a workspace reference (hold, or y/φ in force mode)
    FORCE_ON = "force_on"  #: force control on x from a settled position
    FORCE_OFF = "force_off"  #: back to a workspace hold
    STOP = "stop"  #: torque off, latched until resume
    RESUME = "resume"  #: clears a stop
    FAULT_RESET = "fault_reset"  #: fault → idle once the cause is gone
    EXCITE = "excite"  #: the commissioning chirp (``hpfc identify``, in-process only)
    TREF = "tref"  #: PFC target response times: for the loop's controller, not the supervisor


Values = tuple[float, ...]
Payload = Mapping[str, Any]


def show(v: Any, limit: int = 40) -> str:
    """A value for an error message, cut short (a 400-digit integer is not repeated)."""
    try:
        text = repr(v)
    except ValueError:  # int too large to print (sys.set_int_max_str_digits)
        return f"an integer of more than {limit} digits"
    return text if len(text) <= limit else f"{text[:limit]}… ({len(text)} characters)"


def number(name: str, v: Any) -> float:
    """``v`` as a finite float; ValueError naming ``name`` if it is not a finite JSON number."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{name} = {show(v)}; accepted: a finite number")
    try:
        x = float(v)
    except OverflowError:  # an integer too large for a float
        raise ValueError(f"{name} = {show(v)}; accepted: a finite number") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} = {show(v)}; accepted: a finite number")
    return x


def vector(name: str, v: Any) -> tuple[float, float, float]:
    """``v`` as three finite floats; ValueError if it is not a JSON list of three numbers."""
    if not isinstance(v, list) or len(v) != 3:
        raise ValueError(f"{name} = {show(v)}; accepted: a list of 3 finite numbers")
    a, b, c = (number(f"{name}[{i}]", x) for i, x in enumerate(v))
    return (a, b, c)


def _no_values(d: Payload) -> Values:
    return ()


def _workspace_values(d: Payload) -> Values:
    return (number("x", d["x"]), number("y", d["y"]), number("phi", d["phi"]))


def _joint_values(d: Payload) -> Values:
    return vector("q", d["q"])


def _force_values(d: Payload) -> Values:
    return (number("fx", d["fx"]),)


def _t_ref_values(d: Payload) -> Values:
    return vector("t_ref", d["t_ref"])  # the range is the controller config's: commands.t_ref_of


@dataclass(frozen=True)
class RequestSpec:
    """Everything about one kind of request but what the supervisor does with it."""

    kind: RequestKind
    #: the command's name on Zenoh (``hpfc/cmd/<command>``); None: not a command
    command: str | None
    #: the kind's code in a mailbox request record; None: it does not travel in the ring
    #: (``stop``: the mailbox's control word; ``excite``: in-process only)
    code: int | None
    #: the ``hpfc`` verb that sends it (with its argument or flag where one verb sends two)
    verb: str | None = None
    #: how many numbers the request carries (checked again by the loop's process)
    values: int = 0
    #: the fields of the command's JSON payload
    fields: tuple[str, ...] = ()
    #: the command's payload → the request's values; ValueError says what was wrong
    read: Callable[[Payload], Values] = _no_values
    #: the names of the values, for the supervisor's messages (``q2 = nan``)
    value_names: tuple[str, ...] = ()
    #: sets a reference (``force_on`` is refused while one is queued)
    reference: bool = False
    #: can move the arm: refused while a stop is latched
    motion: bool = False
    #: its family: the kinds a newer request of this kind removes from the queue
    replaces: frozenset[RequestKind] = frozenset()
    #: handed to the supervisor (``tref`` goes to the controller's PFC designer)
    supervisor: bool = True


_K = RequestKind
_JOINT_REFERENCES = frozenset({_K.POSITION, _K.JOINT})  #: one family: joint references

#: every request kind, in the order of the command table (module text)
SPECS: tuple[RequestSpec, ...] = (
    RequestSpec(
        _K.POSITION,
        verb="position",
        command="position",
        code=0,
        reference=True,
        motion=True,
        replaces=_JOINT_REFERENCES,
    ),
    RequestSpec(
        _K.WORKSPACE,
        verb="ref",
        command="ref",
        code=2,
        values=3,
        fields=("x", "y", "phi"),
        read=_workspace_values,
        value_names=("x", "y", "phi"),
        reference=True,
        motion=True,
        replaces=frozenset({_K.WORKSPACE}),
    ),
    RequestSpec(
        _K.JOINT,
        verb="ref --joint",
        command="ref_joint",
        code=1,
        values=3,
        fields=("q",),
        read=_joint_values,
        value_names=("q1", "q2", "q3"),
        reference=True,
        motion=True,
        replaces=_JOINT_REFERENCES,
    ),
    RequestSpec(
        _K.FORCE_ON,
        verb="force on",
        command="force_on",
        code=3,
        values=1,
        fields=("fx",),
        read=_force_values,
        value_names=("fx",),
        motion=True,
        replaces=frozenset({_K.FORCE_ON}),
    ),
    # force_off cancels a queued force_on: a stale force_on never puts the arm back into force
    RequestSpec(
        _K.FORCE_OFF,
        verb="force off",
        command="force_off",
        code=4,
        motion=True,
        replaces=frozenset({_K.FORCE_OFF, _K.FORCE_ON}),
    ),
    RequestSpec(
        _K.TREF,
        verb="tref",
        command="tref",
        code=6,
        values=3,
        fields=("t_ref",),
        read=_t_ref_values,
        supervisor=False,
    ),
    RequestSpec(_K.STOP, verb="stop", command="stop", code=None),  # the mailbox's control word, not the ring
    RequestSpec(_K.RESUME, verb="resume", command="resume", code=7),
    RequestSpec(_K.FAULT_RESET, verb="fault-reset", command="fault_reset", code=5),
    RequestSpec(
        _K.EXCITE,  # what hpfc identify submits in its own process: no command, no code
        verb="identify",
        command=None,
        code=None,
        values=5,
        value_names=("joint", "amplitude", "f_start", "f_stop", "duration"),
        motion=True,
    ),
)

#: kind → spec (:func:`spec_of` for a plain string)
SPEC: dict[RequestKind, RequestSpec] = {s.kind: s for s in SPECS}
#: command name → spec, in the order of the command table
BY_COMMAND: dict[str, RequestSpec] = {s.command: s for s in SPECS if s.command is not None}
#: ``hpfc`` verb (as :attr:`RequestSpec.verb` spells it) → spec
BY_VERB: dict[str, RequestSpec] = {s.verb: s for s in SPECS if s.verb is not None}


def _mailbox_kinds(specs: tuple[RequestSpec, ...]) -> tuple[RequestKind, ...]:
    """The kinds that travel in the mailbox's ring, index = code; ValueError unless the
    codes are 0, 1, … n - 1, each once (a record holds the index)."""
    coded = {s.code: s.kind for s in specs if s.code is not None}
    if len(coded) != sum(s.code is not None for s in specs) or set(coded) != set(range(len(coded))):
        codes = sorted(s.code for s in specs if s.code is not None)
        raise ValueError(f"mailbox codes {codes}; accepted: 0 to n - 1, each once")
    return tuple(coded[c] for c in range(len(coded)))


#: the kinds that travel in the mailbox's ring, index = code
MAILBOX_KINDS: tuple[RequestKind, ...] = _mailbox_kinds(SPECS)
#: every kind the supervisor takes, in its order
SUPERVISOR_KINDS: tuple[RequestKind, ...] = tuple(k for k in RequestKind if SPEC[k].supervisor)
#: request kinds that set a reference
REFERENCES: frozenset[RequestKind] = frozenset(s.kind for s in SPECS if s.reference)
#: request kinds that can move the arm: refused while a stop is latched
MOTION: frozenset[RequestKind] = frozenset(s.kind for s in SPECS if s.motion)


_BY_VALUE: dict[str, RequestKind] = {k.value: k for k in RequestKind}


def kind_of(name: str) -> RequestKind | None:
    """The kind whose value is ``name`` (a member is its own value), or None: not a kind."""
    return _BY_VALUE.get(name)


def command_of(kind: RequestKind) -> str:
    """The command name of ``kind``; ValueError if it is no command (``excite``)."""
    name = SPEC[kind].command
    if name is None:
        raise ValueError(f"{kind}: not a command")
    return name


def spec_of(kind: str) -> RequestSpec | None:
    """The spec of the kind whose value is ``kind``, or None: not a kind."""
    k = _BY_VALUE.get(kind)
    return SPEC[k] if k is not None else None


@dataclass(frozen=True)
class Request:
    """An operator request. ``kind``: one of :data:`SUPERVISOR_KINDS` for the supervisor; a
    string that is a kind's value becomes that :class:`RequestKind`, any other is kept as
    it is (the supervisor refuses it, naming it)."""

    kind: RequestKind | str
    values: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.kind, RequestKind):
            kind = kind_of(self.kind)
            if kind is not None:
                object.__setattr__(self, "kind", kind)  # frozen: the one way to normalise it
