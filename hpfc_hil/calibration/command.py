"""``hpfc calibrate SPEC``: fit the emulator to reference measurements and write a
profile (docs/calibration.md)."""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
from pathlib import Path

from hpfc_base.schema import ConfigError
from hpfc_hil.errors import EXIT_CLUSTER, EXIT_CONFIG, EXIT_OK, EXIT_USAGE, HpfcError

log = logging.getLogger(__name__)

HELP = (
    "fit emulator parameters to reference measurements (a spec: config/calibration/*.yaml) "
    "and write a profile"
)


def add_parser(sub, positive_int, no_progress_help: str) -> None:
    c = sub.add_parser(
        "calibrate",
        help=HELP,
        description=HELP + ". Seeded and resumable (an Optuna study in --storage); the runs of each "
        "candidate go to a local process pool, or with --cluster to a Dask scheduler.",
    )
    c.add_argument("spec", help="a spec name in config/calibration/ (paper_iv_b) or a path to its YAML")
    c.add_argument(
        "--trials",
        type=positive_int("--trials", 100000),
        default=None,
        help="trials in all (default: the spec's)",
    )
    c.add_argument(
        "--jobs",
        type=positive_int("--jobs", 256),
        default=None,
        help="local worker processes (default: one per CPU)",
    )
    c.add_argument(
        "--cluster",
        default=None,
        help="a Dask scheduler's address (tcp://HOST:8786): run the evaluations there",
    )
    c.add_argument(
        "--out",
        type=Path,
        default=None,
        help="fit.json, residuals.md, fit.png (default: runs/calibrate/NAME)",
    )
    c.add_argument(
        "--profile-out",
        type=Path,
        default=None,
        help="the profile written (default: profiles/NAME.yaml in the config dir, loadable by name)",
    )
    c.add_argument(
        "--storage",
        default=None,
        help="the Optuna storage URL of the study (default: sqlite:///OUT/study.db): the same one resumes it",
    )
    c.add_argument(
        "--fresh", action="store_true", help="delete the study in the default storage and start again"
    )
    c.add_argument(
        "--no-uncertainty", action="store_true", help="skip the Gauss-Newton σ (2 evaluations a parameter)"
    )
    c.add_argument("--no-progress", action="store_true", help=no_progress_help)


def _error(code: int, text: str) -> HpfcError:
    """The error that ends ``hpfc calibrate`` with ``code`` (printed by the CLI's guard)."""
    return HpfcError(code, f"hpfc calibrate: {text}")


def run(args: argparse.Namespace, robot, cfg, bus_path: Path | None) -> int:
    """``hpfc calibrate``: the spec and flags checked, the fit run (resumed when its study
    exists), then the profile and the reports written. Errors: :class:`HpfcError`."""
    from drivers.bus_config import load_bus  # noqa: PLC0415 - PyBullet loads only here
    from hpfc_hil.calibration.evaluate import Configs  # noqa: PLC0415
    from hpfc_hil.calibration.fit import whole_batches  # noqa: PLC0415
    from hpfc_hil.calibration.spec import load_spec  # noqa: PLC0415
    from hpfc_hil.experiments.engine import Engine, EngineError, EngineSpec  # noqa: PLC0415
    from sim_bus.plant_profiles import profile_dirs  # noqa: PLC0415

    try:
        cal = load_spec(args.spec)
        bus = load_bus(bus_path)
    except ConfigError as e:
        raise _error(EXIT_CONFIG, f"config error: {e}") from None
    out = _checked_out(args, cal)
    try:
        engine = Engine(EngineSpec(args.jobs, args.cluster))  # before anything is written or deleted
    except EngineError as e:
        raise _error(EXIT_CLUSTER, str(e)) from None
    try:
        storage = _prepared_storage(args, out)
    except HpfcError:
        engine.close()
        raise
    profile_out = args.profile_out or profile_dirs()[-1] / f"{cal.spec.name}.yaml"
    total = whole_batches(cal, args.trials)
    cfgs = Configs(robot, cfg, bus)
    where = engine.spec.describe()
    print(
        f"{cal.spec.name}: {len(cal.names)} parameters, {len(cal.runs)} runs a trial, {total} trials, "
        f"sampler {cal.spec.optimiser.sampler} seed {cal.spec.optimiser.seed}, on {where}; "
        f"study in {storage}",
        file=sys.stderr,
        flush=True,
    )
    res = _fitted(args, cal, cfgs, engine, storage, total)
    _write_results(args, cal, res, out, profile_out, storage, where)
    return EXIT_OK


def _checked_out(args: argparse.Namespace, cal) -> Path:
    """The output directory, once the flags that exclude each other are not both given."""
    if args.jobs and args.cluster:
        raise _error(
            EXIT_USAGE, "--jobs and --cluster together; accepted: one of them (a cluster has its own workers)"
        )
    if args.fresh and args.storage:
        raise _error(
            EXIT_USAGE, "--fresh deletes the default storage only; accepted: --fresh without --storage"
        )
    out = args.out or Path("runs") / "calibrate" / cal.spec.name
    if out.exists() and not out.is_dir():
        raise _error(EXIT_USAGE, f"--out {out} is not a directory; accepted: a directory")
    return out


def _prepared_storage(args: argparse.Namespace, out: Path) -> str:
    """``out`` made (``--fresh``: its study deleted) and the study's storage URL, checked."""
    from hpfc_hil.calibration.fit import storage_problem  # noqa: PLC0415

    try:
        out.mkdir(parents=True, exist_ok=True)
        if args.fresh:
            (out / "study.db").unlink(missing_ok=True)
    except OSError as e:
        raise _error(
            EXIT_USAGE, f"--out {out}: {e.strerror}; accepted: a directory this user can write"
        ) from None
    storage = args.storage or f"sqlite:///{(out / 'study.db').resolve()}"
    problem = storage_problem(storage)
    if problem:
        raise _error(EXIT_USAGE, f"--storage {storage}: {problem}")
    return storage


def _fitted(args: argparse.Namespace, cal, cfgs, engine, storage: str, total: int):
    """The fit's result (with the Gauss-Newton σ unless ``--no-uncertainty``); the engine
    closed on the way out."""
    from hpfc_hil.calibration.fit import StudyMismatchError, fit, uncertainty  # noqa: PLC0415
    from hpfc_hil.experiments.engine import EngineError  # noqa: PLC0415
    from hpfc_hil.experiments.progress import Progress  # noqa: PLC0415

    try:
        with (
            engine,
            Progress(total, "hpfc calibrate", "trials", mode="off" if args.no_progress else None) as bar,
        ):

            def batch(done: int, _total: int, best: float) -> None:
                bar.to(done, f"best cost {best:.4g}")

            try:
                res = fit(cal, cfgs, engine, storage, total, on_batch=batch)
            except StudyMismatchError as e:
                raise _error(EXIT_USAGE, str(e)) from None
            if not args.no_uncertainty:
                bar.to(bar.done, "uncertainty")
                res = _with_uncertainty(res, uncertainty(cal, cfgs, engine, res.best))
    except EngineError as e:
        raise _error(EXIT_CLUSTER, str(e)) from None
    return res


def _write_results(args, cal, res, out: Path, profile_out: Path, storage: str, where: str) -> None:
    """The fitted profile, the reports in ``out``, the residual and parameter tables."""
    from hpfc_hil.calibration.report import (  # noqa: PLC0415
        parameter_table,
        profile_yaml,
        residual_table,
        write_outputs,
    )

    command = f"hpfc calibrate {shlex.quote(args.spec)}"
    try:
        profile_out.parent.mkdir(parents=True, exist_ok=True)
        profile_out.write_text(profile_yaml(cal, res, command))
        paths = write_outputs(out, cal, res, where)
    except OSError as e:  # an installed, read-only config dir; a full disk
        raise _error(
            EXIT_USAGE,
            f"cannot write {e.filename or profile_out} ({e.strerror}); accepted: a writable --profile-out "
            f"and --out (the fit is kept in {storage}: the same command writes them without fitting again)",
        ) from None
    print(residual_table(res.best.residuals))
    print()
    print(parameter_table(cal, res))
    print(
        f"{res.trials} trials ({res.new_trials} now, {res.wall_s:.0f} s); wrote {profile_out}, "
        f"{', '.join(str(p) for p in paths.values())}",
        file=sys.stderr,
    )


def _with_uncertainty(res, u):
    import dataclasses  # noqa: PLC0415

    return dataclasses.replace(res, uncertainty=u)
