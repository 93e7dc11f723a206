"""What ``hpfc calibrate`` writes: the fitted profile (YAML, loadable by name), the
residual table, the parameters with their uncertainty (``fit.json``) and a figure of
the residuals and the parameter traces."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import yaml

from hpfc_hil.calibration.fit import FitResult, Residual
from hpfc_hil.calibration.spec import Calibration


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "none" if math.isnan(v) else "inf"
    return f"{v:.4g}"


def residual_table(residuals: tuple[Residual, ...]) -> str:
    """Markdown: ours against the reference, number by number."""
    lines = [
        "| reference | ours | target | ours / target | tolerance | residual | weight × residual² |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in residuals:
        ratio = r.ours / r.target if r.target and math.isfinite(r.ours) else math.nan
        lines.append(
            f"| {r.name} | {_fmt(r.ours)} | {_fmt(r.target)} | {_fmt(ratio)} | {_fmt(r.scale)} | {r.r:+.3f} "
            f"| {r.cost:.3f} |"
        )
    lines.append(f"| **cost** | | | | | | {sum(r.cost for r in residuals):.3f} |")
    return "\n".join(lines)


def parameter_table(cal: Calibration, res: FitResult) -> str:
    """Markdown: each parameter's value, σ and bounds."""
    sig = res.uncertainty.sigma if res.uncertainty else {}
    lines = ["| parameter | value | σ | bounds |", "|---|---|---|---|"]
    for name, p in cal.spec.parameters.items():
        v = res.best.values[name]
        s = sig.get(name, math.nan)
        if s == math.inf:
            sigma = "not identifiable (the reference does not see it)"
        elif p.log and v > 0 and s / v > 1.0:
            sigma = f"{_fmt(s)}: not identified (σ of its log {s / v:.1f}: more than a factor e)"
        else:
            sigma = _fmt(s)
        lines.append(f"| {name} | {v:.4g} | {sigma} | [{p.low:g}, {p.high:g}]{' log' if p.log else ''} |")
    return "\n".join(lines)


def profile_yaml(cal: Calibration, res: FitResult, command: str) -> str:
    """The fitted profile: the base profile with the fixed and the fitted values, each
    fitted value's σ under ``uncertainty``, and a header saying how it was made."""
    prof = cal.profile(res.best.values)
    data = prof.physics()
    data = {k: (list(v) if isinstance(v, tuple) else v) for k, v in data.items()}
    data = {
        k: (
            float(f"{v:.6g}")
            if isinstance(v, float)
            else [float(f"{x:.6g}") for x in v]
            if isinstance(v, list)
            else v
        )
        for k, v in data.items()
    }
    sig = res.uncertainty.sigma if res.uncertainty else {}
    head = [
        "# yaml-language-server: $schema=../schema/plant_profile.schema.json",
        f"# Written by `{command}`: do not edit by hand, fit again.",
        f"# Spec: {cal.path.name} (scenario {cal.spec.scenario}, base profile {cal.spec.base_profile});",
        f"# {res.trials} trials, best cost {res.best.cost:.4g}; fitted: {', '.join(cal.names)}.",
        "# uncertainty: one σ of each fitted value (Gauss-Newton at the best point; docs/calibration.md)",
    ]
    body = {"description": cal.spec.description or f"fitted by hpfc calibrate {cal.path.name}", **data}
    if sig:
        body["uncertainty"] = {k: float(f"{v:.3g}") for k, v in sig.items() if math.isfinite(v)}
    return "\n".join(head) + "\n" + yaml.safe_dump(body, sort_keys=False, allow_unicode=True)


def fit_json(cal: Calibration, res: FitResult, engine: str) -> dict:
    u = res.uncertainty
    return {
        "spec": str(cal.path),
        "profile": cal.spec.name,
        "trials": res.trials,
        "new_trials": res.new_trials,
        "wall_s": res.wall_s,
        "engine": engine,
        "cost": res.best.cost,
        "values": dict(res.best.values),
        "sigma": {k: (v if math.isfinite(v) else None) for k, v in (u.sigma.items() if u else ())},
        "correlation": u.correlation.tolist() if u else None,
        "residuals": [
            {
                "name": r.name,
                "ours": r.ours,
                "target": r.target,
                "tolerance": r.scale,
                "weight": r.weight,
                "r": r.r,
            }
            for r in res.best.residuals
        ],
        "runs": {label: dict(o.metrics) for label, o in res.best.outcomes.items()},
    }


def write_figure(path: Path, cal: Calibration, res: FitResult) -> None:
    """Residuals of the best point (bars), the cost per trial and every parameter's trace
    (its value per trial, within its bounds)."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    names = list(cal.spec.parameters)
    n = len(names)
    cols = 3
    rows = 2 + math.ceil(n / cols)
    fig = plt.figure(figsize=(13, 2.6 * rows), layout="constrained")
    gs = fig.add_gridspec(rows, cols)
    ax = fig.add_subplot(gs[0, :])
    rs = res.best.residuals
    ax.bar(range(len(rs)), [r.r for r in rs], color=["tab:red" if abs(r.r) > 1 else "tab:blue" for r in rs])
    ax.axhspan(-1, 1, color="0.9", zorder=0)
    ax.set_xticks(range(len(rs)), [r.name for r in rs], rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("(ours − target) / tolerance")
    ax.set_title(f"{cal.spec.name}: residuals of the best point (cost {res.best.cost:.3g})")
    ax = fig.add_subplot(gs[1, :])
    costs = np.array([c for _, c in res.history])
    ax.semilogy(costs, ".", ms=2, color="0.5", label="trial")
    ax.semilogy(np.minimum.accumulate(costs), "-", color="tab:red", label="best so far")
    ax.set_xlabel("trial")
    ax.set_ylabel("cost")
    ax.legend(loc="upper right")
    for k, name in enumerate(names):
        ax = fig.add_subplot(gs[2 + k // cols, k % cols])
        p = cal.spec.parameters[name]
        vals = np.array([v[name] for v, _ in res.history])
        ax.plot(vals, ".", ms=2, color="0.4")
        ax.axhline(res.best.values[name], color="tab:red", lw=1)
        ax.set_ylim(p.low, p.high)
        if p.log:
            ax.set_yscale("log")
        ax.set_title(name, fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(out_dir: Path, cal: Calibration, res: FitResult, engine: str) -> dict[str, Path]:
    """fit.json, residuals.md and fit.png in ``out_dir``; the paths by kind."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"json": out_dir / "fit.json", "table": out_dir / "residuals.md", "figure": out_dir / "fit.png"}
    paths["json"].write_text(json.dumps(fit_json(cal, res, engine), indent=2, allow_nan=True))
    paths["table"].write_text(
        f"# {cal.spec.name}\n\n{residual_table(res.best.residuals)}\n\n{parameter_table(cal, res)}\n"
    )
    write_figure(paths["figure"], cal, res)
    return paths


def values_line(values: Mapping[str, float]) -> str:
    return ", ".join(f"{k} {v:.4g}" for k, v in values.items())
