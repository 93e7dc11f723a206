"""The JSON Schemas of the config files (``config/schema/*.schema.json``), generated from
the config dataclasses by :mod:`hpfc_base.json_schema`, for editors (the YAML language
server) and other tools. ``hpfc config schema`` writes them; a test keeps the shipped ones
equal to what this module makes.

Each config file names its schema in a first-line modeline, relative to the file:
``# yaml-language-server: $schema=schema/bus.schema.json`` (in ``config/scenarios/``:
``$schema=../schema/experiment.schema.json``).
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hpfc_base.json_schema import SCHEMA_SUFFIX, dataclass_schema, write_schema_files
from hpfc_base.paths import default_config_dir
from hpfc_hil.errors import EXIT_CONFIG, EXIT_OK

log = logging.getLogger(__name__)

#: ``config/schema`` of the source checkout: where the shipped schemas are
SHIPPED_DIR = Path(__file__).resolve().parents[2] / "config" / "schema"


@dataclass(frozen=True)
class ConfigFile:
    """One kind of config file: its schema's name, the dataclass it loads into, and the
    files of that kind (globs relative to the config dir)."""

    name: str
    cls: type
    files: tuple[str, ...]
    title: str

    @property
    def schema_file(self) -> str:
        return f"{self.name}{SCHEMA_SUFFIX}"


def config_files() -> tuple[ConfigFile, ...]:
    """Every kind of config file. The two scenario kinds need the emulator extra
    (pybullet, imported by :mod:`sim_bus.scenario`); without it they are left out, with a
    warning."""
    from drivers.bus_config import BusConfig  # noqa: PLC0415 - the lower layers, at call time
    from hpfc_base.robot import RobotConfig  # noqa: PLC0415
    from hpfc_hil.config.controller import ControllerConfig  # noqa: PLC0415
    from hpfc_hil.config.service import ServiceConfig  # noqa: PLC0415

    out = [
        ConfigFile("robot", RobotConfig, ("robot.yaml",), "robot.yaml: geometry, masses, limits, T_s"),
        ConfigFile(
            "controller",
            ControllerConfig,
            ("controller.yaml",),
            "controller.yaml: IDOB, PFC, IK, force, gains",
        ),
        ConfigFile("bus", BusConfig, ("bus.yaml",), "bus.yaml: CAN bus, node ids, PDO layout, scaling"),
        ConfigFile("service", ServiceConfig, ("service.yaml",), "service.yaml: what hpfc daemon reads"),
    ]
    from sim_bus.plant_profiles import PlantProfile  # noqa: PLC0415 - no PyBullet at import

    out.append(
        ConfigFile(
            "plant_profile",
            PlantProfile,
            ("profiles/*.yaml",),
            "an emulator profile (sim_bus/plant_profiles.py): the plant's physics",
        )
    )
    try:
        from hpfc_hil.calibration.spec import CalibrationSpec  # noqa: PLC0415
        from hpfc_hil.experiments.scenario import ExperimentCfg  # noqa: PLC0415
        from sim_bus.scenario import EmulatorScenario  # noqa: PLC0415
    except ImportError as e:
        log.warning("no schemas of the scenario files: they need the emulator extra (%s)", e)
    else:
        out += [
            ConfigFile(
                "experiment",
                ExperimentCfg,
                ("scenarios/iv_*.yaml",),
                "an experiment scenario (hpfc reproduce): runs, timing, plant",
            ),
            ConfigFile(
                "emulator_scenario",
                EmulatorScenario,
                ("scenarios/faults_example.yaml",),
                "an emulator scenario (hpfc sim --scenario): faults and pushes",
            ),
            ConfigFile(
                "calibration",
                CalibrationSpec,
                ("calibration/*.yaml",),
                "a calibration spec (hpfc calibrate): parameters, bounds, reference, optimiser",
            ),
        ]
    return tuple(out)


def schemas() -> dict[str, dict[str, Any]]:
    """Schema name (``bus``; the file is ``bus.schema.json``) -> JSON Schema."""
    return {c.name: dataclass_schema(c.cls, title=c.title) for c in config_files()}


def write_schemas(out_dir: Path) -> list[Path]:
    """Write every schema to ``out_dir/NAME.schema.json``; return the paths."""
    return write_schema_files(schemas(), out_dir)


def modeline(config_file: str, schema_dir: str = "schema") -> str:
    """The first line that points the YAML language server at the schema of
    ``config_file`` (a path relative to the config dir, e.g. ``scenarios/iv_b.yaml``)."""
    for c in config_files():
        if any(Path(config_file).match(g) for g in c.files):
            up = "../" * (len(Path(config_file).parts) - 1)
            return f"# yaml-language-server: $schema={up}{schema_dir}/{c.schema_file}"
    raise KeyError(f"no schema for {config_file!r}")  # programming error


def run_config_schema(out_dir: Path | None) -> int:
    """``hpfc config schema [--out DIR]``: write the schemas to ``DIR`` (default: ``schema/``
    in the config dir, i.e. ``config/schema`` of the checkout or ``$HPFC_CONFIG_DIR/schema``)
    and print each path written. Returns the exit code: 0, or 3 (the config exit code) if
    the directory cannot be written. (Not to stdout: importing pybullet, which the scenario
    classes need, prints a line there.)"""
    target = out_dir if out_dir is not None else default_config_dir() / "schema"
    try:
        paths = write_schemas(target)
    except OSError as e:
        print(f"hpfc config schema: cannot write {target}: {e.strerror or e}", file=sys.stderr)
        return EXIT_CONFIG
    for p in paths:
        print(p)
    return EXIT_OK


if __name__ == "__main__":  # python -m hpfc_hil.config.schemas [DIR]
    logging.basicConfig(level=logging.INFO)
    raise SystemExit(run_config_schema(Path(sys.argv[1]) if len(sys.argv) > 1 else SHIPPED_DIR))
