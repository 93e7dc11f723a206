"""Running an experiment scenario through the whole CAN stack, in lockstep.

Every run: the IDOB starts from q0_ref, the arm at the stretched singular pose
X(0) = [0.6, 0, 0]; a joint-space move to q0_ref; from ``force_from`` on, force control
on x with y and φ held (or, for IV-C, a workspace hold of X0_ref while the scenario's
pushes act on the links). The mount is put in place when force control starts (the
stretched start pose lies through it). Values reach the controller only through frames:
emulated CiA 402 drives and load cell, python-can virtual bus, ``ArmIO``.

Each run writes ``<label>.csv`` (full rate) and returns its :class:`RunMetrics`.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.bus_config import BusConfig
from hpfc_hil.config import ControllerConfig, RobotConfig
from hpfc_hil.control import References, RefMode, make_controller
from hpfc_hil.experiments.engine import Engine, EngineSpec
from hpfc_hil.experiments.metrics import PushMetrics, RunMetrics, compute, push_metrics
from hpfc_hil.experiments.progress import Progress
from hpfc_hil.experiments.scenario import ExperimentCfg, RunCfg, TimingCfg
from hpfc_hil.loop.lockstep import run_over_bus
from hpfc_hil.loop.trace import Phase, Trace
from hpfc_hil.paper import X0_REF, q0_reference
from sim_bus.in_process import in_process_arm
from sim_bus.pybullet_arm import PybulletArmPlant
from sim_bus.scenario import pushes_of

log = logging.getLogger(__name__)

CSV_COLUMNS = (
    "t,mode,q1,q2,q3,tau1,tau2,tau3,F,F_filt,x,y,phi,x_ref,y_ref,phi_ref,tau_d1,tau_d2,tau_d3,sat1,sat2,sat3,"
    "q_ref1,q_ref2,q_ref3,fx_ref"
)


@dataclass(frozen=True)
class RunResult:
    experiment: str
    run: RunCfg
    metrics: RunMetrics | None  #: None for a run without force control (IV-C)
    torque_limits: tuple[float, float, float]
    csv: Path | None
    wall_s: float
    trace: Trace


def configs_for(run: RunCfg, robot: RobotConfig, ctrl_cfg: ControllerConfig, bus: BusConfig):
    """The robot, controller and bus configs of one run: T_ref, force-law and torque-limit
    overrides. Lowered limits apply to the controller and to each drive's 0x6072 alike."""
    ctrl_cfg = dataclasses.replace(ctrl_cfg, pfc=dataclasses.replace(ctrl_cfg.pfc, t_ref=run.t_ref))
    if run.force_law != "config":
        ctrl_cfg = ctrl_cfg.with_force(law=run.force_law)
    if run.max_contact_stiffness > 0:
        ctrl_cfg = ctrl_cfg.with_force(max_contact_stiffness=run.max_contact_stiffness)
    if run.impact_inertia > 0:
        ctrl_cfg = ctrl_cfg.with_force(impact_inertia=run.impact_inertia)
    if run.torque_limits:
        robot = dataclasses.replace(robot, torque_limits=tuple(run.torque_limits))
        drives = tuple(
            dataclasses.replace(d, max_torque_permille=max(1, int(lim / d.joint_torque_per_permille)))
            for d, lim in zip(bus.drives, run.torque_limits, strict=True)
        )
        bus = dataclasses.replace(bus, drives=drives)
    return robot, ctrl_cfg, bus


def phases_for(exp: ExperimentCfg, run: RunCfg, timing: TimingCfg, q0) -> list[Phase]:
    second = (
        References(RefMode.FORCE, X=X0_REF, fx=run.fx)
        if exp.second_phase == "force"
        else References(RefMode.WORKSPACE, X=X0_REF)
    )
    return [
        Phase(timing.force_from, References(RefMode.JOINT, q=q0)),
        Phase(timing.duration - timing.force_from, second),
    ]


def write_csv(path: Path, tr: Trace) -> None:
    n = len(tr.t)
    q_ref = tr.q_ref if tr.q_ref is not None else np.full((n, 3), np.nan)
    fx_ref = tr.fx_ref if tr.fx_ref is not None else np.full(n, np.nan)
    cols = np.column_stack(
        [
            tr.t,
            tr.mode,
            tr.q,
            tr.tau,
            tr.force,
            tr.force_filtered,
            tr.X,
            tr.X_ref,
            tr.tau_d_hat,
            tr.saturated,
            q_ref,
            fx_ref,
        ]
    )
    np.savetxt(path, cols, delimiter=",", header=CSV_COLUMNS, comments="", fmt="%.9g")


def run_one(
    exp: ExperimentCfg,
    run: RunCfg,
    robot: RobotConfig,
    ctrl_cfg: ControllerConfig,
    bus: BusConfig,
    short: bool = False,
    out_dir: Path | None = None,
) -> RunResult:
    timing = exp.short if short else exp.timing
    robot_r, ctrl_r, bus_r = configs_for(run, robot, ctrl_cfg, bus)
    q0 = q0_reference(robot_r, ctrl_r.ik.elbow)
    p = exp.plant
    # push times count from the start of the second phase (so the short variant shares them)
    pushes = tuple(
        dataclasses.replace(u, start=u.start + timing.force_from, stop=u.stop + timing.force_from)
        for u in pushes_of((*exp.pushes, *run.pushes))
    )
    plant = PybulletArmPlant(
        robot_r,
        p.options(
            mount=exp.second_phase == "force",
            reference_pose=q0,
            mount_from=timing.force_from,
            pushes=pushes,
        ),
    )
    ctrl = make_controller(run.controller, robot_r, ctrl_r, run.gain_set)
    t0 = time.perf_counter()
    try:
        with in_process_arm(bus_r, plant) as arm:
            out = run_over_bus(
                ctrl,
                arm.io,
                phases_for(exp, run, timing, q0),
                plant.arm,
                robot_r.sample_time,
                q0,
                pump=arm.emulator.service,
            )
    finally:
        plant.close()
    wall = time.perf_counter() - t0
    tr = out.trace
    metrics = (
        compute(tr, robot_r.torque_limits, run.fx, tuple(timing.window))
        if exp.second_phase == "force"
        else None
    )
    csv = None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        csv = out_dir / f"{exp.name}-{run.label}.csv"
        write_csv(csv, tr)
    log.info("%s %s: %.0f s simulated in %.1f s", exp.name, run.label, timing.duration, wall)
    return RunResult(exp.name, run, metrics, tuple(robot_r.torque_limits), csv, wall, tr)  # type: ignore[arg-type]


def run_many(
    runs: list[tuple[ExperimentCfg, RunCfg]],
    robot: RobotConfig,
    ctrl_cfg: ControllerConfig,
    bus: BusConfig,
    short: bool = False,
    out_dir: Path | None = None,
    jobs: int = 1,
    progress: Callable[[int, ExperimentCfg, RunCfg, RunResult], None] | None = None,
    progress_mode: str | None = None,
    cluster: str | None = None,
) -> list[RunResult]:
    """:func:`run_one` for each run on an :class:`~hpfc_hil.experiments.engine.Engine`:
    ``jobs`` local worker processes (1: in this one), or the Dask scheduler at
    ``cluster``; the results in the order of ``runs``. Each run is its own plant, bus and
    controller and is seeded, so where it runs changes nothing but the wall time (a
    cluster's workers write the CSV files into ``out_dir`` on their machine: give a
    shared directory). ``progress`` is called in this process as each run finishes (its
    position in ``runs`` from 1).

    The runs done of the total, with the label of the one just finished, are shown on
    stderr as they finish (:class:`hpfc_hil.experiments.progress.Progress`; ``progress_mode``:
    ``"off"`` for none, None for ``$HPFC_PROGRESS`` or the default). EngineError: the
    cluster cannot be reached."""
    tasks = [(exp, run, robot, ctrl_cfg, bus, short, out_dir) for exp, run in runs]
    with (
        Engine(EngineSpec(jobs, cluster)) as engine,
        Progress(len(runs), "hpfc reproduce", "runs", mode=progress_mode, delay=0.0) as shown,
    ):

        def finished(i: int, r: RunResult) -> None:
            exp, run = runs[i]
            shown.advance(1, f"{exp.name} {run.label} in {r.wall_s:.1f} s")
            if progress is not None:
                progress(i + 1, exp, run, r)

        return engine.map(run_one_task, tasks, finished)


def run_one_task(exp, run, robot, ctrl_cfg, bus, short, out_dir) -> RunResult:
    """:func:`run_one` as an engine's task (positional arguments)."""
    return run_one(exp, run, robot, ctrl_cfg, bus, short=short, out_dir=out_dir)


def format_table(results: list[RunResult]) -> str:
    """The metrics of each run beside the paper's numbers."""
    from hpfc_hil.experiments.paper import PAPER  # noqa: PLC0415

    head = (
        f"{'run':24s} {'max F [N]':>16s} {'contact [ms]':>16s} {'mean F err [N]':>18s} "
        f"{'rms y [mm]':>10s} {'rms phi':>8s} {'peak tau/limit':>16s} {'sat':>6s} {'losses':>6s}"
    )
    lines = [
        head,
        " " * 24 + f" {'ours':>7s} {'paper':>8s} {'ours':>7s} {'paper':>8s} {'ours':>8s} {'paper':>9s}",
    ]
    for r in results:
        m = r.metrics
        if m is None:
            continue
        p = PAPER.get(r.run.paper)

        def paper(v: float | None, fmt: str) -> str:
            return format(v, fmt) if v is not None else "-".rjust(len(format(0.0, fmt)))

        name = f"{r.experiment} {r.run.label}"
        peaks = " ".join(f"{x:4.2f}" for x in m.peak_tau_ratio)
        lines.append(
            f"{name:24s} {m.max_force_N:7.3f} {paper(p and p.max_force_N, '8.3f')} "
            f"{m.contact_ms:7.0f} {paper(p and p.contact_ms, '8.0f')} "
            f"{m.mean_force_error_N:8.4f} {paper(p and p.mean_force_error_N, '9.4f')} "
            f"{m.rms_y_mm:10.3f} {m.rms_phi_mrad:8.2f} {peaks:>16s} "
            f"{m.saturated_share:6.3f} {m.contact_losses:6d}"
        )
    return "\n".join(lines)


def format_markdown(results: list[RunResult]) -> str:
    """The README's Results table: per force run, ours against the paper's max force,
    time to contact and mean force error, with the ratios, and the contact losses."""

    def ratio(ours: float, paper: float | None) -> str:
        return f"{ours / paper:.2f}" if paper else "—"

    lines = [
        "| run | max force [N] ours / paper | ratio | force on → contact [ms] ours / paper | ratio "
        "| mean F error [N] ours / paper | contact losses |",
        "|---|---|---|---|---|---|---|",
    ]
    from hpfc_hil.experiments.paper import PAPER  # noqa: PLC0415

    for r in results:
        m = r.metrics
        if m is None:
            continue
        p = PAPER.get(r.run.paper)
        pf = f"{p.max_force_N:.2f}" if p else "—"
        pc = f"{p.contact_ms:.0f}" if p else "—"
        pe = f"{p.mean_force_error_N:.4f}" if p and p.mean_force_error_N is not None else "—"
        lines.append(
            f"| {r.experiment} {r.run.label} | {m.max_force_N:.2f} / {pf} "
            f"| {ratio(m.max_force_N, p and p.max_force_N)} "
            f"| {m.contact_ms:.0f} / {pc} | {ratio(m.contact_ms, p and p.contact_ms)} "
            f"| {m.mean_force_error_N:.4f} / {pe} | {m.contact_losses} |"
        )
    return "\n".join(lines)


def push_results(r: RunResult, timing: TimingCfg) -> list[tuple[int, float, PushMetrics]]:
    """IV-C: (link, sign, metrics) of each push of a run."""
    out = []
    t0 = timing.force_from
    pushes = r.run.pushes
    if not pushes:
        return out
    i_first = int(np.searchsorted(r.trace.t, pushes[0].start + t0))
    for k, p in enumerate(pushes):
        j = p.link - 1
        until = pushes[k + 1].start + t0 if k + 1 < len(pushes) else timing.duration
        sign = 1.0 if p.force[1] > 0 else -1.0
        hold = float(r.trace.q[i_first, j])  # the pose held before the first push
        m = push_metrics(
            r.trace, j, p.start + t0, p.stop + t0, sign, r.torque_limits[j], until, p.ramp, hold=hold
        )
        out.append((p.link, sign, m))
    return out


def format_push_table(results: list[RunResult], timing: TimingCfg) -> str:
    lines = [
        f"{'run':24s} {'push':>5s} {'yield [rad]':>11s} {'saturated':>9s} {'monotonic':>9s} "
        f"{'overshoot [rad]':>15s} {'settle [s]':>10s}"
    ]
    for r in results:
        for link, sign, m in push_results(r, timing):
            name = f"{r.experiment} {r.run.label}"
            lines.append(
                f"{name:24s} {'+' if sign > 0 else '-'}l{link:<3d} {m.yield_rad:11.3f} "
                f"{'yes' if m.saturated_before_yield else 'no':>9s} {'yes' if m.monotonic else 'no':>9s} "
                f"{m.overshoot_rad:15.4f} {m.settle_s:10.2f}"
            )
    return "\n".join(lines)
