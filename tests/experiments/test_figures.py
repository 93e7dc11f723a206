"""The experiment figures on synthetic runs whose contact times are known by construction:
common y ranges across the controllers, the impact zoom, the legends and the titles."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from hpfc_hil.control import RefMode
from hpfc_hil.experiments import figures
from hpfc_hil.experiments.figures import (
    FORCE_LABEL,
    FORCE_ROWS,
    PULL_LABEL,
    PUSH_LABEL,
    PUSH_ROWS,
    force_runs_figure,
    push_runs_figure,
    write_figures,
)
from hpfc_hil.experiments.reproduce import RunResult
from hpfc_hil.experiments.scenario import ExperimentCfg, RunCfg, TimingCfg
from hpfc_hil.loop.trace import Trace
from sim_bus.scenario import PushCfg

TS = 0.004
DURATION, FORCE_FROM = 6.0, 2.0
CONTACT = "paper-hardware, load cell + mount 1e6 N/m, c = 2 N s/m, flexible joints"
TIMING = TimingCfg(duration=DURATION, force_from=FORCE_FROM, window=(4.0, 6.0))


def make_trace(fx: float, t_contact: float | None, scale: float, second: RefMode = RefMode.FORCE) -> Trace:
    """Joint move until FORCE_FROM, then ``second``. The low-passed force is zero until
    ``t_contact`` and rises to ``fx`` after it (with an overshoot); a spike of 3·fx during
    the joint move must not count as contact. ``scale`` sizes x, y, φ and τ."""
    t = np.arange(round(DURATION / TS)) * TS
    n = t.size
    mode = np.where(t >= FORCE_FROM, int(second), int(RefMode.JOINT)).astype(np.int8)
    f = np.zeros(n)
    f[(t > 0.5) & (t < 0.6)] = 3.0 * fx
    if t_contact is not None:
        s = t >= t_contact
        d = t[s] - t_contact
        f[s] = fx * (1.0 - np.exp(-d / 0.05)) + 2.0 * fx * (d / 0.1) * np.exp(1.0 - d / 0.1)
    X_ref = np.tile([0.45, 0.0, 0.0], (n, 1))
    X = X_ref + scale * np.column_stack(
        [0.01 * np.tanh(t - FORCE_FROM), 1e-3 * np.sin(t), 2e-3 * np.cos(3 * t)]
    )
    tau = scale * 0.5 * np.column_stack([np.sin(t + i) for i in range(3)])
    q = np.column_stack([0.3 * np.sin(scale * t + i) for i in range(3)])
    zeros = np.zeros((n, 3))
    return Trace(
        t=t,
        q=q,
        tau=tau,
        force=f,
        force_filtered=f,
        X=X,
        X_ref=X_ref,
        tau_d_hat=zeros,
        saturated=zeros,
        mode=mode,
    )


def make_result(
    label: str,
    fx: float,
    t_contact: float | None,
    scale: float,
    limits: tuple[float, float, float],
    experiment: str = "iv_x",
    pushes: tuple[PushCfg, ...] = (),
    second: RefMode = RefMode.FORCE,
) -> RunResult:
    run = RunCfg(label=label, controller="proposed", fx=fx, pushes=pushes)
    return RunResult(experiment, run, None, limits, None, 0.0, make_trace(fx, t_contact, scale, second))


@pytest.fixture(scope="module")
def runs() -> list[RunResult]:
    return [
        make_result("proposed-2N", 2.0, 2.6, 1.0, (4.0, 4.0, 2.0)),
        make_result("drac-2N", 2.0, 3.1, 3.0, (6.0, 6.0, 3.0)),
        make_result("hpfc-2N", 2.0, None, 0.5, (4.0, 4.0, 2.0)),
    ]


@pytest.fixture(scope="module")
def fig(runs: list[RunResult]) -> Iterator[Figure]:
    """Built once and only read by the tests (drawing 30 axes is what takes time)."""
    f = force_runs_figure(runs, "iv_x: F_x^ref = 2 N", contact=CONTACT)
    yield f
    plt.close(f)


def axes_by_label(fig: Figure) -> dict[str, Axes]:
    return {ax.get_label(): ax for ax in fig.axes}


def contact_time(tr: Trace, fx: float) -> float | None:
    """First cycle in force mode whose low-passed force exceeds 10 % of F_x^ref."""
    for k in range(tr.t.size):
        if tr.mode[k] == int(RefMode.FORCE) and tr.force_filtered[k] > 0.1 * fx:
            return float(tr.t[k])
    return None


def legend_texts(fig: Figure) -> list[str]:
    legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes)]
    return [t.get_text() for lg in legends if lg is not None for t in lg.get_texts()]


def test_write_figures_makes_one_figure_per_force_reference_titled_with_the_contact(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    saved: dict[Path, str] = {}

    def save(fig: Figure, path: Path) -> Path:  # rendering is tested below, once
        saved[path] = fig.get_suptitle()
        plt.close(fig)
        return path

    monkeypatch.setattr(figures, "_save", save)
    two = make_result("proposed-2N", 2.0, 2.6, 1.0, (4.0, 4.0, 2.0))
    five = make_result("proposed-5N", 5.0, 2.4, 1.0, (4.0, 4.0, 2.0))
    other = make_result("other", 2.0, 2.5, 1.0, (4.0, 4.0, 2.0), experiment="iv_y")
    exp = ExperimentCfg(name="iv_x", timing=TIMING, short=TIMING, runs=(two.run, five.run))
    paths = write_figures(exp, [two, five, other], tmp_path, True, contact=CONTACT)
    assert paths == [tmp_path / "iv_x-2N.png", tmp_path / "iv_x-5N.png"] == list(saved)
    assert saved[paths[1]].startswith("iv_x: F_x^ref = 5 N") and CONTACT in saved[paths[1]]


def test_the_positional_call_of_the_cli_still_works(tmp_path: Path):
    # hpfc_hil/cli/__init__.py: write_figures(exp, results, args.out, args.short), no contact string
    r = make_result("proposed-5N", 5.0, 2.4, 1.0, (4.0, 4.0, 2.0))
    exp = ExperimentCfg(name="iv_x", timing=TIMING, short=TIMING, runs=(r.run,))
    path = tmp_path / "sub" / "iv_x-5N.png"
    assert write_figures(exp, [r], tmp_path / "sub", False) == [path]
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def test_each_row_has_one_y_range_across_the_runs(fig: Figure, runs: list[RunResult]):
    by = axes_by_label(fig)
    for row in FORCE_ROWS:
        for kind in ("full", "zoom"):
            lims = [by[f"{row}/{kind}/{r.run.label}"].get_ylim() for r in runs]
            assert all(lim == pytest.approx(lims[0]) for lim in lims), (row, kind, lims)
    # the common range covers the largest run (drac-2N, three times the others) ...
    lo, hi = by["y/full/proposed-2N"].get_ylim()
    y_mm = runs[1].trace.X[:, 1] * 1e3
    assert lo <= y_mm.min() and hi >= y_mm.max()
    # ... and the largest torque limit of the runs, in both columns
    for kind in ("full", "zoom"):
        lo, hi = by[f"torque/{kind}/hpfc-2N"].get_ylim()
        assert lo <= -6.0 and hi >= 6.0


def test_zoom_spans_the_first_contact_after_force_starts(fig: Figure, runs: list[RunResult]):
    by = axes_by_label(fig)
    for r in runs[:2]:
        tc = contact_time(r.trace, r.run.fx)
        assert tc is not None and tc > FORCE_FROM  # the spike during the joint move is not it
        for row in FORCE_ROWS:
            lo, hi = by[f"{row}/zoom/{r.run.label}"].get_xlim()
            assert lo < tc < hi
            assert lo == pytest.approx(tc - 0.3) and hi == pytest.approx(tc + 1.5)
    # the two contacts are 0.5 s apart: each zoom is on its own run's impact
    assert by["force/zoom/proposed-2N"].get_xlim() != pytest.approx(by["force/zoom/drac-2N"].get_xlim())


def test_zoom_without_contact_starts_at_force_control(fig: Figure, runs: list[RunResult]):
    assert contact_time(runs[2].trace, runs[2].run.fx) is None
    lo, hi = axes_by_label(fig)["force/zoom/hpfc-2N"].get_xlim()
    assert lo == pytest.approx(FORCE_FROM - 0.3) and hi == pytest.approx(FORCE_FROM + 1.5)


def test_full_columns_show_the_force_phase(fig: Figure, runs: list[RunResult]):
    lo, hi = axes_by_label(fig)["x/full/proposed-2N"].get_xlim()
    assert lo == pytest.approx(FORCE_FROM - 2.0) and hi == pytest.approx(runs[0].trace.t[-1])


def test_legend_names_the_force_shading(fig: Figure):
    assert FORCE_LABEL in legend_texts(fig)


def test_suptitle_says_the_contact_model(fig: Figure, runs: list[RunResult]):
    title = fig.get_suptitle()
    assert title.startswith("iv_x: F_x^ref = 2 N") and CONTACT in title
    plain = force_runs_figure(runs[:1], "iv_x: F_x^ref = 2 N")
    try:
        assert plain.get_suptitle() == "iv_x: F_x^ref = 2 N"
    finally:
        plt.close(plain)


def push_runs() -> list[RunResult]:
    pushes = (
        PushCfg(link=2, start=0.5, stop=1.0, force=(0.0, 50.0)),
        PushCfg(link=2, start=2.0, stop=2.5, force=(0.0, -50.0)),
    )
    return [
        make_result(lab, 5.0, None, s, lim, experiment="iv_w", pushes=pushes, second=RefMode.WORKSPACE)
        for lab, s, lim in (("proposed-l2", 1.0, (4.0, 4.0, 2.0)), ("drac-l2", 3.0, (5.0, 5.0, 2.0)))
    ]


def test_push_figure_names_the_windows_and_shares_y_ranges():
    runs = push_runs()
    fig = push_runs_figure(
        runs, "iv_w: push and pull on link 2", [(2.5, 3.0, 1.0), (4.0, 4.5, -1.0)], CONTACT
    )
    try:
        texts = legend_texts(fig)
        assert PUSH_LABEL in texts and PULL_LABEL in texts
        assert CONTACT in fig.get_suptitle()
        by = axes_by_label(fig)
        for row in PUSH_ROWS:
            lims = [by[f"{row}/{r.run.label}"].get_ylim() for r in runs]
            assert lims[0] == pytest.approx(lims[1]), row
        lo, hi = by["torque/proposed-l2"].get_ylim()
        assert lo <= -5.0 and hi >= 5.0
    finally:
        plt.close(fig)


def test_write_figures_iv_c_writes_one_png_per_link(tmp_path: Path):
    runs = push_runs()
    exp = ExperimentCfg(
        name="iv_w", timing=TIMING, short=TIMING, runs=tuple(r.run for r in runs), second_phase="workspace"
    )
    paths = write_figures(exp, runs, tmp_path, True, contact=CONTACT)
    assert [p.name for p in paths] == ["iv_w-link2.png"] and paths[0].stat().st_size > 10_000
