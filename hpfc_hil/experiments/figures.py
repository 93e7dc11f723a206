"""PNG figures in the manner of the paper's Figs. 8-13 (matplotlib, no display).

* :func:`plot_force_runs` — two columns per run: the whole force-control period and a
  zoom on the impact transient (:func:`impact_window`). Rows: F_x (low-passed) with
  F_x^ref, x, y, φ with their references, and the joint torques with ±τ_limit dashed;
  the force-control period shaded. Every row has one y range across the runs (one for
  the full-time columns, one for the zooms), so that the controllers can be compared.
* :func:`plot_push_runs` — IV-C: joint angles, x/y/φ and torques against limits, the
  push windows shaded; one y range per row across the runs.

``contact`` (a description of the contact model) is appended to the suptitle.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import matplotlib as mpl

mpl.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from hpfc_hil.control import RefMode
from hpfc_hil.experiments.reproduce import RunResult
from hpfc_hil.experiments.scenario import ExperimentCfg
from hpfc_hil.loop.trace import Trace

_TAU_COLORS = ("tab:blue", "tab:orange", "tab:green")

#: legend label of the force-control shading
FORCE_LABEL = "force control (F_x^ref on)"
#: legend labels of the IV-C push windows, by the sign of the force's y component
PUSH_LABEL, PULL_LABEL = "push +y", "pull -y"
#: first contact: the low-passed force above this share of F_x^ref
CONTACT_FRACTION = 0.1
#: the impact zoom spans this long before and after the first contact [s]
ZOOM_BEFORE, ZOOM_AFTER = 0.3, 1.5
#: the full-time columns start this long before force control [s]
LEAD_IN = 2.0
#: rows of :func:`force_runs_figure`, top to bottom
FORCE_ROWS = ("force", "x", "y", "phi", "torque")
#: rows of :func:`push_runs_figure`, top to bottom
PUSH_ROWS = ("q", "workspace", "torque")

_FORCE_SHADE = {"color": "0.9", "zorder": 0}
_PUSH_SHADE = {"alpha": 0.12, "zorder": 0}
_CONTACT_LINE = {"color": "0.35", "ls": ":", "lw": 0.8}
#: suptitle font size [pt] and a character's mean width in em (DejaVu Sans, a little over)
_TITLE_PT, _CHAR_EM = 12.0, 0.62


def _title(title: str, contact: str, width_in: float) -> tuple[str, float]:
    """The suptitle and its font size: ``title — contact: …`` on one line when it fits,
    else the contact on a second line, the font shrunk (down to 8 pt) to fit the width."""
    text = f"{title} — contact: {contact}" if contact else title
    longest = max(len(line) for line in text.splitlines())
    if contact and longest * _CHAR_EM * _TITLE_PT > width_in * 72.0:
        text = f"{title}\ncontact: {contact}"
        longest = max(len(line) for line in text.splitlines())
    size = min(_TITLE_PT, max(8.0, width_in * 72.0 / (_CHAR_EM * max(longest, 1))))
    return text, size


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def force_start(tr: Trace) -> float | None:
    """Time of the first force-control cycle, None if the run has none."""
    f = np.flatnonzero(tr.mode == int(RefMode.FORCE))
    return float(tr.t[f[0]]) if f.size else None


def first_contact(tr: Trace, fx: float, fraction: float = CONTACT_FRACTION) -> float | None:
    """Time of the first cycle, from the start of force control on, whose low-passed force
    exceeds ``fraction`` · ``fx``; None without force control or without such a cycle."""
    f = np.flatnonzero(tr.mode == int(RefMode.FORCE))
    if not f.size:
        return None
    above = np.flatnonzero(tr.force_filtered[f[0] :] > fraction * fx)
    return float(tr.t[f[0] + above[0]]) if above.size else None


def impact_time(tr: Trace, fx: float) -> float:
    """The first contact; else the start of force control; else the start of the run."""
    for t in (first_contact(tr, fx), force_start(tr)):
        if t is not None:
            return t
    return float(tr.t[0])


def impact_window(tr: Trace, fx: float) -> tuple[float, float]:
    """[impact − ZOOM_BEFORE, impact + ZOOM_AFTER], clipped to the run."""
    tc = impact_time(tr, fx)
    return max(float(tr.t[0]), tc - ZOOM_BEFORE), min(float(tr.t[-1]), tc + ZOOM_AFTER)


def _full_window(tr: Trace) -> tuple[float, float]:
    t0 = force_start(tr)
    lo = float(tr.t[0]) if t0 is None else max(float(tr.t[0]), t0 - LEAD_IN)
    return lo, float(tr.t[-1])


def _limits(values: Iterable[np.ndarray], margin: float = 0.05) -> tuple[float, float]:
    """The range of the finite values, widened by ``margin`` of it on each side."""
    finite = [v[np.isfinite(v)] for v in (np.ravel(np.asarray(a, dtype=float)) for a in values)]
    finite = [v for v in finite if v.size]
    if not finite:
        return -1.0, 1.0
    lo = min(float(v.min()) for v in finite)
    hi = max(float(v.max()) for v in finite)
    pad = margin * (hi - lo) if hi > lo else max(1e-3, 0.05 * abs(lo))
    return lo - pad, hi + pad


def _set_row_limits(axes: Sequence[Axes], data: Sequence[Iterable[np.ndarray]], floor: float | None) -> None:
    """One y range for ``axes`` covering every run's ``data``; ``floor``: the bottom at most."""
    lo, hi = _limits(a for d in data for a in d)
    if floor is not None:
        lo = min(lo, floor)
    for ax in axes:
        ax.set_ylim(lo, hi)


def _torques(ax: Axes, tr: Trace, limits: Sequence[float], xlabel: bool = True) -> None:
    """Joint torques with their ±τ_limit dashed, in matching colours."""
    for i in range(3):
        ax.plot(tr.t, tr.tau[:, i], lw=0.6, color=_TAU_COLORS[i], label=f"τ{i + 1}")
        for s in (1, -1):
            ax.axhline(s * limits[i], color=_TAU_COLORS[i], ls="--", lw=0.6)
    if xlabel:
        ax.set_xlabel("time [s]")


def _shade_force(ax: Axes, tr: Trace) -> None:
    t0 = force_start(tr)
    if t0 is not None:
        ax.axvspan(t0, float(tr.t[-1]), **_FORCE_SHADE)


def _visible(tr: Trace, window: tuple[float, float], y: np.ndarray) -> np.ndarray:
    m = (tr.t >= window[0]) & (tr.t <= window[1])
    return y[m]


_WORKSPACE = (("x", "m", 1.0), ("y", "mm", 1e3), ("phi", "mrad", 1e3))


def force_runs_figure(results: list[RunResult], title: str, contact: str = "") -> Figure:
    """IV-B/IV-D figure: a grid of ``len(FORCE_ROWS)`` rows by 2 columns per run — the
    run's full-time column (from LEAD_IN before force control to the end), then its impact
    zoom (:func:`impact_window`). Each axes is labelled ``"<row>/<full|zoom>/<run label>"``
    (``Axes.get_label``). Within a row, the full-time axes share one y range and the zoom
    axes another; the torque rows cover the largest ±τ_limit of the runs."""
    n = len(results)
    width = 6.2 * n + 0.4
    fig, axes = plt.subplots(
        len(FORCE_ROWS),
        2 * n,
        figsize=(width, 12.5),
        sharex="col",
        squeeze=False,
        gridspec_kw={"width_ratios": [3, 2] * n},
        layout="constrained",
    )
    rows: dict[tuple[str, str], list[list[np.ndarray]]] = {
        (row, kind): [] for row in FORCE_ROWS for kind in ("full", "zoom")
    }
    tau_max = max(max(r.torque_limits) for r in results)
    any_contact = False
    for j, r in enumerate(results):
        tr, fx = r.trace, r.run.fx
        windows = {"full": _full_window(tr), "zoom": impact_window(tr, fx)}
        tc = first_contact(tr, fx)
        any_contact = any_contact or tc is not None
        force_ref = np.where(tr.mode == int(RefMode.FORCE), fx, np.nan)
        series: dict[str, list[np.ndarray]] = {"force": [tr.force_filtered, force_ref, np.zeros(1)]}
        for k, (name, _, scale) in enumerate(_WORKSPACE):
            series[name] = [tr.X[:, k] * scale, tr.X_ref[:, k] * scale]
        series["torque"] = [tr.tau]
        for c, kind in enumerate(("full", "zoom")):
            col = axes[:, 2 * j + c]
            win = windows[kind]
            if kind == "full":
                col[0].set_title(r.run.label)
            elif tc is not None:
                col[0].set_title(f"impact: contact at {tc:.3f} s", fontsize=9)
            else:
                col[0].set_title("no contact: zoom on force start", fontsize=9)
            for row, ax in zip(FORCE_ROWS, col, strict=True):
                ax.set_label(f"{row}/{kind}/{r.run.label}")
                _shade_force(ax, tr)
                if tc is not None:
                    ax.axvline(tc, **_CONTACT_LINE)
                ax.grid(True, lw=0.3)
                rows[row, kind].append(
                    [_visible(tr, win, y) if y.shape[0] == tr.t.shape[0] else y for y in series[row]]
                )
            col[0].plot(tr.t, tr.force_filtered, lw=0.8, label="F_x (0.05 s LPF)")
            col[0].plot(tr.t, force_ref, "k--", lw=0.8, label="F_x^ref")
            for k, (name, _, scale) in enumerate(_WORKSPACE):
                ax = col[1 + k]
                ax.plot(tr.t, tr.X[:, k] * scale, lw=0.8, label=name)
                ax.plot(tr.t, tr.X_ref[:, k] * scale, "k--", lw=0.6, label=f"{name}^ref")
            _torques(col[4], tr, r.torque_limits)
            if j == 0:
                ylabels = ("force [N]", *(f"{nm} [{u}]" for nm, u, _ in _WORKSPACE), "torque [N m]")
                for ax, lab in zip(col, ylabels, strict=True):
                    ax.set_ylabel(lab)
                if kind == "full":
                    for ax in col:
                        ax.legend(fontsize=7, loc="upper right")
            col[-1].set_xlim(*win)
    for row in FORCE_ROWS:
        for c, kind in enumerate(("full", "zoom")):
            data = rows[row, kind]
            if row == "torque":
                data = [[*d, np.array([-tau_max, tau_max])] for d in data]
            _set_row_limits(axes[FORCE_ROWS.index(row), c::2], data, -0.5 if row == "force" else None)
    handles: list[Patch | Line2D] = [Patch(facecolor="0.9", edgecolor="0.6", label=FORCE_LABEL)]
    if any_contact:
        pct = f"{CONTACT_FRACTION * 100:g} %"
        handles.append(Line2D([], [], **_CONTACT_LINE, label=f"first contact (F_x LPF > {pct} F_x^ref)"))
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8)
    text, size = _title(title, contact, width)
    fig.suptitle(text, fontsize=size)
    return fig


def plot_force_runs(results: list[RunResult], path: Path, title: str, contact: str = "") -> Path:
    """:func:`force_runs_figure` saved as a PNG at ``path``."""
    return _save(force_runs_figure(results, title, contact), path)


def push_runs_figure(
    results: list[RunResult], title: str, windows: list[tuple[float, float, float]], contact: str = ""
) -> Figure:
    """IV-C figure: ``len(PUSH_ROWS)`` rows by one column per run, each axes labelled
    ``"<row>/<run label>"``; one y range per row across the runs. ``windows``: (start,
    stop, sign) of each push, shaded red (+y) or blue (-y) and named in the legend."""
    n = len(results)
    width = 4.2 * n + 0.4
    fig, axes = plt.subplots(3, n, figsize=(width, 8.0), sharex="col", squeeze=False, layout="constrained")
    tau_max = max(max(r.torque_limits) for r in results)
    for j, r in enumerate(results):
        tr = r.trace
        col = axes[:, j]
        col[0].set_title(r.run.label)
        for row, ax in zip(PUSH_ROWS, col, strict=True):
            ax.set_label(f"{row}/{r.run.label}")
            for a, b, s in windows:
                ax.axvspan(a, b, color="tab:red" if s > 0 else "tab:blue", **_PUSH_SHADE)
            ax.grid(True, lw=0.3)
        for i in range(3):
            col[0].plot(tr.t, tr.q[:, i], lw=0.8, color=_TAU_COLORS[i], label=f"q{i + 1}")
        _torques(col[2], tr, r.torque_limits)
        col[1].plot(tr.t, tr.X[:, 0], lw=0.8, label="x [m]")
        col[1].plot(tr.t, tr.X[:, 1], lw=0.8, label="y [m]")
        col[1].plot(tr.t, tr.X[:, 2], lw=0.8, label="φ [rad]")
        if j == 0:
            col[0].set_ylabel("joint angle [rad]")
            col[1].set_ylabel("workspace")
            col[2].set_ylabel("torque [N m]")
            for ax in col:
                ax.legend(fontsize=7, loc="upper right")
    _set_row_limits(axes[0], [[r.trace.q] for r in results], None)
    _set_row_limits(axes[1], [[r.trace.X] for r in results], None)
    _set_row_limits(axes[2], [[r.trace.tau, np.array([-tau_max, tau_max])] for r in results], None)
    signs = {s > 0 for _, _, s in windows}
    handles = [
        Patch(facecolor=color, alpha=0.3, label=label)
        for positive, color, label in ((True, "tab:red", PUSH_LABEL), (False, "tab:blue", PULL_LABEL))
        if positive in signs
    ]
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8)
    text, size = _title(title, contact, width)
    fig.suptitle(text, fontsize=size)
    return fig


def plot_push_runs(
    results: list[RunResult],
    path: Path,
    title: str,
    windows: list[tuple[float, float, float]],
    contact: str = "",
) -> Path:
    """:func:`push_runs_figure` saved as a PNG at ``path``."""
    return _save(push_runs_figure(results, title, windows, contact), path)


def write_figures(
    exp: ExperimentCfg, results: list[RunResult], out: Path, short: bool, contact: str = ""
) -> list[Path]:
    """IV-B/IV-D: one figure per force reference; IV-C: one figure per pushed link.
    ``contact``, when given, is appended to each suptitle."""
    timing = exp.short if short else exp.timing
    mine = [r for r in results if r.experiment == exp.name]
    paths = []
    if exp.second_phase == "force":
        for fx in sorted({r.run.fx for r in mine}):
            group = [r for r in mine if r.run.fx == fx]
            name = f"{exp.name}-{fx:g}N.png"
            title = f"{exp.name}: F_x^ref = {fx:g} N ({exp.description})"
            paths.append(plot_force_runs(group, out / name, title, contact))
    else:
        links = sorted({p.link for r in mine for p in r.run.pushes})
        for link in links:
            group = [r for r in mine if r.run.pushes and r.run.pushes[0].link == link]
            t0 = timing.force_from
            windows = [
                (p.start + t0, p.stop + t0, 1.0 if p.force[1] > 0 else -1.0) for p in group[0].run.pushes
            ]
            title = f"{exp.name}: push and pull on link {link} ({exp.description})"
            paths.append(plot_push_runs(group, out / f"{exp.name}-link{link}.png", title, windows, contact))
    return paths
