"""``hpfc calibrate``: a fit gets known parameters back, resumes, is the same on a local
Dask cluster, and refuses bad specs with one clear line; the direct loop it fits on gives
the bus's figures; the paper spec's targets are the paper's."""

from __future__ import annotations

import json
import multiprocessing
import socket
from pathlib import Path

import numpy as np
import pytest
import yaml

from drivers.bus_config import load_bus
from hpfc_hil.calibration.evaluate import Configs, run_task
from hpfc_hil.calibration.spec import load_spec
from hpfc_hil.cli import main
from hpfc_hil.errors import EXIT_CLUSTER, EXIT_CONFIG, EXIT_OK, EXIT_USAGE
from hpfc_hil.experiments.paper import PAPER
from hpfc_hil.experiments.scenario import load_experiment
from sim_bus.plant_profiles import load_profile, with_values

pytestmark = pytest.mark.slow

#: the plant the reference is made on: soft, with a contact and a mount distance the fit
#: is not told
TRUTH = {"contact_stiffness": 1800.0, "mount_x": 0.530}
RUNS = ("proposed-2N", "drac-2N")
SECONDS = 1.5


@pytest.fixture(scope="module")
def cfgs(robot, ctrl_cfg) -> Configs:
    return Configs(robot, ctrl_cfg, load_bus())


@pytest.fixture(scope="module")
def truth_figures(cfgs) -> dict[str, dict[str, float]]:
    """The figures of the two runs on the true plant (what a user would have measured)."""
    exp = load_experiment("iv_b")
    prof = with_values(load_profile("soft"), TRUTH)
    runs = {r.label: r for r in exp.runs}
    return {
        label: dict(run_task(runs[label], prof, cfgs, SECONDS, (1.0, 1.5), "direct").metrics)
        for label in RUNS
    }


def _spec(tmp_path: Path, truth_figures, trials: int = 60, **changes) -> Path:
    metrics = [
        {"run": label, "metric": m, "target": truth_figures[label][m], "relative": 0.05}
        for label in RUNS
        for m in ("max_force_N", "contact_ms")
    ]
    spec = {
        "name": "known-plant",
        "scenario": "iv_b",
        "base_profile": "soft",
        "simulation": {"seconds": SECONDS, "window": [1.0, 1.5], "loop": "direct"},
        "parameters": {
            # started well away from the truth (1800 N/m, 0.530 m)
            "contact_stiffness": {"low": 300.0, "high": 6000.0, "log": True, "start": 700.0},
            "mount_x": {"low": 0.505, "high": 0.56, "start": 0.545},
        },
        "reference": {"metrics": metrics},
        "optimiser": {"sampler": "cmaes", "trials": trials, "seed": 3, "population": 6, "sigma0": 0.3},
    }
    for k, v in changes.items():
        spec[k] = v
    p = tmp_path / "spec.yaml"
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    return p


def _calibrate(tmp_path: Path, spec: Path, *extra: str, out: str = "out") -> int:
    return main(
        [
            "calibrate",
            str(spec),
            "--out",
            str(tmp_path / out),
            "--profile-out",
            str(tmp_path / out / "profile.yaml"),
            "--no-progress",
            *extra,
        ]
    )


def test_a_fit_gets_known_parameters_back(tmp_path, truth_figures, capsys):
    """Reference figures made on a plant of chosen values; the fit, started elsewhere,
    finds the values again, writes a profile that loads by path, a residual table, σ of
    each value, and a figure."""
    assert _calibrate(tmp_path, _spec(tmp_path, truth_figures), "--jobs", "2") == EXIT_OK
    out = capsys.readouterr().out
    assert "| proposed-2N max_force_N |" in out and "| mount_x |" in out
    prof = load_profile(tmp_path / "out" / "profile.yaml")
    assert prof.contact_stiffness == pytest.approx(TRUTH["contact_stiffness"], rel=0.10)
    assert prof.mount_x == pytest.approx(TRUTH["mount_x"], abs=0.002)
    assert prof.joints == "rigid" and prof.inertia_scale == load_profile("soft").inertia_scale  # base kept
    fit = json.loads((tmp_path / "out" / "fit.json").read_text())
    assert fit["trials"] == 60 and fit["cost"] < 1.0
    assert all(0 < s < float("inf") for s in fit["sigma"].values())
    # one σ of the stiffness covers the truth within a few σ: the σ means something
    assert (
        abs(prof.contact_stiffness - TRUTH["contact_stiffness"]) < 5 * fit["sigma"]["contact_stiffness"] + 50
    )
    assert set(prof.uncertainty) == {"contact_stiffness", "mount_x"}
    assert (tmp_path / "out" / "fit.png").stat().st_size > 10_000
    assert "| **cost** |" in (tmp_path / "out" / "residuals.md").read_text()


def test_a_stopped_fit_resumes_and_a_seed_gives_the_same_fit(tmp_path, truth_figures):
    """12 trials, then the same study to 18: 6 more, and the same best as 18 trials at
    once (CMA-ES's state comes back from the storage)."""
    spec = _spec(tmp_path, truth_figures, trials=18)
    assert _calibrate(tmp_path, spec, "--trials", "12", "--no-uncertainty", "--jobs", "1", out="a") == EXIT_OK
    assert _calibrate(tmp_path, spec, "--no-uncertainty", "--jobs", "2", out="a") == EXIT_OK
    resumed = json.loads((tmp_path / "a" / "fit.json").read_text())
    assert (resumed["trials"], resumed["new_trials"]) == (18, 6)
    assert _calibrate(tmp_path, spec, "--no-uncertainty", "--jobs", "2", out="b") == EXIT_OK
    at_once = json.loads((tmp_path / "b" / "fit.json").read_text())
    assert resumed["values"] == at_once["values"] and resumed["cost"] == at_once["cost"]


@pytest.fixture
def dask_cluster():
    """A real local Dask cluster: a scheduler on loopback and two worker processes; closed
    (its processes ended) at teardown."""
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    )
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close(timeout=30)
        for p in multiprocessing.active_children():
            p.kill()
            p.join(10)
        assert not multiprocessing.active_children()


def test_the_fit_through_a_local_dask_cluster_is_the_local_one(tmp_path, truth_figures, dask_cluster):
    spec = _spec(tmp_path, truth_figures, trials=12)
    assert _calibrate(tmp_path, spec, "--no-uncertainty", "--jobs", "2", out="local") == EXIT_OK
    assert _calibrate(tmp_path, spec, "--no-uncertainty", "--cluster", dask_cluster, out="dask") == EXIT_OK
    local = json.loads((tmp_path / "local" / "fit.json").read_text())
    dask = json.loads((tmp_path / "dask" / "fit.json").read_text())
    assert dask["engine"] == f"Dask cluster at {dask_cluster}"
    assert dask["values"] == local["values"] and dask["runs"] == local["runs"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"parameters": {"stiffness": {"low": 1.0, "high": 2.0}}}, "stiffness"),
        ({"parameters": {"mount_x": {"low": 0.55, "high": 0.52}}}, "parameters.mount_x.high"),
        ({"parameters": {"coulomb.4": {"low": 0.1, "high": 0.2}}}, "coulomb.4"),
        ({"parameters": {"inertia_scale": {"low": 0.5, "high": 20.0}}}, "parameters.inertia_scale.high"),
        (
            {
                "reference": {
                    "metrics": [{"run": "nobody", "metric": "max_force_N", "target": 1, "relative": 0.1}]
                }
            },
            "nobody",
        ),
        ({"reference": {"metrics": [{"run": "drac-2N", "metric": "max_force_N", "target": 1}]}}, "tolerance"),
    ],
)
def test_a_bad_spec_is_one_line_and_exit_3(tmp_path, truth_figures, capsys, change, words):
    assert _calibrate(tmp_path, _spec(tmp_path, truth_figures, **change)) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert words in err and "accepted" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out" / "profile.yaml").exists()


def test_an_unreachable_cluster_is_exit_10(tmp_path, truth_figures, capsys):
    address = f"tcp://127.0.0.1:{_free_port()}"
    assert _calibrate(tmp_path, _spec(tmp_path, truth_figures), "--cluster", address) == EXIT_CLUSTER
    err = capsys.readouterr().err
    assert f"cluster {address}: unreachable" in err and "Traceback" not in err
    assert not (tmp_path / "out" / "profile.yaml").exists()


def test_the_direct_loop_gives_the_bus_figures(cfgs):
    """The fast path the fit runs on and the whole CAN stack: the same figures."""
    exp = load_experiment("iv_b")
    prof = load_profile("paper-fit")
    for run in (exp.runs[0], exp.runs[2]):
        direct = run_task(run, prof, cfgs, SECONDS, (1.0, 1.5), "direct").metrics
        bus = run_task(run, prof, cfgs, SECONDS, (1.0, 1.5), "bus").metrics
        assert direct == pytest.approx(bus, rel=1e-9, abs=1e-9)


def test_the_paper_spec_fits_table_iv_b_to_the_paper_numbers():
    cal = load_spec("paper_iv_b")
    assert cal.spec.name == "paper-fit" and cal.experiment.name == "iv_b"
    runs = {r.label: r for r in cal.experiment.runs}
    seen = set()
    for m in cal.spec.reference.metrics:
        if m.metric == "contact_losses":
            continue
        assert m.target == getattr(PAPER[runs[m.run].paper], m.metric)
        seen.add((m.run, m.metric))
    assert len(seen) == 18  # 6 runs × (max force, time to contact, mean error)
    assert {r.force_law for r in cal.runs if r.controller == "proposed"} == {"constant"}  # the paper's K_f


def test_a_fit_to_a_recorded_run_gets_the_plant_back(tmp_path, cfgs, capsys):
    """(b) a recording: the force and x of one run on the true plant, written as the
    reproduction's CSV; the fit on its trajectory finds the contact and the mount again."""
    from hpfc_hil.calibration.evaluate import simulate  # noqa: PLC0415
    from hpfc_hil.experiments.reproduce import write_csv  # noqa: PLC0415

    run = {r.label: r for r in load_experiment("iv_b").runs}["proposed-2N"]
    truth = with_values(load_profile("soft"), TRUTH)
    write_csv(tmp_path / "rec.csv", simulate(run, truth, cfgs, SECONDS))
    spec = {
        "name": "recorded",
        "scenario": "iv_b",
        "base_profile": "soft",
        "simulation": {"seconds": SECONDS, "window": [1.0, 1.5]},
        "parameters": {
            "contact_stiffness": {"low": 300.0, "high": 6000.0, "log": True, "start": 700.0},
            "mount_x": {"low": 0.505, "high": 0.56, "start": 0.545},
        },
        "reference": {
            "recordings": [
                {
                    "run": "proposed-2N",
                    "file": "rec.csv",
                    "columns": ["F_filt", "x"],
                    "tolerance": [1.0, 0.005],
                }
            ]
        },
        "optimiser": {"sampler": "cmaes", "trials": 120, "seed": 1, "population": 8, "sigma0": 0.3},
    }
    p = tmp_path / "spec.yaml"
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    assert _calibrate(tmp_path, p, "--jobs", "2", "--no-uncertainty") == EXIT_OK
    assert "| proposed-2N F_filt (recording) |" in capsys.readouterr().out
    prof = load_profile(tmp_path / "out" / "profile.yaml")
    assert prof.contact_stiffness == pytest.approx(TRUTH["contact_stiffness"], rel=0.10)
    assert prof.mount_x == pytest.approx(TRUTH["mount_x"], abs=0.002)


def test_a_profile_that_cannot_be_written_is_one_line_and_the_fit_is_kept(tmp_path, truth_figures, capsys):
    """A --profile-out under a file (as an installed config dir that is not writable):
    exit 2 naming it; the study stays, so the same command with a good path fits nothing
    again."""
    spec = _spec(tmp_path, truth_figures, trials=6)
    (tmp_path / "a-file").write_text("")
    bad = ["calibrate", str(spec), "--out", str(tmp_path / "out"), "--no-progress", "--no-uncertainty"]
    assert main([*bad, "--profile-out", str(tmp_path / "a-file" / "p.yaml")]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "cannot write" in err and "Traceback" not in err and len(err.strip().splitlines()) == 2
    assert main([*bad, "--profile-out", str(tmp_path / "p.yaml")]) == EXIT_OK
    fit = json.loads((tmp_path / "out" / "fit.json").read_text())
    assert (fit["trials"], fit["new_trials"]) == (6, 0)
    assert load_profile(tmp_path / "p.yaml").contact_stiffness > 0


def test_an_mcap_recording_reads_as_its_csv(tmp_path, robot, cfgs):
    """The project's MCAP of a run (made from its CSV as `hpfc dashboard --mcap` makes it
    from telemetry) gives the CSV's columns, to float32, with force control where the CSV
    has it; the raw force, which telemetry does not carry, is refused by name."""
    from hpfc_hil.calibration.evaluate import simulate  # noqa: PLC0415
    from hpfc_hil.calibration.recordings import RecordingError, read_recording  # noqa: PLC0415
    from hpfc_hil.dashboard.offline import to_mcap  # noqa: PLC0415
    from hpfc_hil.experiments.reproduce import write_csv  # noqa: PLC0415

    run = {r.label: r for r in load_experiment("iv_b").runs}["drac-2N"]
    write_csv(tmp_path / "rec.csv", simulate(run, load_profile("soft"), cfgs, 0.5))
    to_mcap(tmp_path / "rec.csv", tmp_path / "rec.mcap", robot)
    cols = ("F_filt", "x", "tau2")
    csv, mcap = read_recording(tmp_path / "rec.csv", cols), read_recording(tmp_path / "rec.mcap", cols)
    assert len(mcap["t"]) == len(csv["t"]) == 500
    for c in ("t", *cols):
        assert mcap[c] == pytest.approx(csv[c], rel=1e-6, abs=1e-6), c
    assert np.array_equal(mcap["mode"] == 2, csv["mode"] == 2)
    with pytest.raises(RecordingError, match="no column 'F'"):
        read_recording(tmp_path / "rec.mcap", ("F",))


def test_a_study_made_under_another_spec_is_not_resumed(tmp_path, truth_figures, capsys):
    """The same name and storage, another target: exit 2 naming both fingerprints; the
    stored trials are left as they were."""
    import optuna  # noqa: PLC0415

    spec = _spec(tmp_path, truth_figures, trials=6)
    assert _calibrate(tmp_path, spec, "--no-uncertainty") == EXIT_OK
    text = spec.read_text()
    spec.write_text(text.replace("relative: 0.05", "relative: 0.1", 1))
    capsys.readouterr()
    assert _calibrate(tmp_path, spec, "--no-uncertainty") == EXIT_USAGE
    err = capsys.readouterr().err
    assert "made under another spec" in err and "Traceback" not in err
    study = optuna.load_study(study_name="known-plant", storage=f"sqlite:///{tmp_path / 'out' / 'study.db'}")
    assert len(study.trials) == 6
