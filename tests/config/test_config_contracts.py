"""Contract tests of the configuration layer, written to kill mutants (docs/mutation.md).

Project rule: a bad config value gives one :class:`ConfigError` whose text names the key
path, the value and the accepted range. The expected texts below are that contract, spelt
out literally (``PATH = VALUE PROBLEM; accepted: ACCEPTED``). Bounds are checked at the
value, one float step inside and one step outside (``math.nextafter``).

The field helpers (``number``, ``vector``, ``text``, ``choice``) run while a dataclass is
defined. The classes of ``hpfc_hil.config`` are defined at import time, where mutmut cannot
tie those calls to a test, so the schema tests declare their own dataclasses inside each
test (``_demo()`` and friends). That is deliberately *not* ``from __future__ import
annotations``: the annotations of those local classes must be real types for
``typing.get_type_hints``.
"""

import dataclasses
import math
import types
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from hpfc_base.robot import JointLimitConfig, WorkspaceLimitConfig
from hpfc_base.schema import (
    ENDPOINT_FORMS,
    NO_VALUE,
    Bounds,
    _yaml_problem,
    choice,
    endpoint_problem,
    field_bounds,
    load_yaml,
    number,
    parse_yaml,
    read_text,
    text,
    vector,
)
from hpfc_hil.config import (
    ConfigError,
    ControllerConfig,
    RobotConfig,
    build,
    critical_damping,
    default_config_dir,
    load_controller,
    load_robot,
)
from hpfc_hil.config.controller import IdobConfig
from hpfc_hil.config.service import ServiceConfig, SupervisorLimits, load_service


def up(x: float) -> float:
    return math.nextafter(x, math.inf)


def down(x: float) -> float:
    return math.nextafter(x, -math.inf)


def _err(cls, data) -> str:
    with pytest.raises(ConfigError) as ei:
        build(cls, data)
    return str(ei.value)


# --- ConfigError: the message format ------------------------------------------------------------


def test_config_error_reads_path_value_problem_accepted():
    e = ConfigError("pfc.t_ref[1]", "fast", "a finite number", "has the wrong type (str)")
    assert (e.path, e.value, e.accepted, e.problem) == (
        "pfc.t_ref[1]",
        "fast",
        "a finite number",
        "has the wrong type (str)",
    )
    assert str(e) == "pfc.t_ref[1] = 'fast' has the wrong type (str); accepted: a finite number"
    assert isinstance(e, ValueError)


def test_config_error_defaults_to_is_invalid_and_names_the_root():
    e = ConfigError("", [1, 2], "a mapping")
    assert e.problem == "is invalid"
    assert str(e) == "<root> = [1, 2] is invalid; accepted: a mapping"


def test_no_value_has_a_readable_repr():
    # regression pin: "<no value>" is the text chosen for the marker; no other source names it
    assert repr(NO_VALUE) == "<no value>"
    assert str(ConfigError("f.yaml", NO_VALUE, "x")) == "f.yaml is invalid; accepted: x"


# --- Bounds: the words of the accepted range and the exact bounds ------------------------------


@pytest.mark.parametrize(
    "bounds, words",
    [
        (Bounds(), "a finite number"),
        (Bounds(integer=True), "an integer"),
        (Bounds(gt=0.0), "a finite number > 0"),
        (Bounds(ge=0.01), "a finite number >= 0.01"),
        (Bounds(lt=1.0), "a finite number < 1"),
        (Bounds(le=1e6), "a finite number <= 1e+06"),
        (Bounds(ge=-5000.0, lt=0.0), "a finite number >= -5000 and < 0"),
        (Bounds(le=3, ge=1, integer=True), "an integer >= 1 and <= 3"),
        (Bounds(gt=0, ge=1, lt=5, le=4, integer=True), "an integer > 0 and >= 1 and < 5 and <= 4"),
    ],
)
def test_bounds_describe_the_range_in_words(bounds, words):
    assert bounds.describe() == words


@pytest.mark.parametrize(
    "kind, edge_in",
    [("gt", False), ("ge", True), ("lt", False), ("le", True)],
)
def test_bounds_contain_exactly_the_declared_range(kind, edge_in):
    """At the bound (in for ge/le, out for gt/lt), one step inside (in), one step outside (out)."""
    b = Bounds(**{kind: 1.0})
    inside, outside = (up(1.0), down(1.0)) if kind in ("gt", "ge") else (down(1.0), up(1.0))
    assert b.contains(1.0) is edge_in
    assert b.contains(inside) is True
    assert b.contains(outside) is False


def test_bounds_check_every_declared_bound_and_nothing_else():
    assert Bounds().contains(-1e300) and Bounds().contains(1e300)
    b = Bounds(gt=0.0, le=2.0)
    assert [b.contains(v) for v in (-1.0, 0.0, 1.0, 2.0, 3.0)] == [False, False, True, True, False]
    b = Bounds(ge=-1.0, lt=1.0)
    assert [b.contains(v) for v in (-2.0, -1.0, 0.0, 1.0, 2.0)] == [False, True, True, False, False]


# --- the field helpers and build(), on dataclasses declared inside the test ------------------


def _demo():
    """A schema with every kind of field; declared here so that the helpers run in the test."""

    @dataclass(frozen=True)
    class Gains:
        kp: tuple[float, ...] = vector(2, gt=0.0, le=10.0, doc="kp doc")

    @dataclass(frozen=True)
    class Demo:
        count: int = number(ge=1, lt=4, doc="count doc")
        fixed: tuple[float, ...] = vector(2, ge=-1.0, lt=1.0, doc="fixed doc")
        ratio: float = number(gt=0.0, le=2.0, default=1.5, doc="ratio doc")
        free: tuple[int, ...] = vector(None, gt=0, le=9, min_length=2, default=(1, 2), doc="free doc")
        any_len: tuple[float, ...] = vector(None, default=(0.5,))
        tags: tuple[str, ...] = vector(None, default=("a",))
        parts: tuple[Gains, ...] = vector(None, default=())
        name: str = text(default="arm", doc="name doc")
        mode: str = choice("fast", "slow", default="slow", doc="mode doc")
        flag: bool = False
        plain: float = 0.25  # no helper: no metadata, no bounds
        bare: tuple[float, ...] = ()  # no helper: any length >= 1, any finite number
        sets: Mapping[str, Gains] = dataclasses.field(default_factory=dict)

    return Demo, Gains


def _required():
    """Required fields of each kind (no default): what 'is missing' says they accept."""

    @dataclass(frozen=True)
    class Gains:
        kp: tuple[float, ...] = vector(2, gt=0.0, le=10.0)
        kd: float = number(ge=0.0, default=0.0)

    @dataclass(frozen=True)
    class Required:
        ratio: float = number(gt=0.0, le=2.0)
        count: int = number(ge=1, le=3)
        fixed: tuple[float, ...] = vector(3, ge=0.0)
        ints: tuple[int, ...] = vector(None, ge=0, le=4095, min_length=0)
        tags: tuple[str, ...] = vector(2)
        parts: tuple[Gains, ...] = vector(None)
        name: str = text()
        mode: str = choice("up", "down")
        flag: bool
        plain: float
        bare: tuple[float, ...]
        gains: Gains

    return Required


MINIMAL = {"count": 2, "fixed": [0, 0.5]}


def test_a_minimal_mapping_gets_every_declared_default():
    Demo, _ = _demo()
    d = build(Demo, MINIMAL)
    assert isinstance(d, Demo)
    assert (d.count, d.fixed, d.ratio, d.free) == (2, (0.0, 0.5), 1.5, (1, 2))
    assert (d.any_len, d.tags, d.parts, d.name, d.mode, d.flag) == ((0.5,), ("a",), (), "arm", "slow", False)
    assert type(d.count) is int and type(d.fixed[0]) is float and type(d.fixed) is tuple
    assert len(d.sets) == 0


def test_the_helpers_record_the_doc_and_which_fields_are_required():
    Demo, Gains = _demo()
    fields = {f.name: f for f in dataclasses.fields(Demo)}
    docs = {name: f.metadata.get("doc") for name, f in fields.items()}
    assert docs == {
        "count": "count doc",
        "fixed": "fixed doc",
        "ratio": "ratio doc",
        "free": "free doc",
        "any_len": "",
        "tags": "",
        "parts": "",
        "name": "name doc",
        "mode": "mode doc",
        "flag": None,
        "plain": None,
        "bare": None,
        "sets": None,
    }
    assert fields["count"].default is dataclasses.MISSING and fields["fixed"].default is dataclasses.MISSING
    assert dataclasses.fields(Gains)[0].metadata["doc"] == "kp doc"
    required = {f.name: f.metadata.get("doc") for f in dataclasses.fields(_required())}
    assert required == {
        "ratio": "",
        "count": "",
        "fixed": "",
        "ints": "",
        "tags": "",
        "parts": "",
        "name": "",
        "mode": "",
        "flag": None,
        "plain": None,
        "bare": None,
        "gains": None,
    }
    assert Demo(count=1, fixed=(0.0, 0.0)).ratio == 1.5  # the dataclass itself honours the defaults


def test_field_bounds_reads_what_the_helpers_declared():
    Demo, Gains = _demo()
    assert field_bounds(Demo, "count") == Bounds(ge=1, lt=4)
    assert field_bounds(Demo, "ratio") == Bounds(gt=0.0, le=2.0)
    assert field_bounds(Demo, "fixed") == Bounds(ge=-1.0, lt=1.0)
    assert field_bounds(Demo, "free") == Bounds(gt=0, le=9)
    assert field_bounds(Demo, "name") == Bounds() and field_bounds(Demo, "flag") == Bounds()
    assert field_bounds(Gains, "kp") == Bounds(gt=0.0, le=10.0)
    with pytest.raises(KeyError, match="Demo has no field 'nope'"):
        field_bounds(Demo, "nope")


@pytest.mark.parametrize(
    "changes, message",
    [
        # number(ge=1, lt=4) as int
        ({"count": 0}, "count = 0 is out of range; accepted: an integer >= 1 and < 4"),
        ({"count": 4}, "count = 4 is out of range; accepted: an integer >= 1 and < 4"),
        ({"count": 2.5}, "count = 2.5 is not an integer; accepted: an integer >= 1 and < 4"),
        ({"count": math.inf}, "count = inf is not an integer; accepted: an integer >= 1 and < 4"),
        ({"count": math.nan}, "count = nan is not an integer; accepted: an integer >= 1 and < 4"),
        ({"count": True}, "count = True has the wrong type (bool); accepted: an integer >= 1 and < 4"),
        ({"count": "2"}, "count = '2' has the wrong type (str); accepted: an integer >= 1 and < 4"),
        ({"count": None}, "count = None has the wrong type (null); accepted: an integer >= 1 and < 4"),
        # number(gt=0.0, le=2.0) as float
        ({"ratio": 0.0}, "ratio = 0.0 is out of range; accepted: a finite number > 0 and <= 2"),
        ({"ratio": up(2.0)}, f"ratio = {up(2.0)!r} is out of range; accepted: a finite number > 0 and <= 2"),
        ({"ratio": math.inf}, "ratio = inf is not finite; accepted: a finite number > 0 and <= 2"),
        ({"ratio": -math.inf}, "ratio = -inf is not finite; accepted: a finite number > 0 and <= 2"),
        ({"ratio": math.nan}, "ratio = nan is not finite; accepted: a finite number > 0 and <= 2"),
        ({"ratio": False}, "ratio = False has the wrong type (bool); accepted: a finite number > 0 and <= 2"),
        ({"ratio": [1]}, "ratio = [1] has the wrong type (list); accepted: a finite number > 0 and <= 2"),
        # vector(2, ge=-1.0, lt=1.0)
        (
            {"fixed": [0.0]},
            "fixed = [0.0] has the wrong length (1); "
            "accepted: a list of exactly 2 finite numbers >= -1 and < 1",
        ),
        (
            {"fixed": [0, 0, 0]},
            "fixed = [0, 0, 0] has the wrong length (3); "
            "accepted: a list of exactly 2 finite numbers >= -1 and < 1",
        ),
        (
            {"fixed": "ab"},
            "fixed = 'ab' has the wrong type (str); "
            "accepted: a list of exactly 2 finite numbers >= -1 and < 1",
        ),
        (
            {"fixed": None},
            "fixed = None has the wrong type (null); "
            "accepted: a list of exactly 2 finite numbers >= -1 and < 1",
        ),
        ({"fixed": [0.0, 1.0]}, "fixed[1] = 1.0 is out of range; accepted: a finite number >= -1 and < 1"),
        (
            {"fixed": [down(-1.0), 0.0]},
            f"fixed[0] = {down(-1.0)!r} is out of range; accepted: a finite number >= -1 and < 1",
        ),
        (
            {"fixed": [0.0, "x"]},
            "fixed[1] = 'x' has the wrong type (str); accepted: a finite number >= -1 and < 1",
        ),
        # vector(None, gt=0, le=9, min_length=2) of ints
        (
            {"free": [1]},
            "free = [1] has the wrong length (1); accepted: a list of at least 2 integers > 0 and <= 9",
        ),
        ({"free": [1, 0]}, "free[1] = 0 is out of range; accepted: an integer > 0 and <= 9"),
        ({"free": [1, 10]}, "free[1] = 10 is out of range; accepted: an integer > 0 and <= 9"),
        ({"free": [1, 1.5]}, "free[1] = 1.5 is not an integer; accepted: an integer > 0 and <= 9"),
        # vector(None): min_length 1 by default
        (
            {"any_len": []},
            "any_len = [] has the wrong length (0); accepted: a list of at least 1 finite numbers",
        ),
        ({"tags": []}, "tags = [] has the wrong length (0); accepted: a list of at least 1 strings"),
        ({"tags": ["a", 1]}, "tags[1] = 1 has the wrong type (int); accepted: a string"),
        ({"parts": "p"}, "parts = 'p' has the wrong type (str); accepted: a list of at least 1 mappings"),
        (
            {"parts": [{"kp": [1, 0]}]},
            "parts[0].kp[1] = 0 is out of range; accepted: a finite number > 0 and <= 10",
        ),
        ({"parts": [5]}, "parts[0] = 5 has the wrong type (int); accepted: a mapping with keys kp"),
        # text, choice, bool
        ({"name": 5}, "name = 5 has the wrong type (int); accepted: a string"),
        ({"mode": "medium"}, "mode = 'medium' is not one of the choices; accepted: one of 'fast', 'slow'"),
        ({"mode": 3}, "mode = 3 has the wrong type (int); accepted: one of 'fast', 'slow'"),
        ({"flag": "yes"}, "flag = 'yes' has the wrong type (str); accepted: true or false"),
        ({"flag": 1}, "flag = 1 has the wrong type (int); accepted: true or false"),
        ({"plain": "x"}, "plain = 'x' has the wrong type (str); accepted: a finite number"),
        ({"plain": math.inf}, "plain = inf is not finite; accepted: a finite number"),
        ({"bare": []}, "bare = [] has the wrong length (0); accepted: a list of at least 1 finite numbers"),
        ({"bare": [1, math.nan]}, "bare[1] = nan is not finite; accepted: a finite number"),
        # Mapping[str, dataclass]
        (
            {"sets": [1]},
            "sets = [1] has the wrong type (list); accepted: a non-empty mapping of name -> settings",
        ),
        (
            {"sets": {}},
            "sets = {} has the wrong type (dict); accepted: a non-empty mapping of name -> settings",
        ),
        ({"sets": {1: {"kp": [1, 1]}}}, "sets.1 = 1 has a non-string key; accepted: string keys"),
        (
            {"sets": {"a": {"kp": [1, 11]}}},
            "sets.a.kp[1] = 11 is out of range; accepted: a finite number > 0 and <= 10",
        ),
        ({"sets": {"a": {"kq": [1, 1]}}}, "sets.a.kq = [1, 1] is an unknown key; accepted: keys kp"),
        # keys
        (
            {"zz": 1},
            "zz = 1 is an unknown key; accepted: keys count, fixed, ratio, free, any_len, tags, parts, "
            "name, mode, flag, plain, bare, sets",
        ),
    ],
)
def test_every_kind_of_bad_value_is_named_with_what_is_accepted(changes, message):
    Demo, _ = _demo()
    assert _err(Demo, {**MINIMAL, **changes}) == message


@pytest.mark.parametrize(
    "changes, want",
    [
        ({"count": 1}, ("count", 1)),  # ge: on the bound
        ({"count": 3}, ("count", 3)),  # lt 4: one step inside
        ({"count": 2.0}, ("count", 2)),  # an integral float is an integer
        ({"ratio": up(0.0)}, ("ratio", up(0.0))),
        ({"ratio": 2}, ("ratio", 2.0)),  # le: on the bound; an int is a float
        ({"fixed": (-1.0, down(1.0))}, ("fixed", (-1.0, down(1.0)))),  # a tuple is a list too
        ({"free": [9, 1, 5, 7]}, ("free", (9, 1, 5, 7))),  # any length >= 2
        ({"tags": ["x", "y"]}, ("tags", ("x", "y"))),
        ({"name": ""}, ("name", "")),
        ({"mode": "fast"}, ("mode", "fast")),
        ({"flag": True}, ("flag", True)),
        ({"plain": -1e300}, ("plain", -1e300)),
        ({"plain": 7}, ("plain", 7.0)),
        ({"bare": [-1e300]}, ("bare", (-1e300,))),  # exactly the minimum length (1)
        ({"free": [3, 4]}, ("free", (3, 4))),  # exactly min_length (2)
        ({"any_len": [2]}, ("any_len", (2.0,))),  # exactly the default min_length (1)
    ],
)
def test_values_on_and_inside_the_bounds_are_accepted_and_converted(changes, want):
    Demo, _ = _demo()
    got = getattr(build(Demo, {**MINIMAL, **changes}), want[0])
    assert got == want[1] and type(got) is type(want[1])


def test_a_mapping_of_settings_is_built_and_read_only():
    Demo, Gains = _demo()
    d = build(Demo, {**MINIMAL, "sets": {"2N": {"kp": [1, 2]}, "5N": {"kp": [3, 10]}}})
    assert isinstance(d.sets, types.MappingProxyType)
    assert dict(d.sets) == {"2N": Gains(kp=(1.0, 2.0)), "5N": Gains(kp=(3.0, 10.0))}
    with pytest.raises(TypeError):
        d.sets["7N"] = Gains(kp=(1.0, 1.0))  # type: ignore[index]
    parts = build(Demo, {**MINIMAL, "parts": [{"kp": [1, 2]}, {"kp": [3, 4]}]}).parts
    assert parts == (Gains(kp=(1.0, 2.0)), Gains(kp=(3.0, 4.0)))


@pytest.mark.parametrize(
    "name, accepted",
    [
        ("ratio", "a finite number > 0 and <= 2"),
        ("count", "an integer >= 1 and <= 3"),
        ("fixed", "a list of exactly 3 finite numbers >= 0"),
        ("ints", "a list of at least 0 integers >= 0 and <= 4095"),
        ("tags", "a list of exactly 2 strings"),
        ("parts", "a list of at least 1 mappings"),
        ("name", "a string"),  # was "a finite number" (bus.yaml's channel) before the fix
        ("mode", "one of 'up', 'down'"),
        ("flag", "true or false"),
        ("plain", "a finite number"),
        ("bare", "a list of at least 1 finite numbers"),
        ("gains", "a mapping with keys kp, kd"),
    ],
)
def test_a_missing_key_says_what_it_accepts(name, accepted):
    Required = _required()
    full = {
        "ratio": 1.0,
        "count": 1,
        "fixed": [0, 0, 0],
        "ints": [],
        "tags": ["a", "b"],
        "parts": [{"kp": [1, 1]}],
        "name": "n",
        "mode": "up",
        "flag": False,
        "plain": -1e300,
        "bare": [1e300],
        "gains": {"kp": [1, 1]},
    }
    assert build(Required, full).ints == ()
    del full[name]
    with pytest.raises(ConfigError) as ei:
        build(Required, full)
    assert str(ei.value) == f"{name} is missing; accepted: {accepted}"
    assert (ei.value.path, ei.value.value) == (name, NO_VALUE)


def test_a_missing_key_of_a_nested_mapping_names_the_full_path():
    Required = _required()
    data = {"ratio": 1, "count": 1, "fixed": [0, 0, 0], "ints": [], "tags": ["a", "b"], "parts": [{}]}
    assert (
        _err(Required, data)
        == "parts[0].kp is missing; accepted: a list of exactly 2 finite numbers > 0 and <= 10"
    )


def test_a_value_that_is_not_a_mapping_lists_the_keys():
    Demo, _ = _demo()
    keys = "count, fixed, ratio, free, any_len, tags, parts, name, mode, flag, plain, bare, sets"
    assert _err(Demo, [1]) == f"<root> = [1] has the wrong type (list); accepted: a mapping with keys {keys}"
    assert (
        _err(Demo, None) == f"<root> = None has the wrong type (null); accepted: a mapping with keys {keys}"
    )


def test_an_unsupported_field_type_is_a_programming_error():
    @dataclass(frozen=True)
    class Odd:
        s: set[int]

    with pytest.raises(TypeError, match=r"schema: unsupported field type set\[int\] at s"):
        build(Odd, {"s": [1]})


def test_a_relation_error_keeps_its_path_at_the_top_and_is_prefixed_when_nested():
    @dataclass(frozen=True)
    class Pair:
        lo: float = number()
        hi: float = number()

        def __post_init__(self) -> None:
            if not self.lo < self.hi:
                raise ConfigError("hi", self.hi, f"a value > lo = {self.lo:g}", "is not above lo")

    @dataclass(frozen=True)
    class Outer:
        pair: Pair

    assert _err(Pair, {"lo": 1, "hi": 1}) == "hi = 1.0 is not above lo; accepted: a value > lo = 1"
    with pytest.raises(ConfigError) as ei:
        build(Outer, {"pair": {"lo": 2, "hi": 1}})
    e = ei.value
    assert (e.path, e.value, e.accepted, e.problem) == ("pair.hi", 1.0, "a value > lo = 2", "is not above lo")
    assert build(Outer, {"pair": {"lo": 1, "hi": 2}}).pair == Pair(1.0, 2.0)


# --- YAML reading ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text_, value",
    [
        ("1e2", 100.0),
        ("+1e2", 100.0),
        ("-2.5E+3", -2500.0),
        ("1.0e-8", 1e-8),
        ("1_000.5", 1000.5),
        (".5", 0.5),
        ("3.", 3.0),
        ("-.inf", -math.inf),
        (".Inf", math.inf),
        ("7", 7),
        ("1e", "1e"),
    ],
)
def test_yaml_numbers_read_as_yaml_1_2_does(text_, value):
    got = parse_yaml(f"v: {text_}")["v"]
    assert got == value and type(got) is type(value)
    assert math.isnan(parse_yaml("v: .nan")["v"])


def test_read_text_says_what_it_accepts_by_default(tmp_path: Path):
    p = tmp_path / "x.txt"
    with pytest.raises(ConfigError) as ei:
        read_text(p)
    assert (
        str(ei.value)
        == f"{p} cannot be read (No such file or directory); accepted: a readable UTF-8 text file"
    )
    with pytest.raises(ConfigError) as ei:
        read_text(tmp_path)
    assert str(ei.value) == f"{tmp_path} is a directory; accepted: a readable UTF-8 text file"
    p.write_bytes(b"ok\n\n\xc0")
    with pytest.raises(ConfigError) as ei:
        read_text(str(p))
    assert str(ei.value) == f"{p} is not UTF-8 at byte 4 (line 3: 0xc0); accepted: a readable UTF-8 text file"
    assert ei.value.value is NO_VALUE
    p.write_bytes(b"\n\xff")  # a newline as the very first byte counts
    with pytest.raises(ConfigError, match=r"is not UTF-8 at byte 1 \(line 2: 0xff\)"):
        read_text(p)
    p.write_bytes(b"a\xff\n\n")  # newlines after the bad byte do not
    with pytest.raises(ConfigError, match=r"is not UTF-8 at byte 1 \(line 1: 0xff\)"):
        read_text(p)


def test_a_yaml_error_is_one_line_with_line_and_column_counted_from_1():
    mark = yaml.Mark("f", 0, 2, 4, None, None)  # line 2, column 4 counted from 0
    assert (
        _yaml_problem(yaml.MarkedYAMLError(problem="bad thing", problem_mark=mark))
        == "bad thing at line 3, column 5"
    )
    e = yaml.MarkedYAMLError(context="while parsing", problem=None, problem_mark=mark)
    assert _yaml_problem(e) == "while parsing at line 3, column 5"
    assert _yaml_problem(yaml.MarkedYAMLError(problem="no mark")) == "no mark"
    assert _yaml_problem(yaml.YAMLError("one\n  two\tthree ")) == "one two three"


@pytest.mark.parametrize(
    "text_, message",
    [
        ("a: [1, 2\n", "is not YAML (expected ',' or ']', but got '<stream end>' at line 2, column 1)"),
        ("a: 1\n  b: 2\n", "is not YAML (mapping values are not allowed here at line 2, column 4)"),
        (
            "a: \x00\n",
            "is not YAML (unacceptable character #x0000: special characters are not allowed "
            'in "<unicode string>", position 3)',
        ),
        (
            "a: !!python/object:os.system x\n",
            "is not YAML (could not determine a constructor for the tag "
            "'tag:yaml.org,2002:python/object:os.system' at line 1, column 4)",
        ),
        ("[" * 800 + "]" * 800, "is not YAML (nested too deeply)"),  # past the recursion limit of 1000
        ("", "is empty"),
    ],
)
def test_a_file_that_is_not_yaml_gives_the_full_message(tmp_path: Path, text_, message):
    p = tmp_path / "robot.yaml"
    p.write_text(text_)
    with pytest.raises(ConfigError) as ei:
        load_yaml(p, RobotConfig)
    accepted = "a YAML mapping"
    if message == "is empty":
        accepted += (
            " with keys sample_time, links, nominal_inertia, torque_limits, joint_limits, workspace_limits"
        )
    assert str(ei.value) == f"{p} {message}; accepted: {accepted}"
    assert ei.value.path == str(p) and ei.value.value is NO_VALUE


def test_load_yaml_prefixes_the_file_name_to_the_key_path(tmp_path: Path):
    p = tmp_path / "ctl.yaml"
    Demo, _ = _demo()
    p.write_text("count: 9\nfixed: [0, 0]\n")
    with pytest.raises(ConfigError) as ei:
        load_yaml(str(p), Demo)
    e = ei.value
    assert str(e) == "ctl.yaml: count = 9 is out of range; accepted: an integer >= 1 and < 4"
    assert (e.path, e.value, e.accepted, e.problem) == (
        "ctl.yaml: count",
        9,
        "an integer >= 1 and < 4",
        "is out of range",
    )
    p.write_text("[1]\n")
    with pytest.raises(ConfigError) as ei:
        load_yaml(p, Demo)
    assert ei.value.path == "ctl.yaml"
    p.write_text("count: 3\nfixed: [0.5, -1]\n")
    assert load_yaml(p, Demo).fixed == (0.5, -1.0)


# --- Zenoh endpoints (the in-process side of test_cli's --connect checks) ----------------------


@pytest.mark.parametrize(
    "endpoint, problem",
    [
        ("127.0.0.1:7447", "is not of the form PROTOCOL/ADDRESS"),
        ("", "is not of the form PROTOCOL/ADDRESS"),
        ("tcp/127.0.0.1", "has no HOST:PORT address"),
        ("tcp/", "has no HOST:PORT address"),
        ("tcp/host-:7447", "has no HOST:PORT address"),
        ("tcp/:7447", "has no HOST:PORT address"),
        ("tcp/127.0.0.1:0", "has a port out of range (0)"),
        ("tcp/127.0.0.1:65536", "has a port out of range (65536)"),
        ("udp/[::1]:99999", "has a port out of range (99999)"),
        ("http/127.0.0.1:80", "has an unknown protocol ('http')"),
        ("TCP/127.0.0.1:80", "has an unknown protocol ('TCP')"),
        ("unixsock-stream/", "has no socket path"),
        ("unixsock-stream/  ", "has no socket path"),
        ("unixsock-stream/?x=1", "has no socket path"),
        ("unixsock-stream/#cfg", "has no socket path"),
        ("tcp/?iface=lo", "has no HOST:PORT address"),
    ],
)
def test_a_bad_endpoint_says_what_is_wrong(endpoint, problem):
    assert endpoint_problem(endpoint) == problem


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/127.0.0.1:7447",
        "tcp/127.0.0.1:1",
        "tcp/127.0.0.1:65535",
        "tcp/a:7447",
        "tcp/localhost:7447",
        "tcp/[::1]:7447",
        "tcp/[fe80::1%eth0]:7447",
        "tls/daemon.example.org:7447",
        "quic/10.0.0.2:7447",
        "udp/10.0.0.2:7447",
        "unixsock-stream/run/hpfc.sock",
        "unixsock-stream/a?b",
        "tcp/127.0.0.1:7447?iface=lo",
        "tcp/127.0.0.1:7447#so_sndbuf=65000",
        "tcp/127.0.0.1:7447?iface=lo#x=1",
    ],
)
def test_a_good_endpoint_has_no_problem(endpoint):
    assert endpoint_problem(endpoint) is None


# --- robot.py: relations between limits --------------------------------------------------------


@pytest.mark.parametrize("i", [0, 2])
def test_a_joint_range_must_not_be_empty(i):
    lower, upper = [-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]
    upper[i] = -1.0  # upper == lower
    with pytest.raises(ConfigError) as ei:
        build(JointLimitConfig, {"lower": lower, "upper": upper})
    assert (
        str(ei.value)
        == f"upper[{i}] = -1.0 is not above the lower limit; accepted: a value > lower[{i}] = -1"
    )
    upper[i] = up(-1.0)
    assert build(JointLimitConfig, {"lower": lower, "upper": upper}).upper[i] == up(-1.0)


def test_joint_limits_of_unequal_lengths_are_refused():
    with pytest.raises(ValueError, match="zip"):
        JointLimitConfig(lower=(-1.0, -1.0), upper=(1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="zip"):
        JointLimitConfig(lower=(-1.0, -1.0, -1.0), upper=(1.0, 1.0))


@pytest.mark.parametrize("name", ["x", "y", "phi"])
def test_a_workspace_range_must_not_be_empty(name):
    data = {"x": [-0.5, 0.5], "y": [-0.5, 0.5], "phi": [-0.5, 0.5]}
    data[name] = [0.25, 0.25]
    with pytest.raises(ConfigError) as ei:
        build(WorkspaceLimitConfig, data)
    assert str(ei.value) == f"{name}[1] = 0.25 is not above the minimum; accepted: a value > {name}[0] = 0.25"
    data[name] = [0.25, up(0.25)]
    assert getattr(build(WorkspaceLimitConfig, data), name) == (0.25, up(0.25))


def test_the_robot_file_names_a_bad_relation_with_its_full_path(tmp_path: Path):
    raw = parse_yaml((default_config_dir() / "robot.yaml").read_text())
    raw["workspace_limits"]["x"] = [0.61, 0.61]
    assert _err(RobotConfig, raw) == (
        "workspace_limits.x[1] = 0.61 is not above the minimum; accepted: a value > x[0] = 0.61"
    )


# --- controller.py --------------------------------------------------------------------------------

POLES = [-40.0, -41.0, -42.0, -43.0, -44.0, -45.0, -46.0, -47.0, -48.0]


@pytest.mark.parametrize(
    "index, value, path",
    [(1, -40.0, "poles[0:3]"), (5, -43.0, "poles[3:6]"), (8, -46.0, "poles[6:9]"), (7, -48.0, "poles[6:9]")],
)
def test_a_repeated_pole_names_the_joints_slice(index, value, path):
    poles = list(POLES)
    poles[index] = value
    j = int(path[6])
    trio = poles[j : j + 3]
    with pytest.raises(ConfigError) as ei:
        build(IdobConfig, {"poles": poles})
    assert (
        str(ei.value)
        == f"{path} = {trio!r} repeats a pole; accepted: three distinct negative poles per joint"
    )
    assert ei.value.value == trio


def test_the_same_poles_for_every_joint_are_fine_and_three_equal_poles_are_not():
    assert build(IdobConfig, {"poles": [-40.0, -41.0, -42.0] * 3}).poles == (-40.0, -41.0, -42.0) * 3
    with pytest.raises(ConfigError, match=r"^poles\[3:6\] = \[-5\.0, -5\.0, -5\.0\] repeats a pole"):
        build(IdobConfig, {"poles": [-1.0, -2.0, -3.0, -5.0, -5.0, -5.0, -6.0, -7.0, -8.0]})


def test_critical_damping_is_twice_the_square_root():
    assert critical_damping((4.0, 9.0, 16.0)) == (4.0, 6.0, 8.0)
    assert critical_damping((0.0, 0.25)) == (0.0, 1.0)
    assert critical_damping(()) == ()


# --- the package: where the files come from -------------------------------------------------------


def test_the_default_config_dir_is_the_checkouts_config(monkeypatch):
    monkeypatch.delenv("HPFC_CONFIG_DIR", raising=False)
    d = default_config_dir()
    assert d == Path(__file__).resolve().parents[2] / "config"  # tests/ and config/ are siblings
    assert {"controller.yaml", "robot.yaml", "service.yaml"} <= {p.name for p in d.glob("*.yaml")}
    monkeypatch.setenv("HPFC_CONFIG_DIR", "")  # empty: not set
    assert default_config_dir() == d


def test_an_explicit_path_wins_over_the_config_dir(monkeypatch, tmp_path: Path):
    robot_text = (default_config_dir() / "robot.yaml").read_text()
    ctl_text = (default_config_dir() / "controller.yaml").read_text()
    (tmp_path / "r.yaml").write_text(robot_text.replace("sample_time: 0.001", "sample_time: 0.002"))
    (tmp_path / "c.yaml").write_text(ctl_text.replace("t_ref: [1.0, 1.0, 1.0]", "t_ref: [2.0, 1.0, 1.0]"))
    monkeypatch.delenv("HPFC_CONFIG_DIR", raising=False)
    assert load_robot(tmp_path / "r.yaml").sample_time == 0.002
    assert load_controller(str(tmp_path / "c.yaml")).pfc.t_ref == (2.0, 1.0, 1.0)
    assert load_robot().sample_time == 0.001 and load_controller().pfc.t_ref == (1.0, 1.0, 1.0)
    # and without a path, the directory of $HPFC_CONFIG_DIR
    (tmp_path / "robot.yaml").write_text(robot_text.replace("sample_time: 0.001", "sample_time: 0.004"))
    monkeypatch.setenv("HPFC_CONFIG_DIR", str(tmp_path))
    assert load_robot().sample_time == 0.004
    assert isinstance(load_robot(), RobotConfig) and isinstance(
        load_controller(tmp_path / "c.yaml"), ControllerConfig
    )


# --- service.py -------------------------------------------------------------------------------------


def test_the_force_reference_must_stay_below_the_collision_force():
    with pytest.raises(ConfigError) as ei:
        build(SupervisorLimits, {"collision_force": 12.5, "max_force_reference": 12.5})
    assert str(ei.value) == (
        "max_force_reference = 12.5 would fault the loop on its own reference; "
        "accepted: a force below collision_force (12.5 N)"
    )
    assert build(
        SupervisorLimits, {"collision_force": 12.5, "max_force_reference": down(12.5)}
    ).max_force_reference == down(12.5)
    with pytest.raises(ConfigError, match=r"accepted: a force below collision_force \(5 N\)"):
        build(SupervisorLimits, {"collision_force": 5.0, "max_force_reference": 6.0})


@pytest.mark.parametrize(
    "endpoint",
    ["tcp/127.0.0.1:7447", "udp/h:1", "tls/h:1", "quic/h:1", "unixsock-stream/run/x.sock"],
)
def test_the_service_accepts_each_zenoh_protocol(endpoint):
    assert (
        build(ServiceConfig, {"zenoh_listen": ["tcp/127.0.0.1:7447", endpoint]}).zenoh_listen[1] == endpoint
    )


@pytest.mark.parametrize(
    ("endpoint", "problem"),
    [
        ("127.0.0.1:7447", "is not of the form PROTOCOL/ADDRESS"),
        ("http/h:80", "has an unknown protocol ('http')"),
        ("tcp/", "has no HOST:PORT address"),
        ("tcp/a b", "has no HOST:PORT address"),
        ("xtcp/h:1", "has an unknown protocol ('xtcp')"),
        ("tcp/127.0.0.1", "has no HOST:PORT address"),  # once accepted: Zenoh failed on open
        ("udp/h:99999", "has a port out of range (99999)"),
        ("tcp/h:0", "has a port out of range (0)"),
    ],
)
def test_the_service_refuses_a_listen_address_that_is_no_endpoint(endpoint, problem):
    """The same check as the CLI's --listen/--connect (schema.endpoint_problem)."""
    with pytest.raises(ConfigError) as ei:
        build(ServiceConfig, {"zenoh_listen": ["tcp/127.0.0.1:7447", endpoint]})
    assert str(ei.value) == f"zenoh_listen[1] = {endpoint!r} {problem}; accepted: {ENDPOINT_FORMS}"


def test_load_service_reads_the_given_file_or_the_config_dirs(monkeypatch, tmp_path: Path):
    p = tmp_path / "svc.yaml"
    p.write_text("controller: drac\nsupervisor: {overrun_limit: 9}\n")
    svc = load_service(p)
    assert (svc.controller, svc.supervisor.overrun_limit, svc.gain_set) == ("drac", 9, "2N")
    assert load_service(str(p)) == svc
    monkeypatch.delenv("HPFC_CONFIG_DIR", raising=False)
    assert load_service() == ServiceConfig()
    (tmp_path / "service.yaml").write_text("gain_set: 5N\n")
    monkeypatch.setenv("HPFC_CONFIG_DIR", str(tmp_path))
    assert load_service().gain_set == "5N"
    p.write_text("supervisor: {collision_force: -1}\n")
    with pytest.raises(ConfigError) as ei:
        load_service(p)
    assert str(ei.value) == (
        "svc.yaml: supervisor.collision_force = -1 is out of range; accepted: a finite number > 0 and <= 1000"
    )
