"""The JSON Schemas of the config files (config/schema/, hpfc_hil/config/schemas.py): the
shipped ones are what the generator makes now, every shipped config file validates, and
the schema and the loader (hpfc_base.schema.build) refuse the same bad inputs at the same
key and accept the same numbers, to the last float step at each bound."""

from __future__ import annotations

import copy
import dataclasses
import math
import typing
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from jsonschema import Draft202012Validator

from hpfc_base.json_schema import schema_text
from hpfc_base.schema import Bounds, ConfigError, _convert, build, parse_yaml
from hpfc_hil.config.schemas import SHIPPED_DIR, config_files, modeline, run_config_schema, schemas

CONFIG_DIR = SHIPPED_DIR.parent
KINDS = {c.name: c for c in config_files()}
SCHEMAS = schemas()
VALIDATORS = {name: Draft202012Validator(s) for name, s in SCHEMAS.items()}
REGENERATE = (
    "regenerate with `hpfc config schema --out config/schema` (or `python -m hpfc_hil.config.schemas`)"
)


def _shipped_config_files() -> list[tuple[str, str]]:
    """(kind, path relative to config/) of every shipped config file."""
    out = []
    for p in sorted(CONFIG_DIR.rglob("*.yaml")):
        rel = p.relative_to(CONFIG_DIR).as_posix()
        out += [(c.name, rel) for c in KINDS.values() if any(Path(rel).match(g) for g in c.files)]
    return out


def _data(rel: str) -> Any:
    return parse_yaml((CONFIG_DIR / rel).read_text(encoding="utf-8"))


def test_the_scenario_schemas_are_there_with_the_emulator_installed():
    assert set(KINDS) == {
        "robot",
        "controller",
        "bus",
        "service",
        "plant_profile",
        "experiment",
        "emulator_scenario",
        "calibration",
    }


def test_the_shipped_schemas_are_what_the_generator_makes_now():
    shipped = {p.name for p in SHIPPED_DIR.glob("*.schema.json")}
    wanted = {c.schema_file for c in KINDS.values()}
    assert shipped == wanted, (
        f"config/schema/ has {sorted(shipped)}, the generator makes {sorted(wanted)}; {REGENERATE}"
    )
    for c in KINDS.values():
        text = (SHIPPED_DIR / c.schema_file).read_text(encoding="utf-8")
        assert text == schema_text(SCHEMAS[c.name]), f"config/schema/{c.schema_file} is stale; {REGENERATE}"


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_each_schema_is_a_valid_draft_2020_12_schema(name):
    assert SCHEMAS[name]["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    Draft202012Validator.check_schema(SCHEMAS[name])


def test_every_yaml_file_in_config_has_exactly_one_schema():
    files = [p.relative_to(CONFIG_DIR).as_posix() for p in sorted(CONFIG_DIR.rglob("*.yaml"))]
    kinds = _shipped_config_files()
    for rel in files:
        mine = [k for k, r in kinds if r == rel]
        assert len(mine) == 1, f"{rel} matches the schemas {mine}; accepted: exactly one (ConfigFile.files)"


@pytest.mark.parametrize("kind, rel", _shipped_config_files())
def test_every_shipped_config_file_validates_against_its_schema(kind, rel):
    data = _data(rel)
    errors = [e.message for e in VALIDATORS[kind].iter_errors(data)]
    assert errors == []
    build(KINDS[kind].cls, data)  # and the loader takes it


@pytest.mark.parametrize(
    "rel, line",
    [
        ("bus.yaml", "# yaml-language-server: $schema=schema/bus.schema.json"),
        ("robot.yaml", "# yaml-language-server: $schema=schema/robot.schema.json"),
        ("scenarios/iv_c.yaml", "# yaml-language-server: $schema=../schema/experiment.schema.json"),
        (
            "scenarios/faults_example.yaml",
            "# yaml-language-server: $schema=../schema/emulator_scenario.schema.json",
        ),
    ],
)
def test_the_modeline_points_from_the_file_to_its_schema(rel, line):
    assert modeline(rel) == line
    target = line.split("$schema=")[1]
    assert ((CONFIG_DIR / rel).parent / target).resolve().is_file()


@pytest.mark.parametrize("kind, rel", _shipped_config_files())
def test_a_modeline_in_a_shipped_file_names_its_own_schema(kind, rel):
    lines = [
        ln
        for ln in (CONFIG_DIR / rel).read_text(encoding="utf-8").splitlines()
        if "yaml-language-server" in ln
    ]
    assert lines in ([], [modeline(rel)])
    if lines:
        assert (CONFIG_DIR / rel).read_text(encoding="utf-8").splitlines()[0] == modeline(rel)


def test_run_config_schema_writes_the_shipped_files(tmp_path, capsys):
    assert run_config_schema(tmp_path / "out") == 0
    printed = capsys.readouterr().out.split()
    written = sorted(tmp_path.joinpath("out").iterdir())
    assert sorted(str(p) for p in written) == sorted(ln for ln in printed if ln.endswith(".schema.json"))
    for p in written:
        assert p.read_text(encoding="utf-8") == (SHIPPED_DIR / p.name).read_text(encoding="utf-8")


def test_run_config_schema_names_a_directory_it_cannot_write(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert run_config_schema(blocker) == 3
    assert f"cannot write {blocker}" in capsys.readouterr().err


def test_run_config_schema_defaults_to_the_config_dirs_schema_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("HPFC_CONFIG_DIR", str(tmp_path))
    assert run_config_schema(None) == 0
    assert sorted(p.name for p in (tmp_path / "schema").iterdir()) == sorted(
        c.schema_file for c in KINDS.values()
    )


# --- bad inputs: the loader and the schema refuse each, at the same key --------------------------

DELETE = object()


def _changed(data: Any, path: tuple, value: Any) -> Any:
    out = copy.deepcopy(data)
    node = out
    for k in path[:-1]:
        node = node[k]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


def _key_path(parts) -> str:
    """``("drives", 1, "node_id")`` -> ``drives[1].node_id`` (the loader's spelling)."""
    out = ""
    for k in parts:
        out = f"{out}[{k}]" if isinstance(k, int) else (f"{out}.{k}" if out else k)
    return out


#: (kind, file, key path, bad value or DELETE, what is wrong); the key is new for "unknown key"
BAD = [
    ("robot", "robot.yaml", ("sample_time",), 0.0, "out of range (> 0)"),
    ("robot", "robot.yaml", ("links", "masses", 1), 100.5, "out of range"),
    ("robot", "robot.yaml", ("links", "lengths"), [0.2, 0.2], "vector length"),
    ("robot", "robot.yaml", ("torque_limits", 0), "big", "wrong type"),
    ("robot", "robot.yaml", ("links", "extra"), 1.0, "unknown key"),
    ("robot", "robot.yaml", ("joint_limits",), DELETE, "missing key"),
    ("controller", "controller.yaml", ("pfc", "coincidence_points"), 4, "out of range"),
    ("controller", "controller.yaml", ("pfc", "coincidence_points"), 2.5, "not an integer"),
    ("controller", "controller.yaml", ("force", "damping_ratio"), 1.0, "out of range (< 1)"),
    ("controller", "controller.yaml", ("ik", "anchor"), "nearest", "wrong choice"),
    ("controller", "controller.yaml", ("idob", "poles"), [-40.0] * 8, "vector length"),
    ("controller", "controller.yaml", ("hpfc", "gain_sets"), {}, "empty mapping"),
    ("controller", "controller.yaml", ("pfc", "extra"), 1, "unknown key"),
    ("controller", "controller.yaml", ("ik", "elbow"), DELETE, "missing key"),
    ("bus", "bus.yaml", ("interface",), "pcan", "wrong choice"),
    ("bus", "bus.yaml", ("bitrate",), 9_999, "out of range"),
    ("bus", "bus.yaml", ("drives", 1, "node_id"), 0, "out of range"),
    ("bus", "bus.yaml", ("sync_cob_id",), True, "bool is not a number"),
    ("bus", "bus.yaml", ("drives",), "q1 q2 q3", "wrong type"),
    ("bus", "bus.yaml", ("load_cell", "gain"), 1.0, "unknown key"),
    ("bus", "bus.yaml", ("drives", 0, "gear_ratio"), DELETE, "missing key"),
    ("service", "service.yaml", ("controller",), "pid", "wrong choice"),
    ("service", "service.yaml", ("realtime", "read_timeout_us"), 951, "out of range"),
    ("service", "service.yaml", ("supervisor", "quick_stop_damping"), [1.0, 2.0], "vector length"),
    ("service", "service.yaml", ("supervisor", "quick_stop_damping", 1), -0.5, "out of range"),
    ("service", "service.yaml", ("realtime", "lock_memory"), "yes", "wrong type"),
    ("service", "service.yaml", ("zenoh",), "local", "unknown key"),
    # every key of service.yaml has a default: no missing key there
    ("experiment", "scenarios/iv_b.yaml", ("timing", "duration"), 0.0, "out of range"),
    ("experiment", "scenarios/iv_b.yaml", ("runs",), [], "vector length"),
    ("experiment", "scenarios/iv_b.yaml", ("runs", 0, "controller"), "pid", "wrong choice"),
    ("experiment", "scenarios/iv_d.yaml", ("runs", 1, "t_ref"), [1.0, 1.0], "vector length"),
    ("experiment", "scenarios/iv_b.yaml", ("plant", "stiffness"), 1e6, "unknown key"),
    ("experiment", "scenarios/iv_b.yaml", ("runs", 0, "fx"), DELETE, "missing key"),
    ("experiment", "scenarios/iv_c.yaml", ("name",), DELETE, "missing key"),
    (
        "emulator_scenario",
        "scenarios/faults_example.yaml",
        ("faults", "drop", 0, "node"),
        128,
        "out of range",
    ),
    ("emulator_scenario", "scenarios/faults_example.yaml", ("faults", "drop_rate"), 1.5, "out of range"),
    ("emulator_scenario", "scenarios/faults_example.yaml", ("pushes", 0, "frame"), "body", "wrong choice"),
    (
        "emulator_scenario",
        "scenarios/faults_example.yaml",
        ("pushes", 0, "force"),
        [0, 1, 2],
        "vector length",
    ),
    ("emulator_scenario", "scenarios/faults_example.yaml", ("faults", "jitter"), 1, "unknown key"),
    ("emulator_scenario", "scenarios/faults_example.yaml", ("pushes", 0, "link"), DELETE, "missing key"),
    ("plant_profile", "profiles/steel-mount.yaml", ("joints",), "elastic", "wrong choice"),
    ("plant_profile", "profiles/paper-fit.yaml", ("coulomb",), [0.1, 0.2], "vector length"),
    ("plant_profile", "profiles/soft.yaml", ("contact_stiffness",), -1.0, "out of range"),
    ("plant_profile", "profiles/soft.yaml", ("gear",), 1.0, "unknown key"),
    ("calibration", "calibration/paper_iv_b.yaml", ("optimiser", "sampler"), "nelder-mead", "wrong choice"),
    (
        "calibration",
        "calibration/paper_iv_b.yaml",
        ("reference", "metrics", 0, "metric"),
        "peak",
        "wrong choice",
    ),
    ("calibration", "calibration/paper_iv_b.yaml", ("scenario",), DELETE, "missing key"),
    ("calibration", "calibration/paper_iv_b.yaml", ("optimiser", "trials"), 0, "out of range"),
]


def test_each_kind_of_config_file_has_at_least_two_bad_inputs():
    for kind in KINDS:
        assert sum(1 for b in BAD if b[0] == kind) >= 2, kind


@pytest.mark.parametrize(
    "kind, rel, path, value, what", BAD, ids=[f"{b[1]}:{_key_path(b[2])}:{b[4]}" for b in BAD]
)
def test_the_loader_and_the_schema_refuse_a_bad_input_at_the_same_key(kind, rel, path, value, what):
    data = _changed(_data(rel), path, value)
    with pytest.raises(ConfigError) as ei:
        build(KINDS[kind].cls, data)
    assert ei.value.path == _key_path(path)
    errors = list(VALIDATORS[kind].iter_errors(data))
    assert errors, f"the schema accepts {_key_path(path)} = {value!r} ({what})"
    # a bad value: the schema's error is at its key; an unknown or a missing key: at the
    # mapping that has it (or should), and its message names the key
    at_key = what not in ("unknown key", "missing key")
    want = path if at_key else path[:-1]
    assert {tuple(e.absolute_path) for e in errors} == {want}, [e.message for e in errors]
    if not at_key:
        assert all(repr(path[-1]) in e.message for e in errors), [e.message for e in errors]


# --- the numbers: the schema's bounds are the loader's -----------------------------------------


@dataclasses.dataclass(frozen=True)
class NumberField:
    """A number() field, or the elements of a vector() field, of a config class."""

    cls: type
    name: str
    tp: type  # int or float (of the scalar, or of each element)
    bounds: Bounds
    vector: bool

    @property
    def key(self) -> str:
        return f"{self.cls.__name__}.{self.name}" + ("[i]" if self.vector else "")

    def loader_accepts(self, v: Any) -> bool:
        md = {"bounds": self.bounds}
        try:
            _convert(self.name, v, self.tp, md)
        except ConfigError:
            return False
        return True


def _classes() -> list[type]:
    """Every config dataclass reachable from the kinds of file, once each."""
    seen: list[type] = []

    def walk(tp: Any) -> None:
        if dataclasses.is_dataclass(tp):
            if tp in seen:
                return
            seen.append(tp)
            for t in typing.get_type_hints(tp).values():
                walk(t)
        for a in typing.get_args(tp):
            walk(a)

    for c in KINDS.values():
        walk(c.cls)
    return seen


def _number_fields() -> list[NumberField]:
    out = []
    for cls in _classes():
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            is_vec = typing.get_origin(tp) is tuple
            elem = typing.get_args(tp)[0] if is_vec else tp
            if elem in (int, float):
                out.append(NumberField(cls, f.name, elem, f.metadata.get("bounds", Bounds()), is_vec))
    return out


NUMBER_FIELDS = _number_fields()


def _leaf_schema(nf: NumberField) -> dict[str, Any]:
    """The shipped schema of the field (of one element of a vector field)."""
    for name, s in SCHEMAS.items():
        if KINDS[name].cls is nf.cls:
            props = s["properties"]
            break
    else:
        props = next(
            s["$defs"][nf.cls.__name__] for s in SCHEMAS.values() if nf.cls.__name__ in s.get("$defs", {})
        )["properties"]
    leaf = props[nf.name]
    return leaf["items"] if nf.vector else leaf


LEAF_VALIDATORS = {nf.key: Draft202012Validator(_leaf_schema(nf)) for nf in NUMBER_FIELDS}


def test_there_are_number_fields_of_every_kind_of_file():
    assert len(NUMBER_FIELDS) > 80
    assert {nf.tp for nf in NUMBER_FIELDS} == {int, float}


def _edges(nf: NumberField) -> list[tuple[float, bool]]:
    """(value, accepted) at each bound and one step (a float step; 1 for an integer)
    inside and outside it."""
    b = nf.bounds
    if nf.tp is int:
        assert all(float(x).is_integer() for x in (b.ge, b.gt, b.le, b.lt) if x is not None), nf.key

        def up(x: float) -> float:
            return int(x) + 1

        def down(x: float) -> float:
            return int(x) - 1
    else:

        def up(x: float) -> float:
            return math.nextafter(x, math.inf)

        def down(x: float) -> float:
            return math.nextafter(x, -math.inf)

    out = []
    if b.ge is not None:
        out += [(b.ge, True), (up(b.ge), True), (down(b.ge), False)]
    if b.gt is not None:
        out += [(b.gt, False), (up(b.gt), True), (down(b.gt), False)]
    if b.le is not None:
        out += [(b.le, True), (down(b.le), True), (up(b.le), False)]
    if b.lt is not None:
        out += [(b.lt, False), (down(b.lt), True), (up(b.lt), False)]
    # "accepted" as the edge says, and within the other bounds too
    return [(int(v) if nf.tp is int else v, ok and b.contains(v)) for v, ok in out]


@pytest.mark.parametrize("nf", NUMBER_FIELDS, ids=[nf.key for nf in NUMBER_FIELDS])
def test_at_each_bound_the_schema_and_the_loader_agree(nf):
    edges = _edges(nf)
    assert edges, f"{nf.key} has no bounds"
    for v, accepted in edges:
        assert nf.loader_accepts(v) is accepted, (nf.key, v)
        assert LEAF_VALIDATORS[nf.key].is_valid(v) is accepted, (nf.key, v)


@pytest.mark.parametrize("nf", NUMBER_FIELDS, ids=[nf.key for nf in NUMBER_FIELDS])
def test_both_refuse_infinity_and_a_bool_and_a_string(nf):
    for v in (math.inf, -math.inf, True, "1"):
        assert not nf.loader_accepts(v), (nf.key, v)
        assert not LEAF_VALIDATORS[nf.key].is_valid(v), (nf.key, v)


def test_nan_only_the_loader_refuses_json_has_no_nan():
    """The known gap: a YAML ``.nan`` passes every JSON Schema bound (NaN compares false)."""
    nf = next(nf for nf in NUMBER_FIELDS if nf.tp is float)
    assert not nf.loader_accepts(math.nan)
    assert LEAF_VALIDATORS[nf.key].is_valid(math.nan)


def _near_bounds(nf: NumberField) -> st.SearchStrategy:
    b = nf.bounds
    ends = [x for x in (b.ge, b.gt, b.le, b.lt) if x is not None]
    near = st.builds(
        lambda x, k: (
            float(x) + k if abs(k) >= 1 else math.nextafter(float(x), math.inf if k > 0 else -math.inf)
        ),
        st.sampled_from(ends),
        st.sampled_from([-2, -1, -0.5, 0.5, 1, 2]),
    )
    return st.one_of(
        near,
        st.sampled_from(ends),
        st.floats(allow_nan=False, allow_infinity=False),
        st.integers(min_value=-(2**40), max_value=2**40),
        st.integers(min_value=-(2**40), max_value=2**40).map(float),
    )


@given(data=st.data())
def test_for_any_finite_number_the_schema_and_the_loader_agree(data):
    nf = data.draw(st.sampled_from(NUMBER_FIELDS), label="field")
    v = data.draw(_near_bounds(nf), label="value")
    assert LEAF_VALIDATORS[nf.key].is_valid(v) is nf.loader_accepts(v), (nf.key, v)
