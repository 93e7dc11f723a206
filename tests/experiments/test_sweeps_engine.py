"""The two sweep tools on the evaluation engine: a case's result is the same run in this
process or in a worker process (each run is seeded and builds its own plant), and each
tool's table has its rows in the order of the sweep, one a case, whatever order the
workers finish in; an engine that cannot be reached is one line on stderr and exit 10.

Tiny cases only: 0.3 s of force control per contact case, a 1.5 s scenario through the
CAN stack per inertia case."""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from drivers.bus_config import load_bus
from hpfc_hil.config import load_controller, load_robot
from hpfc_hil.errors import EXIT_CLUSTER, EXIT_OK
from hpfc_hil.experiments.contact_sweep import Outcome, run_case, table_row
from hpfc_hil.experiments.engine import Engine, EngineError, EngineSpec
from hpfc_hil.experiments.metrics import RunMetrics
from hpfc_hil.experiments.progress import Progress
from hpfc_hil.experiments.reproduce import RunResult, run_one_task
from hpfc_hil.experiments.scenario import load_experiment
from hpfc_hil.paper import q0_reference
from sim_bus.plant_profiles import load_profile, plant_options

TOOLS = Path(__file__).resolve().parents[2] / "tools"

TINY_SCENARIO = """\
name: tiny
timing: {duration: 1.5, force_from: 0.5, window: [1.0, 1.5]}
short: {duration: 1.5, force_from: 0.5, window: [1.0, 1.5]}
plant: {profile: soft}
runs:
  - {label: hpfc-2N, controller: hpfc, fx: 2.0, gain_set: 2N}
"""

CONTACT_ARGS = [
    "--profile", "soft", "--rigid", "1e3", "1e4", "--flexible", "--damping", "0", "--fx", "2",
    "--seconds", "0.3", "--controllers", "hpfc",
]  # fmt: skip
STIFFNESS = (1e3, 1e4)  #: the cases of CONTACT_ARGS, in its order
SCALES = (1.0, 0.5)  #: inertia cases, in the order given


def _tool(name: str) -> ModuleType:
    """``tools/<name>.py`` imported as a module (the tools are scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(f"_tool_{name}", TOOLS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _table_rows(out: str) -> list[str]:
    """The body rows of the Markdown table in ``out`` (not its head or rule)."""
    rows = [line for line in out.splitlines() if line.startswith("| ") and not line.startswith("|---")]
    return rows[1:]


def _both_engines(fn, tasks: list[tuple]) -> tuple[list, list, list[int]]:
    """``fn`` over ``tasks`` in this process and on 2 worker processes; the second's
    finishing order."""
    with Engine(EngineSpec(jobs=1)) as here:
        inline = here.map(fn, tasks)
    finished: list[int] = []
    with Engine(EngineSpec(jobs=2)) as pool:
        pooled = pool.map(fn, tasks, lambda i, _r: finished.append(i))
    return inline, pooled, finished


@pytest.fixture(scope="module")
def configs():
    return load_robot(), load_controller(), load_bus()


@pytest.fixture
def tiny_scenario(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.yaml"
    p.write_text(TINY_SCENARIO)
    return p


@pytest.mark.slow
def test_contact_cases_are_the_same_in_a_worker_process_and_the_tool_prints_them_in_order(configs, capsys):
    robot, cfg, bus = configs
    counts = tuple(d.counts_per_rad for d in bus.drives)
    q0 = q0_reference(robot, cfg.ik.elbow)
    base = plant_options("soft", reference_pose=q0, mount_x=load_profile("soft").mount_x)
    plants = [dataclasses.replace(base, contact_stiffness=k, contact_damping=0.0) for k in STIFFNESS]
    tasks = [(robot, cfg, "hpfc", None, opts, 2.0, 0.3, counts) for opts in plants]

    inline, pooled, finished = _both_engines(run_case, tasks)

    assert repr(inline) == repr(pooled)  # repr: a NaN (no settling in 0.3 s) equals itself
    assert sorted(finished) == [0, 1]
    assert inline[0].peak != inline[1].peak  # two different contacts, not one run twice

    assert _tool("contact_stiffness_sweep").main([*CONTACT_ARGS, "--jobs", "2"]) == EXIT_OK
    rows = _table_rows(capsys.readouterr().out)
    assert rows == [
        table_row("rigid", k, 0.0, 2.0, "hpfc", o) for k, o in zip(STIFFNESS, inline, strict=True)
    ]


@pytest.mark.slow
def test_inertia_cases_are_the_same_in_a_worker_process_and_the_tool_prints_them_in_order(
    configs, tiny_scenario, capsys
):
    robot, cfg, bus = configs
    exp = load_experiment(tiny_scenario)
    run = exp.runs[0]
    scaled = [dataclasses.replace(exp, plant=dataclasses.replace(exp.plant, inertia_scale=s)) for s in SCALES]
    tasks = [(e, run, robot, cfg, bus, False, None) for e in scaled]

    inline, pooled, finished = _both_engines(run_one_task, tasks)

    assert sorted(finished) == [0, 1]
    for a, b in zip(inline, pooled, strict=True):
        assert repr(a.metrics) == repr(b.metrics)
        for f in dataclasses.fields(a.trace):
            np.testing.assert_array_equal(getattr(a.trace, f.name), getattr(b.trace, f.name), err_msg=f.name)
    assert not np.array_equal(inline[0].trace.q, inline[1].trace.q)  # two plants, not one run twice

    tool = _tool("inertia_sweep")
    argv = ["--scenario", str(tiny_scenario), "--scales", "0.01", *map(str, SCALES), "--jobs", "2"]
    assert tool.main(argv) == EXIT_OK
    rows = _table_rows(capsys.readouterr().out)
    assert len(rows) == 1 + len(SCALES)
    assert rows[0].startswith("| 0.01 | hpfc-2N | not possible: ")  # no task: the links alone exceed it
    for row, scale, r in zip(rows[1:], SCALES, inline, strict=True):
        cells = [c.strip() for c in row.strip("|").split("|")]
        m = r.metrics
        assert cells[:7] == [
            f"{scale:g}",
            "hpfc-2N",
            f"{m.max_force_N:.2f}",
            "none" if np.isnan(m.contact_ms) else f"{m.contact_ms:.0f}",
            str(m.contact_losses),
            f"{m.mean_force_error_N:.4f}",
            f"{m.rms_y_mm:.2f}",
        ]


@pytest.mark.parametrize(
    ("name", "argv"),
    [("contact_stiffness_sweep", CONTACT_ARGS), ("inertia_sweep", ["--scales", "1.0"])],
)
def test_an_engine_that_cannot_be_reached_is_one_line_on_stderr_and_exit_10(
    name, argv, tiny_scenario, monkeypatch, capsys
):
    tool = _tool(name)

    def unreachable(spec: EngineSpec) -> Engine:
        raise EngineError(f"cluster {spec.cluster}: unreachable (OSError: refused)")

    monkeypatch.setattr(tool, "Engine", unreachable)
    if name == "inertia_sweep":
        argv = [*argv, "--scenario", str(tiny_scenario)]
    assert tool.main([*argv, "--cluster", "tcp://127.0.0.1:1"]) == EXIT_CLUSTER
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"{name}: cluster tcp://127.0.0.1:1: unreachable (OSError: refused)"]


def test_the_tools_read_jobs_as_a_whole_number_of_1_or_more(capsys):
    for name in ("contact_stiffness_sweep", "inertia_sweep"):
        with pytest.raises(SystemExit) as exc:
            _tool(name).parser().parse_args(["--jobs", "0"])
        assert exc.value.code == 2
        assert "--jobs = '0'; accepted: a whole number >= 1" in capsys.readouterr().err


class _ReverseEngine:
    """An engine whose runs finish last first: ``results[i]`` for task i, without running
    anything."""

    def __init__(self, results: list):
        self.results = results
        self.tasks: list[tuple] = []

    def map(self, fn, tasks, done=None):
        self.tasks = list(tasks)
        for i in reversed(range(len(tasks))):
            done(i, self.results[i])
        return list(self.results)


def test_a_row_is_printed_once_it_and_every_row_before_it_are_in(capsys):
    contact = _tool("contact_stiffness_sweep")
    outcomes = [Outcome(float(i), i, 0.0, 2.0, 0.1, 0.2) for i in range(3)]
    rows = [(("rigid", 1e3 * 10**i, 0.0, 2.0, "hpfc"), ("task", i)) for i in range(3)]
    engine = _ReverseEngine(outcomes)
    with Progress(3, "test", mode="off") as pr:
        contact.sweep(engine, rows, pr)
    assert engine.tasks == [("task", 0), ("task", 1), ("task", 2)]
    assert _table_rows("| head |\n" + capsys.readouterr().out) == [
        table_row(*cells, o) for (cells, _), o in zip(rows, outcomes, strict=True)
    ]

    inertia = _tool("inertia_sweep")
    results = [
        dataclasses.replace(r, metrics=dataclasses.replace(r.metrics, max_force_N=float(i)))
        for i, r in enumerate([_fake_result()] * 2)
    ]
    rows = [(1.0, "a", ("task", 0)), (0.01, "b", "too small"), (0.5, "c", ("task", 1))]
    engine = _ReverseEngine(results)
    with Progress(3, "test", mode="off") as pr:
        inertia.sweep(engine, rows, pr)
    assert engine.tasks == [("task", 0), ("task", 1)]
    printed = _table_rows("| head |\n" + capsys.readouterr().out)
    assert [r.split("|")[1:4] for r in printed] == [
        [" 1 ", " a ", " 0.00 "],
        [" 0.01 ", " b ", " not possible: too small "],
        [" 0.5 ", " c ", " 1.00 "],
    ]


def _fake_result() -> RunResult:
    m = RunMetrics(0.0, float("nan"), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), 0.0, 0)
    return RunResult("x", None, m, (1.0, 1.0, 1.0), None, 0.0, None)  # type: ignore[arg-type]
