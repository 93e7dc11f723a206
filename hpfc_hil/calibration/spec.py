"""A calibration spec (``config/calibration/*.yaml``): which emulator parameters to fit,
within which bounds, to which reference measurements (docs/calibration.md).

```yaml
name: paper-fit                      # the profile it writes
scenario: iv_b                       # the runs: controller, F_x^ref, gains, force law, limits
base_profile: soft                   # the values not fitted (sim_bus/plant_profiles.py)
fixed: {joints: rigid, force_noise: 0.01}
simulation: {seconds: 3.0, window: [2.0, 3.0], loop: direct}
parameters:
  contact_stiffness: {low: 1.0e2, high: 1.0e4, log: true}
  coulomb.2: {low: 0.01, high: 3.0, log: true}      # one joint of a per-joint field
reference:
  metrics:                           # (a) a table of figures per run
    - {run: proposed-2N, metric: max_force_N, target: 5.0152, relative: 0.25}
    - {run: proposed-2N, metric: mean_force_error_N, target: 0.0032, tolerance: 0.02}
  recordings:                        # (b) recorded runs, fitted on their trajectories
    - {run: proposed-2N, file: rec.csv, columns: [F_filt], tolerance: [0.2]}
optimiser: {sampler: cmaes, trials: 1200, seed: 0}
```

Each residual is (ours − target) / tolerance, with ``relative: r`` meaning a tolerance of
r × |target|; a recording's residuals are per sample, over ``[start, stop]`` seconds after
force on, and count as their mean square. The cost is Σ weight × residual².
"""

from __future__ import annotations

import dataclasses
import math
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hpfc_base.schema import NO_VALUE, ConfigError, choice, field_bounds, load_yaml, number, text, vector
from hpfc_hil.calibration.recordings import RecordingError, read_recording
from hpfc_hil.config import default_config_dir
from hpfc_hil.control import RefMode
from hpfc_hil.experiments.scenario import ExperimentCfg, RunCfg, load_experiment
from sim_bus.plant_profiles import PlantProfile, load_profile, with_values

#: the figures a run yields (:mod:`hpfc_hil.calibration.evaluate`) and their units
METRICS = {
    "max_force_N": "N",
    "contact_ms": "ms",
    "mean_force_error_N": "N",
    "contact_losses": "",
}

#: a recording's columns that a run can be compared on (the reproduction CSV's names)
RECORDING_COLUMNS = ("F", "F_filt", "x", "y", "phi", "q1", "q2", "q3", "tau1", "tau2", "tau3")


@dataclass(frozen=True)
class ParameterCfg:
    low: float = number(ge=-1e9, le=1e9)
    high: float = number(ge=-1e9, le=1e9)
    log: bool = False  #: searched on a log scale (low > 0)
    start: float = number(
        ge=-1e9, le=1e9, default=math.nan, doc="where the search starts (default: the middle)"
    )

    def check(self, name: str) -> None:
        if not self.low < self.high:
            raise ConfigError(
                f"parameters.{name}.high", self.high, f"a number > low = {self.low:g}", "is not above low"
            )
        if self.log and self.low <= 0:
            raise ConfigError(
                f"parameters.{name}.low", self.low, "a number > 0 with log: true", "is not positive"
            )
        if not math.isnan(self.start) and not self.low <= self.start <= self.high:
            raise ConfigError(
                f"parameters.{name}.start",
                self.start,
                f"a number in [{self.low:g}, {self.high:g}]",
                "is outside",
            )

    def to_unit(self, v: float) -> float:
        """``v`` in the search space (its log with ``log``)."""
        return math.log(v) if self.log else v

    def from_unit(self, u: float) -> float:
        return math.exp(u) if self.log else u

    @property
    def span(self) -> float:
        """The width of the bounds in the search space."""
        return self.to_unit(self.high) - self.to_unit(self.low)

    def middle(self) -> float:
        if not math.isnan(self.start):
            return self.start
        return self.from_unit(0.5 * (self.to_unit(self.low) + self.to_unit(self.high)))


@dataclass(frozen=True)
class MetricRef:
    run: str = text(doc="a run label of the scenario")
    metric: str = choice(*METRICS)
    target: float = number(ge=-1e9, le=1e9)
    tolerance: float = number(gt=0.0, le=1e9, default=math.nan, doc="absolute, in the metric's unit")
    relative: float = number(gt=0.0, le=10.0, default=math.nan, doc="a fraction of |target|")
    weight: float = number(ge=0.0, le=1e6, default=1.0)

    def __post_init__(self) -> None:
        if math.isnan(self.tolerance) == math.isnan(self.relative):
            raise ConfigError(
                "tolerance", NO_VALUE, "exactly one of tolerance or relative", "is not given once"
            )
        if not math.isnan(self.relative) and self.target == 0:
            raise ConfigError(
                "relative", self.relative, "tolerance (absolute) for a target of 0", "is relative"
            )

    @property
    def scale(self) -> float:
        """The tolerance in the metric's unit."""
        return self.tolerance if math.isnan(self.relative) else self.relative * abs(self.target)


@dataclass(frozen=True)
class RecordingRef:
    run: str = text(doc="a run label of the scenario: the run this recording is of")
    file: str = text(
        doc="a CSV with the reproduction's columns, or the project's MCAP (relative to the spec)"
    )
    columns: tuple[str, ...] = vector(None, min_length=1)
    tolerance: tuple[float, ...] = vector(None, min_length=1, gt=0.0, le=1e9)
    start: float = number(ge=0.0, le=3600.0, default=0.0, doc="from this long after force on [s]")
    stop: float = number(gt=0.0, le=3600.0, default=3600.0, doc="until this long after force on [s]")
    weight: float = number(ge=0.0, le=1e6, default=1.0)

    def __post_init__(self) -> None:
        for c in self.columns:
            if c not in RECORDING_COLUMNS:
                raise ConfigError("columns", c, f"columns of {', '.join(RECORDING_COLUMNS)}", "is not one")
        if len(self.tolerance) != len(self.columns):
            raise ConfigError(
                "tolerance",
                list(self.tolerance),
                f"{len(self.columns)} tolerances, one per column",
                "has the wrong length",
            )
        if not self.start < self.stop:
            raise ConfigError("stop", self.stop, f"a time > start = {self.start:g}", "is not after start")


@dataclass(frozen=True)
class ReferenceCfg:
    metrics: tuple[MetricRef, ...] = vector(None, min_length=0, default=())
    recordings: tuple[RecordingRef, ...] = vector(None, min_length=0, default=())

    def __post_init__(self) -> None:
        if not self.metrics and not self.recordings:
            raise ConfigError("reference", NO_VALUE, "metrics or recordings (or both)", "is empty")


@dataclass(frozen=True)
class SimulationCfg:
    """How each run is simulated for the fit: from rest at q0_ref, force control on x at
    once, for ``seconds``; ``window``: the mean force error's [s after force on]."""

    seconds: float = number(gt=0.0, le=600.0, default=3.0)
    window: tuple[float, ...] = vector(2, ge=0.0, le=600.0, default=(2.0, 3.0))
    #: direct: the plant without the bus, with the bus's quantisation and one cycle of
    #: torque delay (the fast path); bus: the whole CAN stack in lockstep
    loop: str = choice("direct", "bus", default="direct")

    def __post_init__(self) -> None:
        if not self.window[0] < self.window[1] <= self.seconds:
            raise ConfigError(
                "simulation.window",
                list(self.window),
                f"[a, b] with a < b <= seconds = {self.seconds:g}",
                "is invalid",
            )


@dataclass(frozen=True)
class VerificationCfg:
    """The best point's runs again, longer (``seconds`` > 0): the figures reported are
    theirs, and the mean force errors are judged over their ``window`` only, not in the
    optimiser's cost (a mean error over a window seconds after the touch costs a run that
    long per candidate)."""

    seconds: float = number(ge=0.0, le=3600.0, default=0.0, doc="0: no verification stage")
    window: tuple[float, ...] = vector(2, ge=0.0, le=3600.0, default=(0.0, 0.0))
    loop: str = choice("direct", "bus", default="bus")

    def __post_init__(self) -> None:
        if self.seconds > 0 and not self.window[0] < self.window[1] <= self.seconds:
            raise ConfigError(
                "verification.window",
                list(self.window),
                f"[a, b] with a < b <= seconds = {self.seconds:g}",
                "is invalid",
            )

    def simulation(self) -> SimulationCfg:
        return SimulationCfg(self.seconds, self.window, self.loop)


@dataclass(frozen=True)
class OptimiserCfg:
    sampler: str = choice("cmaes", "tpe", default="cmaes")
    trials: int = number(ge=1, le=100000, default=600, doc="evaluations of the whole reference")
    seed: int = number(ge=0, le=2**31 - 1, default=0)
    population: int = number(ge=0, le=1000, default=0, doc="CMA-ES population (0: its default)")
    sigma0: float = number(gt=0.0, le=1.0, default=0.25, doc="CMA-ES initial step, a fraction of each span")


@dataclass(frozen=True)
class CalibrationSpec:
    name: str = text(doc="the profile written (a file name: letters, digits, - and _)")
    scenario: str = text(doc="the scenario whose runs are simulated (a name or a path)")
    parameters: Mapping[str, ParameterCfg]
    reference: ReferenceCfg
    description: str = text(default="")
    base_profile: str = text(default="soft", doc="the values not fitted (a profile name or path)")
    #: values set over the base profile and not fitted (a field, or one joint: coulomb.2)
    fixed: Mapping[str, float] = field(default_factory=lambda: types.MappingProxyType({}))
    simulation: SimulationCfg = SimulationCfg()
    verification: VerificationCfg = VerificationCfg()
    optimiser: OptimiserCfg = OptimiserCfg()

    def fitted_metrics(self) -> tuple[MetricRef, ...]:
        """The metric references in the optimiser's cost (with a verification stage, the
        mean force errors are judged there only)."""
        if self.verification.seconds <= 0:
            return self.reference.metrics
        return tuple(m for m in self.reference.metrics if m.metric != "mean_force_error_N")

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c in "-_" for c in self.name):
            raise ConfigError("name", self.name, "letters, digits, - and _", "is not a profile name")
        if not self.parameters:
            raise ConfigError("parameters", NO_VALUE, "at least one parameter with low and high", "is empty")
        prof = load_profile(self.base_profile)
        for name, p in self.parameters.items():
            with_values(prof, {name: p.middle()})  # ConfigError for a name that is not a field
            p.check(name)
            _within_field(name, p)

    def fingerprint(self) -> str:
        """A hash of what the cost depends on (scenario, base, fixed values, parameters and
        bounds, simulation, verification, reference): a study made under another one is
        not resumed."""
        import hashlib  # noqa: PLC0415
        import json  # noqa: PLC0415

        def plain(x):
            if dataclasses.is_dataclass(x):
                return {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
            if isinstance(x, Mapping):
                return {k: plain(v) for k, v in sorted(x.items())}
            if isinstance(x, tuple | list):
                return [plain(v) for v in x]
            return repr(x) if isinstance(x, float) else x

        keys = ("scenario", "base_profile", "fixed", "parameters", "simulation", "verification", "reference")
        text = json.dumps({k: plain(getattr(self, k)) for k in keys}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _within_field(name: str, p: ParameterCfg) -> None:
    """ConfigError when ``p``'s bounds reach outside what the profile field accepts."""
    b = field_bounds(PlantProfile, name.partition(".")[0])
    for key, v in (("low", p.low), ("high", p.high)):
        ok = (
            (b.ge is None or v >= b.ge)
            and (b.gt is None or v > b.gt)
            and (b.le is None or v <= b.le)
            and (b.lt is None or v < b.lt)
        )
        if not ok:
            raise ConfigError(
                f"parameters.{name}.{key}",
                v,
                f"a value the profile accepts for {name}: {b.describe()}",
                "is outside it",
            )


@dataclass(frozen=True)
class Calibration:
    """A loaded spec with what it refers to: the scenario, its runs, the base profile, the
    recordings' data."""

    spec: CalibrationSpec
    path: Path
    experiment: ExperimentCfg
    runs: tuple[RunCfg, ...]  #: the scenario's runs the reference names, in its order
    base: PlantProfile
    recordings: tuple[np.ndarray, ...]  #: per RecordingRef: its columns (t after force on first)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.spec.parameters)

    def profile(self, values: Mapping[str, float]) -> PlantProfile:
        """The base profile with the fixed values and ``values`` set."""
        return with_values(self.base, values)


def calibration_dir() -> Path:
    return default_config_dir() / "calibration"


def load_spec(path: str | Path) -> Calibration:
    """Read a spec and what it refers to. ConfigError for every bad input: a file that
    cannot be read, an unknown parameter, bounds the wrong way round, a reference
    naming a run the scenario does not have, a recording that cannot be read."""
    p = Path(path)
    if not p.suffix:
        p = calibration_dir() / f"{p.name}.yaml"
    spec = load_yaml(p, CalibrationSpec)
    exp = load_experiment(spec.scenario)
    labels = [r.label for r in exp.runs]
    refs = [*spec.reference.metrics, *spec.reference.recordings]
    for i, ref in enumerate(refs):
        if ref.run not in labels:
            where = "metrics" if i < len(spec.reference.metrics) else "recordings"
            raise ConfigError(
                f"reference.{where}.run",
                ref.run,
                f"a run of scenario {exp.name}: {', '.join(labels)}",
                "is not a run",
            )
    named = {r.run for r in refs}
    runs = tuple(r for r in exp.runs if r.label in named)
    try:
        base = with_values(load_profile(spec.base_profile), spec.fixed)
    except ConfigError as e:
        raise ConfigError(f"fixed.{e.path}", e.value, e.accepted, e.problem) from None
    recordings = tuple(_read_recording(p.parent, r) for r in spec.reference.recordings)
    return Calibration(spec, p, exp, runs, base, recordings)


def _read_recording(root: Path, ref: RecordingRef) -> np.ndarray:
    """The recording's rows from force on: columns t (from force on), then ``ref.columns``
    (:mod:`hpfc_hil.calibration.recordings`: a CSV or an MCAP)."""
    f = Path(ref.file) if Path(ref.file).is_absolute() else root / ref.file
    try:
        data = read_recording(f, tuple(ref.columns))
    except RecordingError as e:
        accepted = "a CSV with the reproduction's columns or the project's MCAP, with " + ", ".join(
            ("t", "mode", *ref.columns)
        )
        raise ConfigError("reference.recordings.file", str(f), accepted, str(e)) from None
    force = np.flatnonzero(data["mode"] == int(RefMode.FORCE))
    if not force.size:
        raise ConfigError("reference.recordings.file", str(f), "a run with force control", "has none")
    t = data["t"] - data["t"][force[0]]
    keep = (t >= ref.start) & (t <= ref.stop) & (data["mode"] == int(RefMode.FORCE))
    return np.column_stack([t[keep], *(data[c][keep] for c in ref.columns)])
