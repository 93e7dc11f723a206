"""Telemetry rows → Rerun columns: one ``send_columns`` call per entity and batch.

:class:`TelemetryLogger` takes record arrays of :data:`hpfc_hil.service.telemetry.DTYPE` (one
row per cycle) and sends them on two timelines, ``loop_time`` (the loop's time, a
duration) and ``cycle``. Each plot is one entity with several series (fewer, larger
chunks for the viewer). Every plotted value goes at ``rate`` (default: every cycle); the
arm drawing at ``arm_rate`` Hz (a picture per cycle would be 1000 line strips a second
for the eye to see 60 of). Mode changes, seen in the rows, become lines of
the text log; so do fault reasons, given by :meth:`TelemetryLogger.event`.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from hpfc_hil.config import RobotConfig
from hpfc_hil.dashboard import layout as lay
from hpfc_hil.dashboard.events import mode_changes

#: joint colours (1, 2, 3), reference in a lighter shade of the same
RGB = ((31, 119, 180), (214, 39, 40), (44, 160, 44))
REF = ((140, 190, 230), (240, 150, 150), (150, 215, 150))
GREY, ORANGE, ARM_BLUE = (150, 150, 150), (255, 127, 14), (70, 90, 200)

FORCE_ARROW_M_PER_N = 0.01  #: arrow length per newton on the load cell [m/N]
#: Rerun's 2D views have y pointing down (image coordinates); the arm is drawn with y up
FLIP = np.array([1.0, -1.0])


class TelemetryLogger:
    def __init__(
        self, rec: rr.RecordingStream, robot: RobotConfig, arm_rate: float = 50.0, rate: float | None = None
    ):
        """``rate``: plotted samples per second (None: every cycle); a live web viewer with
        software rendering keeps up with fewer than 1000 a second, a file wants them all."""
        self.rec, self.robot = rec, robot
        self.every = 1 if rate is None else max(1, round(1.0 / (rate * robot.sample_time)))
        self.lengths = np.asarray(robot.links.lengths, dtype=float)
        self.limits = np.asarray(robot.torque_limits, dtype=float)
        self.arm_every = max(1, round(1.0 / (arm_rate * robot.sample_time)))
        self.last_mode: int | None = None
        self.rows_in = 0  #: rows given to :meth:`send`
        self.rows_sent = 0  #: rows sent (after the rate's decimation)

    # --- static parts: series names and colours, the mount, the base --------------------
    def static(self, mount_x: float | None = 0.48, mount_size: tuple[float, float] = (0.10, 0.30)) -> None:
        def lines(path: str, names: list[str], colors: list, widths: list[float]) -> None:
            self.rec.log(path, rr.SeriesLines(names=names, colors=colors, widths=widths), static=True)

        lines(lay.FORCE, ["F_x (low-passed)", "F_x^ref"], [ORANGE, GREY], [1.5, 1.0])
        for name, path in lay.POSE.items():
            lines(path, [name, f"{name}^ref"], [RGB[0], GREY], [1.5, 1.0])
        for i, path in enumerate(lay.TORQUE):
            lines(path, [f"τ{i + 1}", "+limit", "−limit"], [RGB[i], GREY, GREY], [1.5, 1.0, 1.0])
        lines(
            lay.JOINTS, ["q1", "q2", "q3", "q1^ref", "q2^ref", "q3^ref"], [*RGB, *REF], [1.5] * 3 + [1.0] * 3
        )
        lines(lay.OBSERVER, ["τ̂_d1", "τ̂_d2", "τ̂_d3"], list(RGB), [1.5] * 3)
        lines(lay.TIMING, ["wake-up latency", "compute"], [RGB[0], RGB[1]], [1.0, 1.0])
        self.rec.log(
            lay.ARM_BASE, rr.Points2D([[0.0, 0.0]], radii=0.015, colors=GREY, labels="base"), static=True
        )
        if mount_x is not None:
            depth, width = mount_size
            self.rec.log(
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
        changes, self.last_mode = mode_changes(rows, self.last_mode)
        if changes:
            idx = [i for i, _, _ in changes]
            self.rec.send_columns(
                lay.EVENTS,
                indexes=[rr.TimeColumn(lay.TIMELINE, duration=rows["t"][idx])],
                columns=rr.TextLog.columns(
                    text=[t for _, t, _ in changes], level=[lv for _, _, lv in changes]
                ),
            )

    # --- the batch --------------------------------------------------------------------------
    def send(self, rows: np.ndarray) -> None:
        """Send one batch of telemetry rows (cycle order)."""
        if rows.size == 0:
            return
        self._mode_changes(rows)  # from every row, whatever the rate
        n_in = rows.size
        if self.every > 1:
            rows = rows[rows["cycle"] % self.every == 0]
            if rows.size == 0:
                return
        t = rows["t"].astype(float)
        idx = [rr.TimeColumn(lay.TIMELINE, duration=t), rr.TimeColumn(lay.CYCLE, sequence=rows["cycle"])]

        def series(path: str, *cols: np.ndarray) -> None:
            values = np.column_stack([np.asarray(c, dtype=float) for c in cols])
            self.rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=values))

        series(lay.FORCE, rows["force"], rows["fx_ref"])
        for k, path in enumerate(lay.POSE.values()):
            series(path, rows["X_hat"][:, k], rows["X_ref"][:, k])
        ones = np.ones(rows.size)
        for i, path in enumerate(lay.TORQUE):
            series(path, rows["tau"][:, i], ones * self.limits[i], ones * -self.limits[i])
        series(lay.JOINTS, rows["q_hat"], rows["q_ref"])
        series(lay.OBSERVER, rows["tau_d_hat"])
        series(lay.TIMING, rows["latency"] * 1e6, rows["compute"] * 1e6)
        self._arm(rows)
        self.rows_sent += rows.size
        self.rows_in += n_in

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
        strips = rr.LineStrips2D.columns(strips=list(pts), radii=[0.008] * n, colors=[ARM_BLUE] * n)
        joints = rr.Points2D.columns(positions=pts[:, :3].reshape(-1, 2), radii=[0.012] * (3 * n))
        self.rec.send_columns(
            lay.ARM_POSE, indexes=idx, columns=[*strips.partition([1] * n), *joints.partition([3] * n)]
        )
        arrow = rr.Arrows2D.columns(
            origins=pts[:, 3],
            vectors=np.column_stack([sub["force"] * FORCE_ARROW_M_PER_N, np.zeros(n)]),
            colors=[ORANGE] * n,
        )
        tip_ref = rr.Points2D.columns(positions=sub["X_ref"][:, :2].astype(float) * FLIP, radii=[0.006] * n)
        self.rec.send_columns(lay.ARM_FORCE, indexes=idx, columns=[*arrow, *tip_ref])
