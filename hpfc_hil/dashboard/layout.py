"""Entity paths and the dashboard's blueprint.

Left: the arm seen from above (links, joints, the mount, the force on the load cell as an
arrow, the tip reference) over a text log of mode changes and faults. Right, three rows
of plots: F_x against F_x^ref and x, y, φ against their references; each joint's torque
against its limit lines; joint angles against their set points, the observer's
disturbance estimates τ̂_d and the loop's timing. Plots scroll over the last ``window``
seconds of loop time by default (drag the time cursor back to look at earlier data).
"""

from __future__ import annotations

import rerun.blueprint as rrb

TIMELINE = "loop_time"  #: duration timeline: the loop's time [s]
CYCLE = "cycle"  #: sequence timeline: the loop's cycle number

ARM = "arm"
ARM_POSE = "arm/pose"  #: links (a line strip) and joints (points)
ARM_FORCE = "arm/force"  #: the force on the load cell (an arrow at the tip) and the tip reference
ARM_MOUNT, ARM_BASE = "arm/mount", "arm/base"
EVENTS = "events"

#: one entity per plot, several series each (fewer chunks for the viewer to take in)
FORCE = "plots/force"  #: F_x, F_x^ref
POSE = {"x": "plots/x", "y": "plots/y", "phi": "plots/phi"}  #: measured, reference
TORQUE = ("plots/torque1", "plots/torque2", "plots/torque3")  #: τ_i, +limit, −limit
JOINTS = "plots/joints"  #: q1, q2, q3, q1^ref, q2^ref, q3^ref
OBSERVER = "plots/observer"  #: τ̂_d1, τ̂_d2, τ̂_d3
TIMING = "plots/timing"  #: wake-up latency, compute [µs]

#: every time-series entity and its number of series
SERIES = {
    FORCE: 2,
    **{p: 2 for p in POSE.values()},
    **{p: 3 for p in TORQUE},
    JOINTS: 6,
    OBSERVER: 3,
    TIMING: 2,
}


def _window(seconds: float) -> rrb.VisibleTimeRange:
    return rrb.VisibleTimeRange(
        TIMELINE,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-seconds),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )


def blueprint(window: float = 10.0) -> rrb.Blueprint:
    """The dashboard's layout; ``window``: seconds of loop time the plots show."""
    w = _window(window)

    def plot(origin: str, name: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, name=name, time_ranges=w)

    left = rrb.Vertical(
        rrb.Spatial2DView(
            origin=ARM,
            name="arm, top view (x right, y up)",
            visual_bounds=rrb.VisualBounds2D(x_range=[-0.15, 0.75], y_range=[-0.45, 0.45]),
        ),
        rrb.TextLogView(origin=EVENTS, name="modes and faults"),
        row_shares=[3, 1],
    )
    right = rrb.Vertical(
        rrb.Horizontal(
            plot(FORCE, "F_x vs F_x^ref [N]"),
            plot(POSE["x"], "x vs x^ref [m]"),
            plot(POSE["y"], "y vs y^ref [m]"),
            plot(POSE["phi"], "φ vs φ^ref [rad]"),
        ),
        rrb.Horizontal(*(plot(p, f"τ{i + 1} and its limits [N m]") for i, p in enumerate(TORQUE))),
        rrb.Horizontal(
            plot(JOINTS, "q vs q^ref [rad]"),
            plot(OBSERVER, "τ̂_d (IDOB) [N m]"),
            plot(TIMING, "loop timing [µs]"),
        ),
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[1, 2]),
        collapse_panels=True,
    )
