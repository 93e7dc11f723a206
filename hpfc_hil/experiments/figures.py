"""PNG figures in the manner of the paper's Figs. 8-13 (matplotlib, no display).

* :func:`plot_force_runs` — one column per run: F_x (low-passed) with F_x^ref, x, y, φ
  with their references, and the joint torques with ±τ_limit dashed; the
  force-control period shaded.
* :func:`plot_push_runs` — IV-C: joint angles, x/y/φ and torques against limits, the
  push windows shaded.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib as mpl

mpl.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from hpfc_hil.control import RefMode
from hpfc_hil.experiments.reproduce import RunResult
from hpfc_hil.experiments.scenario import ExperimentCfg

_TAU_COLORS = ("tab:blue", "tab:orange", "tab:green")


def _save(fig, title: str, path: Path) -> Path:
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _torques(ax, tr, limits) -> None:
    """Joint torques with their ±τ_limit dashed, in matching colours."""
    for i in range(3):
        ax.plot(tr.t, tr.tau[:, i], lw=0.6, color=_TAU_COLORS[i], label=f"τ{i + 1}")
        for s in (1, -1):
            ax.axhline(s * limits[i], color=_TAU_COLORS[i], ls="--", lw=0.6)
    ax.set_ylabel("torque [N m]")
    ax.set_xlabel("time [s]")


def _shade_force(ax, tr) -> None:
    f = tr.mode == int(RefMode.FORCE)
    if f.any():
        ax.axvspan(tr.t[f][0], tr.t[-1], color="0.9", zorder=0)


def plot_force_runs(results: list[RunResult], path: Path, title: str) -> Path:
    n = len(results)
    fig, axes = plt.subplots(5, n, figsize=(4.2 * n, 11), sharex="col", squeeze=False)
    for j, r in enumerate(results):
        tr = r.trace
        col = axes[:, j]
        col[0].set_title(f"{r.run.label}")
        for ax in col:
            _shade_force(ax, tr)
            ax.grid(True, lw=0.3)
        force_ref = np.where(tr.mode == int(RefMode.FORCE), r.run.fx, np.nan)
        col[0].plot(tr.t, tr.force_filtered, lw=0.8, label="F_x (0.05 s LPF)")
        col[0].plot(tr.t, force_ref, "k--", lw=0.8, label="F_x^ref")
        col[0].set_ylabel("force [N]")
        for k, (name, unit, scale) in enumerate((("x", "m", 1.0), ("y", "mm", 1e3), ("phi", "mrad", 1e3))):
            ax = col[1 + k]
            ax.plot(tr.t, tr.X[:, k] * scale, lw=0.8, label=name)
            ax.plot(tr.t, tr.X_ref[:, k] * scale, "k--", lw=0.6, label=f"{name}^ref")
            ax.set_ylabel(f"{name} [{unit}]")
        _torques(col[4], tr, r.torque_limits)
        if j == 0:
            for ax in col:
                ax.legend(fontsize=7, loc="upper right")
        col[0].set_ylim(bottom=min(-0.5, float(np.nanmin(tr.force_filtered))))
        x_lo = max(0.0, tr.t[tr.mode == int(RefMode.FORCE)][0] - 2.0) if (tr.mode == 2).any() else 0.0
        col[4].set_xlim(x_lo, tr.t[-1])
    return _save(fig, title, path)


def plot_push_runs(
    results: list[RunResult], path: Path, title: str, windows: list[tuple[float, float, float]]
) -> Path:
    """``windows``: (start, stop, sign) of each push, shaded red (+) or blue (-)."""
    n = len(results)
    fig, axes = plt.subplots(3, n, figsize=(4.2 * n, 7.5), sharex="col", squeeze=False)
    for j, r in enumerate(results):
        tr = r.trace
        col = axes[:, j]
        col[0].set_title(r.run.label)
        for ax in col:
            for a, b, s in windows:
                ax.axvspan(a, b, color="tab:red" if s > 0 else "tab:blue", alpha=0.12, zorder=0)
            ax.grid(True, lw=0.3)
        for i in range(3):
            col[0].plot(tr.t, tr.q[:, i], lw=0.8, color=_TAU_COLORS[i], label=f"q{i + 1}")
        _torques(col[2], tr, r.torque_limits)
        col[1].plot(tr.t, tr.X[:, 0], lw=0.8, label="x [m]")
        col[1].plot(tr.t, tr.X[:, 1], lw=0.8, label="y [m]")
        col[1].plot(tr.t, tr.X[:, 2], lw=0.8, label="φ [rad]")
        col[0].set_ylabel("joint angle [rad]")
        col[1].set_ylabel("workspace")
        if j == 0:
            for ax in col:
                ax.legend(fontsize=7, loc="upper right")
    return _save(fig, title, path)


def write_figures(exp: ExperimentCfg, results: list[RunResult], out: Path, short: bool) -> list[Path]:
    """IV-B/IV-D: one figure per force reference; IV-C: one figure per pushed link."""
    timing = exp.short if short else exp.timing
    mine = [r for r in results if r.experiment == exp.name]
    paths = []
    if exp.second_phase == "force":
        for fx in sorted({r.run.fx for r in mine}):
            group = [r for r in mine if r.run.fx == fx]
            name = f"{exp.name}-{fx:g}N.png"
            paths.append(
                plot_force_runs(group, out / name, f"{exp.name}: F_x^ref = {fx:g} N ({exp.description})")
            )
    else:
        links = sorted({p.link for r in mine for p in r.run.pushes})
        for link in links:
            group = [r for r in mine if r.run.pushes and r.run.pushes[0].link == link]
            t0 = timing.force_from
            windows = [
                (p.start + t0, p.stop + t0, 1.0 if p.force[1] > 0 else -1.0) for p in group[0].run.pushes
            ]
            title = f"{exp.name}: push and pull on link {link} ({exp.description})"
            paths.append(plot_push_runs(group, out / f"{exp.name}-link{link}.png", title, windows))
    return paths
