"""Telemetry rows → Rerun columns: one ``send_columns`` call per entity and batch.

:class:`TelemetryLogger` takes record arrays of :data:`hpfc_hil.telemetry.DTYPE` (one
row per cycle) and sends them on two timelines, ``loop_time`` (the loop's time, a
duration) and ``cycle``. Every plotted value goes at full rate; the arm drawing goes at
``arm_rate`` Hz (a picture per cycle would be 1000 line strips a second for the eye to
see 60 of) and the limit lines at 10 Hz. Mode changes, seen in the rows, become lines of
the text log; so do fault reasons, given by :meth:`TelemetryLogger.event`.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from hpfc_hil.config import RobotConfig
from hpfc_hil.dashboard import layout as lay
from hpfc_hil.telemetry import MODES

#: joint colours (1, 2, 3), reference in a lighter shade of the same
RGB = ((31, 119, 180), (214, 39, 40), (44, 160, 44))
REF = ((140, 190, 230), (240, 150, 150), (150, 215, 150))
GREY, ORANGE = (150, 150, 150), (255, 127, 14)

FORCE_ARROW_M_PER_N = 0.01  #: arrow length per newton on the load cell [m/N]
#: Rerun's 2D views have y pointing down (image coordinates); the arm is drawn with y up
FLIP = np.array([1.0, -1.0])


def _level(mode: str) -> str:
    return "ERROR" if mode == "fault" else "WARN" if mode == "stopped" else "INFO"


class TelemetryLogger:
    def __init__(self, rec: rr.RecordingStream, robot: RobotConfig, arm_rate: float = 50.0):
        self.rec, self.robot = rec, robot
        self.lengths = np.asarray(robot.links.lengths, dtype=float)
        self.limits = np.asarray(robot.torque_limits, dtype=float)
        self.arm_every = max(1, round(1.0 / (arm_rate * robot.sample_time)))
        self.limit_every = max(1, round(0.1 / robot.sample_time))
        self.last_mode: int | None = None
        self.rows_sent = 0

    # --- static parts: series names and colours, the mount, the base --------------------
    def static(self, mount_x: float | None = 0.48, mount_size: tuple[float, float] = (0.10, 0.30)) -> None:
        log = self.rec.log
        log(lay.FORCE[0], rr.SeriesLines(names="F_x (low-passed)", colors=ORANGE, widths=1.5), static=True)
        log(lay.FORCE[1], rr.SeriesLines(names="F_x^ref", colors=GREY, widths=1.0), static=True)
        for name, (meas, ref) in lay.POSE.items():
            log(meas, rr.SeriesLines(names=name, colors=RGB[0], widths=1.5), static=True)
            log(ref, rr.SeriesLines(names=f"{name}^ref", colors=GREY, widths=1.0), static=True)
        for i, (tau, lim) in enumerate(lay.TORQUE):
            log(tau, rr.SeriesLines(names=f"τ{i + 1}", colors=RGB[i], widths=1.5), static=True)
            log(lim, rr.SeriesLines(names=["+limit", "−limit"], colors=[GREY, GREY], widths=1.0), static=True)
        q_lines = rr.SeriesLines(names=["q1", "q2", "q3"], colors=list(RGB), widths=1.5)
        log(lay.JOINTS[0], q_lines, static=True)
        log(
            lay.JOINTS[1],
            rr.SeriesLines(names=["q1^ref", "q2^ref", "q3^ref"], colors=list(REF), widths=1.0),
            static=True,
        )
        log(lay.OBSERVER, rr.SeriesLines(names=["τ̂_d1", "τ̂_d2", "τ̂_d3"], colors=list(RGB)), static=True)
        log(lay.TIMING[0], rr.SeriesLines(names="wake-up latency", colors=RGB[0]), static=True)
        log(lay.TIMING[1], rr.SeriesLines(names="compute", colors=RGB[1]), static=True)
        log(lay.ARM_BASE, rr.Points2D([[0.0, 0.0]], radii=0.015, colors=GREY, labels="base"), static=True)
        if mount_x is not None:
            depth, width = mount_size
            log(
                lay.ARM_MOUNT,
                rr.Boxes2D(
                    centers=[[mount_x + depth / 2, 0.0]],
                    half_sizes=[[depth / 2, width / 2]],
                    colors=GREY,
                    labels="mount",
                ),
                static=True,
            )

    # --- events ---------------------------------------------------------------------------
    def event(self, t: float, text: str, level: str = "INFO") -> None:
        """One line of the text log at loop time ``t`` [s]."""
        self.rec.send_columns(
            lay.EVENTS,
            indexes=[rr.TimeColumn(lay.TIMELINE, duration=[t])],
            columns=rr.TextLog.columns(text=[text], level=[level]),
        )

    def _mode_changes(self, rows: np.ndarray) -> None:
        modes = rows["mode"].astype(int)
        prev = np.concatenate([[modes[0] if self.last_mode is None else self.last_mode], modes[:-1]])
        idx = np.flatnonzero(modes != prev)
        if self.last_mode is None:
            idx = np.concatenate([[0], idx])
        if idx.size:
            texts, levels = [], []
            for i in idx:
                before = "" if (i == 0 and self.last_mode is None) else f"{MODES[prev[i]]} → "
                texts.append(f"cycle {int(rows['cycle'][i])}: mode {before}{MODES[modes[i]]}")
                levels.append(_level(MODES[modes[i]]))
            self.rec.send_columns(
                lay.EVENTS,
                indexes=[rr.TimeColumn(lay.TIMELINE, duration=rows["t"][idx])],
                columns=rr.TextLog.columns(text=texts, level=levels),
            )
        self.last_mode = int(modes[-1])

    # --- the batch --------------------------------------------------------------------------
    def send(self, rows: np.ndarray) -> None:
        """Send one batch of telemetry rows (cycle order)."""
        if rows.size == 0:
            return
        send = self.rec.send_columns
        t = rows["t"].astype(float)
        idx = [rr.TimeColumn(lay.TIMELINE, duration=t), rr.TimeColumn(lay.CYCLE, sequence=rows["cycle"])]

        def series(path: str, values: np.ndarray) -> None:
            send(path, indexes=idx, columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=float)))

        series(lay.FORCE[0], rows["force"])
        series(lay.FORCE[1], rows["fx_ref"])
        for k, (meas, ref) in enumerate(lay.POSE.values()):
            series(meas, rows["X_hat"][:, k])
            series(ref, rows["X_ref"][:, k])
        for i, (tau, _) in enumerate(lay.TORQUE):
            series(tau, rows["tau"][:, i])
        series(lay.JOINTS[0], rows["q_hat"])
        series(lay.JOINTS[1], rows["q_ref"])
        series(lay.OBSERVER, rows["tau_d_hat"])
        series(lay.TIMING[0], rows["latency"] * 1e6)
        series(lay.TIMING[1], rows["compute"] * 1e6)
        self._limits(rows)
        self._arm(rows)
        self._mode_changes(rows)
        self.rows_sent += rows.size

    def _limits(self, rows: np.ndarray) -> None:
        pick = rows["cycle"] % self.limit_every == 0
        if not pick.any():
            return
        t = rows["t"][pick].astype(float)
        idx = [rr.TimeColumn(lay.TIMELINE, duration=t)]
        for i, (_, lim) in enumerate(lay.TORQUE):
            vals = np.tile([self.limits[i], -self.limits[i]], (t.size, 1))
            self.rec.send_columns(lim, indexes=idx, columns=rr.Scalars.columns(scalars=vals))

    def joint_points(self, q: np.ndarray) -> np.ndarray:
        """Base, elbow 1, elbow 2 and tip for each row of ``q`` (n × 3) → n × 4 × 2 [m],
        in the arm's frame (x right, y up)."""
        a = np.cumsum(q, axis=1)
        steps = np.stack([np.cos(a), np.sin(a)], axis=2) * self.lengths[None, :, None]
        pts = np.zeros((q.shape[0], 4, 2))
        pts[:, 1:] = np.cumsum(steps, axis=1)
        return pts

    def _arm(self, rows: np.ndarray) -> None:
        pick = rows["cycle"] % self.arm_every == 0
        if not pick.any():
            return
        sub = rows[pick]
        n = sub.size
        idx = [rr.TimeColumn(lay.TIMELINE, duration=sub["t"].astype(float))]
        pts = self.joint_points(sub["q_hat"].astype(float)) * FLIP  # drawn with y up
        send = self.rec.send_columns
        send(
            lay.ARM_LINKS,
            indexes=idx,
            columns=rr.LineStrips2D.columns(strips=list(pts), radii=[0.008] * n).partition([1] * n),
        )
        send(
            lay.ARM_JOINTS,
            indexes=idx,
            columns=rr.Points2D.columns(
                positions=pts[:, :3].reshape(-1, 2), radii=[0.012] * (3 * n)
            ).partition([3] * n),
        )
        tip = pts[:, 3]
        send(
            lay.ARM_FORCE,
            indexes=idx,
            columns=rr.Arrows2D.columns(
                origins=tip,
                vectors=np.column_stack([sub["force"] * FORCE_ARROW_M_PER_N, np.zeros(n)]),
                colors=[ORANGE] * n,
            ),
        )
        send(
            lay.ARM_TIP_REF,
            indexes=idx,
            columns=rr.Points2D.columns(
                positions=sub["X_ref"][:, :2].astype(float) * FLIP, radii=[0.006] * n
            ),
        )
