"""Config loading: the shipped files load; every kind of bad input gives one clear error
that names the key path, the value and what is accepted."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import yaml

from hpfc_base.schema import NO_VALUE, Bounds, field_bounds, parse_yaml, read_text
from hpfc_hil.config import (
    ConfigError,
    ControllerConfig,
    RobotConfig,
    build,
    default_config_dir,
    load_controller,
    load_yaml,
)
from hpfc_hil.config.controller import PfcConfig


def raw(name: str) -> dict:
    return parse_yaml((default_config_dir() / name).read_text())


def test_shipped_files_carry_the_papers_numbers(robot, ctrl_cfg):
    assert robot.sample_time == 0.001
    assert robot.links.lengths == (0.2, 0.2, 0.2)
    assert robot.nominal_inertia == (2.6683, 1.6772, 0.8155)
    assert robot.torque_limits == (20.736, 20.736, 12.672)
    assert ctrl_cfg.idob.poles == tuple(float(p) for p in range(-40, -49, -1))
    assert ctrl_cfg.pfc.coincidence_points == 3 and ctrl_cfg.pfc.t_ref == (1.0, 1.0, 1.0)
    assert ctrl_cfg.ik.weights == (100.0, 100.0, 10.0) and ctrl_cfg.ik.damping_bias == 1e-8
    assert ctrl_cfg.force.gain_per_newton == 10.0
    assert ctrl_cfg.force.lowpass_time_constant == 0.05
    h2, h5 = ctrl_cfg.hpfc.gain_sets["2N"], ctrl_cfg.hpfc.gain_sets["5N"]
    assert h2.k_phf == (40.0,) * 3 and h5.k_phf == (20.0,) * 3
    assert h2.k_dhx == pytest.approx((2 * math.sqrt(30),) * 3)
    d2, d5 = ctrl_cfg.drac.gain_sets["2N"], ctrl_cfg.drac.gain_sets["5N"]
    assert d2.k_px == (15.0,) * 3 and d5.k_px == (30.0,) * 3
    assert d2.k_dx == pytest.approx((2 * math.sqrt(15),) * 3)
    assert d5.k_dx == pytest.approx((2 * math.sqrt(30),) * 3)


def test_yaml_scientific_notation_reads_as_float():
    assert parse_yaml("[1e2, 1.0e-8, -2.5E+3]") == [100.0, 1e-8, -2500.0]


def _err(cls, data) -> ConfigError:
    with pytest.raises(ConfigError) as ei:
        build(cls, data)
    return ei.value


def _mutate(name: str, path: list, value=None, delete: bool = False) -> dict:
    data = copy.deepcopy(raw(name))
    node = data
    for k in path[:-1]:
        node = node[k]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


def test_unknown_key_names_it_and_lists_the_accepted_keys():
    e = _err(ControllerConfig, _mutate("controller.yaml", ["pfc", "tref"], [1, 1, 1]))
    assert e.path == "pfc.tref"
    assert "unknown key" in str(e) and "coincidence_points, t_ref" in str(e)


def test_missing_key():
    e = _err(RobotConfig, _mutate("robot.yaml", ["torque_limits"], delete=True))
    assert e.path == "torque_limits" and "is missing" in str(e)
    assert "list of exactly 3" in e.accepted


def test_wrong_type():
    e = _err(ControllerConfig, _mutate("controller.yaml", ["pfc", "t_ref", 1], "fast"))
    assert e.path == "pfc.t_ref[1]" and e.value == "fast"
    assert "wrong type (str)" in str(e) and "finite number" in e.accepted


def test_bool_is_not_a_number():
    e = _err(RobotConfig, _mutate("robot.yaml", ["sample_time"], True))
    assert e.path == "sample_time" and "wrong type (bool)" in str(e)


def test_non_finite():
    e = _err(RobotConfig, _mutate("robot.yaml", ["nominal_inertia", 2], float("nan")))
    assert e.path == "nominal_inertia[2]" and "not finite" in str(e)
    e = _err(ControllerConfig, _mutate("controller.yaml", ["ik", "damping_bias"], float("inf")))
    assert e.path == "ik.damping_bias" and "not finite" in str(e)


def test_out_of_range_names_the_range():
    e = _err(RobotConfig, _mutate("robot.yaml", ["torque_limits", 0], -20.7))
    assert e.path == "torque_limits[0]" and e.value == -20.7
    assert "out of range" in str(e) and "> 0" in e.accepted
    e = _err(ControllerConfig, _mutate("controller.yaml", ["idob", "poles", 4], 3.0))
    assert e.path == "idob.poles[4]" and "< 0" in e.accepted


def test_wrong_vector_length():
    e = _err(RobotConfig, _mutate("robot.yaml", ["links", "lengths"], [0.2, 0.2]))
    assert e.path == "links.lengths" and "wrong length (2)" in str(e)
    assert "exactly 3" in e.accepted


def test_wrong_integer():
    e = _err(ControllerConfig, _mutate("controller.yaml", ["pfc", "coincidence_points"], 2.5))
    assert e.path == "pfc.coincidence_points" and "not an integer" in str(e)
    e = _err(ControllerConfig, _mutate("controller.yaml", ["pfc", "coincidence_points"], 4))
    assert "out of range" in str(e) and "<= 3" in e.accepted


def test_choice():
    e = _err(ControllerConfig, _mutate("controller.yaml", ["ik", "elbow"], "sideways"))
    assert e.path == "ik.elbow" and "'up', 'down'" in e.accepted


def test_relations_between_fields():
    e = _err(RobotConfig, _mutate("robot.yaml", ["joint_limits", "upper", 1], -3.0))
    assert e.path == "joint_limits.upper[1]" and "lower[1]" in e.accepted
    e = _err(ControllerConfig, _mutate("controller.yaml", ["idob", "poles", 1], -40.0))
    assert e.path.startswith("idob.poles") and "distinct" in e.accepted


def test_gain_set_must_be_a_mapping():
    e = _err(ControllerConfig, _mutate("controller.yaml", ["hpfc", "gain_sets"], [1, 2]))
    assert e.path == "hpfc.gain_sets" and "mapping" in e.accepted


def test_file_errors_name_the_file(tmp_path: Path):
    with pytest.raises(ConfigError, match="cannot be read"):
        load_yaml(tmp_path / "absent.yaml", RobotConfig)
    bad = tmp_path / "robot.yaml"
    bad.write_text("sample_time: [1, 2\n")
    with pytest.raises(ConfigError, match=r"robot.yaml is not YAML \(.* at line 2, column 1\)"):
        load_yaml(bad, RobotConfig)
    bad.write_text(yaml.safe_dump({**raw("robot.yaml"), "sample_time": 0.5}))
    with pytest.raises(ConfigError) as ei:
        load_yaml(bad, RobotConfig)
    assert str(ei.value).startswith("robot.yaml: sample_time = 0.5 is out of range")


def test_loaded_config_is_frozen(robot):
    with pytest.raises(AttributeError):
        robot.sample_time = 0.002  # type: ignore[misc]


def test_env_var_selects_config_dir(monkeypatch, tmp_path: Path):
    (tmp_path / "controller.yaml").write_text((default_config_dir() / "controller.yaml").read_text())
    monkeypatch.setenv("HPFC_CONFIG_DIR", str(tmp_path))
    assert default_config_dir() == tmp_path
    assert load_controller().pfc.t_ref == (1.0, 1.0, 1.0)


# --- files that are not readable UTF-8 YAML: one ConfigError naming the file, no traceback ---


@pytest.mark.parametrize(
    "data, offset, line",
    [
        (b"\xff", 0, 1),  # the first byte
        (b"sample_time: 0.001 # caf\xe9\n", 24, 1),  # latin-1
        (b"a: 1\nb: 2\n\xc3\x28\n", 10, 3),  # a broken 2-byte sequence
        (b"x: \xe2\x82\n", 3, 1),  # a truncated 3-byte sequence
        (b"\xef\xbb\xbfa: 1\n\xed\xa0\x80", 8, 2),  # BOM is fine; a surrogate is not UTF-8
    ],
)
def test_a_file_that_is_not_utf8_names_the_byte(tmp_path: Path, data, offset, line):
    p = tmp_path / "robot.yaml"
    p.write_bytes(data)
    with pytest.raises(ConfigError) as ei:
        load_yaml(p, RobotConfig)
    e = ei.value
    assert e.path == str(p) and e.value is NO_VALUE
    assert str(e) == (
        f"{p} is not UTF-8 at byte {offset} (line {line}: 0x{data[offset]:02x}); "
        "accepted: a readable UTF-8 YAML file"
    )


def test_utf8_text_with_a_bom_and_non_ascii_comments_loads(tmp_path: Path):
    p = tmp_path / "robot.yaml"
    text = (default_config_dir() / "robot.yaml").read_text()
    p.write_bytes(b"\xef\xbb\xbf" + f"# τ_limit, μ, é\n{text}".encode())
    assert load_yaml(p, RobotConfig).sample_time == 0.001


def test_a_missing_file_or_a_directory_names_it(tmp_path: Path):
    with pytest.raises(ConfigError) as ei:
        load_yaml(tmp_path / "absent.yaml", RobotConfig)
    assert str(ei.value) == (
        f"{tmp_path / 'absent.yaml'} cannot be read (No such file or directory); "
        "accepted: a readable UTF-8 YAML file"
    )
    with pytest.raises(ConfigError) as ei:
        load_yaml(tmp_path, RobotConfig)
    assert str(ei.value) == f"{tmp_path} is a directory; accepted: a readable UTF-8 YAML file"


@pytest.mark.parametrize(
    "text, problem",
    [
        ("a: [1, 2\n", "is not YAML (expected ',' or ']', but got '<stream end>' at line 2, column 1)"),
        ("a: 1\n b: 2\n", "is not YAML (mapping values are not allowed here at line 2, column 3)"),
        ("a: \x00\n", "is not YAML (unacceptable character #x0000: special characters are not allowed"),
        ("a: !!python/object:os.system x\n", "is not YAML (could not determine a constructor"),
        ("[" * 5000 + "]" * 5000, "is not YAML (nested too deeply)"),
        ("", "is empty; accepted: a YAML mapping with keys sample_time, links"),
        ("# only a comment\n", "is empty"),
    ],
)
def test_a_file_that_is_not_yaml_names_it(tmp_path: Path, text, problem):
    p = tmp_path / "robot.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_yaml(p, RobotConfig)
    assert str(ei.value).startswith(f"{p} {problem}")


def test_a_yaml_file_that_is_not_a_mapping_names_the_file(tmp_path: Path):
    p = tmp_path / "robot.yaml"
    p.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError) as ei:
        load_yaml(p, RobotConfig)
    assert str(ei.value).startswith("robot.yaml = [1, 2] has the wrong type (list); accepted: a mapping")


def test_read_text_names_what_is_accepted(tmp_path: Path):
    p = tmp_path / "z.json5"
    p.write_bytes(b"{}\n")
    assert read_text(p) == "{}\n"
    p.write_bytes(b"{\x80}")
    with pytest.raises(ConfigError, match=r"z.json5 is not UTF-8 at byte 1 .*; accepted: a Zenoh file$"):
        read_text(p, "a Zenoh file")


def test_an_error_about_a_whole_file_shows_no_value():
    assert str(ConfigError("f.yaml", NO_VALUE, "x", "is odd")) == "f.yaml is odd; accepted: x"
    assert str(ConfigError("k", None, "x", "is missing")) == "k = None is missing; accepted: x"


def test_field_bounds_are_the_declared_ones():
    assert field_bounds(PfcConfig, "t_ref") == Bounds(ge=0.01, le=60.0)
    with pytest.raises(KeyError):
        field_bounds(PfcConfig, "nope")


def test_an_impact_force_at_or_below_the_touch_threshold_is_refused_naming_both():
    """The approach speed is derived from impact_force: one the reflex cannot tell from a
    touch would leave the law standing still; refused at load, naming the threshold."""
    e = _err(ControllerConfig, _mutate("controller.yaml", ["force", "impact_force"], 0.05))
    assert e.path == "force.impact_force"
    assert "touch threshold (0.1 N" in str(e) and "is too small" in str(e)
    ok = _mutate("controller.yaml", ["force", "impact_force"], 0.5)
    assert build(ControllerConfig, ok).force.impact_force == 0.5
