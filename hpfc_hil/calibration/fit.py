"""The fit: Optuna's CMA-ES (or TPE) sampler over a spec's parameters, each candidate's
runs on an :class:`~hpfc_hil.experiments.engine.Engine`, then the uncertainty of the
best point (docs/calibration.md).

* **Why Optuna.** It keeps every trial in a storage (SQLite by default), so a fit that was
  stopped resumes where it stopped (the CMA-ES state is rebuilt from the stored trials);
  its CMA-ES sampler (the ``cmaes`` package) is seeded and, asked in a fixed order,
  deterministic; TPE is one word away for a spec with few evaluations; and the study can
  be inspected with Optuna's own tools. The candidates of one CMA-ES generation are asked
  together and their runs spread over the engine's workers.
* **The cost.** Σ weight × residual², each residual (ours − target) / tolerance
  (:mod:`hpfc_hil.calibration.spec`); a figure a run cannot give (no contact: no time to
  contact) counts as :data:`MISSING_RESIDUAL`.
* **The uncertainty.** Gauss-Newton at the best point: the Jacobian of the residuals by
  central differences in the search space (log for ``log`` parameters), 2 × 2 % of each
  span, covariance (JᵀJ)⁻¹ with each tolerance read as one standard deviation of its
  reference; a parameter's σ from its diagonal (for a log parameter, value × σ of its log),
  the correlations from the rest. A parameter the residuals do not see has no finite σ and
  is reported as not identifiable.
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from hpfc_hil.calibration.evaluate import Configs, RunOutcome, run_task
from hpfc_hil.calibration.spec import Calibration, MetricRef, RecordingRef, SimulationCfg
from hpfc_hil.experiments.engine import Engine

log = logging.getLogger(__name__)

#: the residual of a figure a run cannot give (e.g. the time to a contact that never came)
MISSING_RESIDUAL = 10.0
#: the finite-difference step of the Jacobian, a fraction of each parameter's span
JACOBIAN_STEP = 0.02


@dataclass(frozen=True)
class Residual:
    """One reference number against ours."""

    name: str  #: "proposed-2N max_force_N", or "proposed-2N F_filt (recording)"
    ours: float
    target: float
    scale: float  #: the tolerance [the metric's unit]
    weight: float
    r: float  #: (ours − target) / scale, or the RMS of the per-sample ones

    @property
    def cost(self) -> float:
        return self.weight * self.r * self.r


@dataclass(frozen=True)
class Evaluation:
    values: Mapping[str, float]
    residuals: tuple[Residual, ...]
    outcomes: Mapping[str, RunOutcome] = field(repr=False)

    @property
    def cost(self) -> float:
        return float(sum(r.cost for r in self.residuals))

    def vector(self) -> np.ndarray:
        """√weight × residual of each reference number (a recording: each sample)."""
        return np.array([math.sqrt(r.weight) * r.r for r in self.residuals])


@dataclass(frozen=True)
class Uncertainty:
    sigma: Mapping[str, float]  #: per parameter, in its unit; inf: not identifiable
    correlation: np.ndarray  #: in the search space
    evaluations: int


@dataclass(frozen=True)
class FitResult:
    best: Evaluation
    trials: int  #: complete trials in the study
    new_trials: int  #: run by this call
    history: tuple[tuple[Mapping[str, float], float], ...]  #: (values, cost) per trial, in order
    wall_s: float
    uncertainty: Uncertainty | None = None


def metric_residual(ref: MetricRef, ours: float) -> Residual:
    r = (ours - ref.target) / ref.scale if math.isfinite(ours) else MISSING_RESIDUAL
    r = float(np.clip(r, -MISSING_RESIDUAL, MISSING_RESIDUAL))
    return Residual(f"{ref.run} {ref.metric}", ours, ref.target, ref.scale, ref.weight, r)


def recording_residuals(ref: RecordingRef, rec: np.ndarray, out: RunOutcome) -> list[Residual]:
    """Per column: the RMS over the recording's samples of (ours − recorded) / tolerance,
    ours interpolated at the recording's times (a recording longer than the run: the
    samples past its end count as :data:`MISSING_RESIDUAL`)."""
    t = rec[:, 0]
    res = []
    end = out.t[-1] if out.t.size else -1.0  # no run (an infeasible candidate): every sample missing
    for j, (col, tol) in enumerate(zip(ref.columns, ref.tolerance, strict=True)):
        inside = t <= end
        ours = np.interp(t[inside], out.t, out.columns[col]) if inside.any() else np.zeros(0)
        r = np.clip((ours - rec[inside, j + 1]) / tol, -MISSING_RESIDUAL, MISSING_RESIDUAL)
        r = np.concatenate([r, np.full(int((~inside).sum()), MISSING_RESIDUAL)])
        rms = float(np.sqrt(np.mean(r * r))) if r.size else MISSING_RESIDUAL
        res.append(
            Residual(
                f"{ref.run} {col} (recording)",
                float(np.sqrt(np.mean(ours**2))) if ours.size else math.nan,
                float(np.sqrt(np.mean(rec[inside, j + 1] ** 2))) if inside.any() else math.nan,
                tol,
                ref.weight,
                rms,
            )
        )
    return res


def residuals_of(
    cal: Calibration, outcomes: Mapping[str, RunOutcome], every: bool = False
) -> tuple[Residual, ...]:
    """The residuals of the optimiser's cost (``every``: of every metric reference)."""
    refs = cal.spec.reference.metrics if every else cal.spec.fitted_metrics()
    out: list[Residual] = [metric_residual(m, outcomes[m.run].metrics[m.metric]) for m in refs]
    for ref, rec in zip(cal.spec.reference.recordings, cal.recordings, strict=True):
        out += recording_residuals(ref, rec, outcomes[ref.run])
    return tuple(out)


def _columns_of(cal: Calibration, label: str) -> tuple[str, ...]:
    cols: list[str] = []
    for ref in cal.spec.reference.recordings:
        if ref.run == label:
            cols += [c for c in ref.columns if c not in cols]
    return tuple(cols)


def _seconds_of(cal: Calibration, label: str, sim: float) -> float:
    """A run lasts ``sim`` seconds, or as long as the longest recording of it."""
    longest = [
        rec[-1, 0]
        for ref, rec in zip(cal.spec.reference.recordings, cal.recordings, strict=True)
        if ref.run == label and rec.size
    ]
    return max([sim, *(math.ceil(x * 1000) / 1000 for x in longest)])


def evaluate_points(
    cal: Calibration,
    cfgs: Configs,
    engine: Engine,
    points: Sequence[Mapping[str, float]],
    done: Callable[[int], None] | None = None,
    sim: SimulationCfg | None = None,
    every: bool = False,
) -> list[Evaluation]:
    """Each point's runs, spread over ``engine`` (a task a run), and their residuals
    (``every``: of every metric reference). ``sim``: how the runs are simulated (the
    spec's simulation by default). ``done(k)`` each time a point's last run is in."""
    sim = sim or cal.spec.simulation
    tasks = []
    for values in points:
        prof = cal.profile(values)
        for run in cal.runs:
            tasks.append(
                (
                    run,
                    prof,
                    cfgs,
                    _seconds_of(cal, run.label, sim.seconds),
                    tuple(sim.window),
                    sim.loop,
                    _columns_of(cal, run.label),
                )
            )
    per_point = len(cal.runs)
    left = [per_point] * len(points)

    def finished(i: int, _r: RunOutcome) -> None:
        left[i // per_point] -= 1
        if left[i // per_point] == 0 and done is not None:
            done(i // per_point)

    results = engine.map(run_task, tasks, finished)
    out = []
    for k, values in enumerate(points):
        outcomes = {o.label: o for o in results[k * per_point : (k + 1) * per_point]}
        out.append(Evaluation(dict(values), residuals_of(cal, outcomes, every), outcomes))
    return out


def _sampler(cal: Calibration, done: int = 0):
    """The spec's sampler, seeded with the spec's seed and ``done`` (the trials complete so
    far). A sampler a batch: Optuna's samplers draw from a random state of their own that
    a stopped fit would lose (CMA-ES reseeds its optimizer from it on every ask), while
    the CMA-ES state itself comes back from the stored trials; seeded by the trial count,
    a resumed fit draws what the fit that never stopped would have drawn."""
    import optuna  # noqa: PLC0415

    opt = cal.spec.optimiser
    seed = (opt.seed * 1_000_003 + done) % 2**31
    if opt.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=seed, multivariate=True)
    x0 = {name: p.middle() for name, p in cal.spec.parameters.items()}
    with warnings.catch_warnings():
        # x0 and sigma0 are deprecated from Optuna 4.9 (to go in 6.0; pyproject pins < 5)
        warnings.simplefilter("ignore", FutureWarning)
        return optuna.samplers.CmaEsSampler(
            x0=x0,
            sigma0=opt.sigma0,
            seed=seed,
            popsize=opt.population or None,
            n_startup_trials=0,
            warn_independent_sampling=False,
        )


def batch_size(cal: Calibration) -> int:
    """Candidates asked together: a CMA-ES generation (its population), or the spec's
    population (default 4) for TPE. Never the engine's workers: where a fit runs must not
    change what it draws."""
    opt = cal.spec.optimiser
    if opt.sampler == "tpe":
        return opt.population or 4
    return opt.population or 4 + int(3 * math.log(len(cal.spec.parameters)))


def whole_batches(cal: Calibration, trials: int | None) -> int:
    """``trials`` (the spec's when None) rounded up to whole batches: a fit stopped between
    two calls then resumes on a generation's boundary."""
    batch = batch_size(cal)
    return -(-(trials or cal.spec.optimiser.trials) // batch) * batch


def storage_problem(storage: str) -> str:
    """Why Optuna cannot open ``storage`` (a URL it does not take, a driver not installed,
    a database it cannot write), or "" when it can."""
    import optuna  # noqa: PLC0415

    try:
        optuna.storages.get_storage(storage)
    except ImportError as e:
        return f"its database driver is not installed ({e}); accepted: sqlite:///PATH or an installed driver"
    except Exception as e:  # sqlalchemy's errors: a bad URL, an unwritable file
        kind = type(e).__name__
        first = str(e).splitlines()[0] if str(e) else kind
        return (
            f"cannot be opened ({kind}: {first}); accepted: an RDB URL Optuna can open, e.g. sqlite:///PATH"
        )
    return ""


class StudyMismatchError(ValueError):
    """The storage holds a study of the spec's name over other parameters or bounds."""


def open_study(cal: Calibration, storage: str | None):
    """The spec's study in ``storage`` (created, or loaded to resume); trials left
    running by a stopped fit are marked failed. StudyMismatchError: the stored study was
    made under another spec (:meth:`CalibrationSpec.fingerprint`: the cost, the parameters,
    the bounds; a changed spec needs a study of its own)."""
    import optuna  # noqa: PLC0415

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        storage=storage,
        study_name=cal.spec.name,
        sampler=_sampler(cal),
        direction="minimize",
        load_if_exists=True,
    )
    mine = cal.spec.fingerprint()
    have = study.user_attrs.get("spec")
    if have is None and study.get_trials(deepcopy=False):
        have = "(none)"
    if have is not None and have != mine:
        raise StudyMismatchError(
            f"study {cal.spec.name} in {storage} was made under another spec (fingerprint {have}, this "
            f"spec {mine}); accepted: the same spec (or --fresh, or another --storage)"
        )
    study.set_user_attr("spec", mine)
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)
    started = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.WAITING)
    if not study.get_trials(deepcopy=False, states=started):  # its first trial is the start point
        study.enqueue_trial({name: p.middle() for name, p in cal.spec.parameters.items()})
    return study


def fit(
    cal: Calibration,
    cfgs: Configs,
    engine: Engine,
    storage: str | None = None,
    trials: int | None = None,
    on_batch: Callable[[int, int, float], None] | None = None,
) -> FitResult:
    """Run the study until it has ``trials`` complete trials (the spec's by default),
    rounded up to whole batches (:func:`batch_size`), so that a fit stopped between two
    calls resumes on a generation's boundary and draws what one call would have.
    ``on_batch(done, total, best cost)`` after each batch."""
    import optuna  # noqa: PLC0415

    batch = batch_size(cal)
    total = whole_batches(cal, trials)
    study = open_study(cal, storage)
    dists = {
        name: optuna.distributions.FloatDistribution(p.low, p.high, log=p.log)
        for name, p in cal.spec.parameters.items()
    }
    complete = optuna.trial.TrialState.COMPLETE
    done0 = len(study.get_trials(deepcopy=False, states=(complete,)))
    t0 = time.perf_counter()
    done = done0
    while done < total:
        k = min(batch, total - done)
        study.sampler = _sampler(cal, done)
        asked = [study.ask(dists) for _ in range(k)]
        evals = evaluate_points(cal, cfgs, engine, [t.params for t in asked])
        for t, e in zip(asked, evals, strict=True):
            t.set_user_attr("residuals", [r.r for r in e.residuals])
            study.tell(t, e.cost)
        done += k
        if on_batch is not None:
            on_batch(done, total, study.best_value)
    trials_done = study.get_trials(deepcopy=False, states=(complete,))
    history = tuple((dict(t.params), float(t.value)) for t in trials_done)  # type: ignore[arg-type]
    best_values = dict(study.best_params)
    if cal.spec.verification.seconds > 0:  # the figures reported are the longer runs'
        best = evaluate_points(
            cal, cfgs, engine, [best_values], sim=cal.spec.verification.simulation(), every=True
        )[0]
    else:
        best = evaluate_points(cal, cfgs, engine, [best_values])[0]
    return FitResult(best, len(trials_done), done - done0, history, time.perf_counter() - t0)


def uncertainty(cal: Calibration, cfgs: Configs, engine: Engine, best: Evaluation) -> Uncertainty:
    """The Gauss-Newton covariance at ``best`` (module docstring)."""
    params = cal.spec.parameters
    names = list(params)
    u0 = np.array([params[n].to_unit(best.values[n]) for n in names])
    h = np.array([JACOBIAN_STEP * params[n].span for n in names])
    points = []
    steps = []  # the step actually taken: a value at its bound is differenced one-sided
    for j in range(len(names)):
        lo, hi = (
            params[names[j]].to_unit(params[names[j]].low),
            params[names[j]].to_unit(params[names[j]].high),
        )
        up, down = min(hi, u0[j] + h[j]), max(lo, u0[j] - h[j])
        steps.append(up - down)
        for uj in (up, down):
            u = u0.copy()
            u[j] = uj
            points.append({n: params[n].from_unit(u[i]) for i, n in enumerate(names)})
    evals = evaluate_points(cal, cfgs, engine, points)
    J = np.column_stack(
        [(evals[2 * j].vector() - evals[2 * j + 1].vector()) / steps[j] for j in range(len(names))]
    )
    info = J.T @ J
    cov = np.linalg.pinv(info, rcond=1e-10)
    var = np.diag(cov).copy()
    seen = np.abs(np.diag(info)) > 1e-12
    sigma = {}
    for i, n in enumerate(names):
        if not seen[i] or var[i] <= 0:
            sigma[n] = math.inf
            continue
        su = math.sqrt(var[i])
        sigma[n] = best.values[n] * su if params[n].log else su
    d = np.sqrt(np.where(var > 0, var, np.nan))
    corr = cov / np.outer(d, d)
    return Uncertainty(sigma, corr, len(points))
