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
ARM_LINKS, ARM_JOINTS, ARM_TIP_REF = "arm/links", "arm/joints", "arm/tip_ref"
ARM_FORCE, ARM_MOUNT, ARM_BASE = "arm/force", "arm/mount", "arm/base"
EVENTS = "events"

FORCE = ("plots/force/F_x", "plots/force/F_x_ref")
POSE = {
    "x": ("plots/x/x", "plots/x/x_ref"),
    "y": ("plots/y/y", "plots/y/y_ref"),
    "phi": ("plots/phi/phi", "plots/phi/phi_ref"),
}
TORQUE = tuple((f"plots/torque{i}/tau", f"plots/torque{i}/limit") for i in (1, 2, 3))
JOINTS = ("plots/joints/q", "plots/joints/q_ref")
OBSERVER = "plots/observer/tau_d"
TIMING = ("plots/timing/latency_us", "plots/timing/compute_us")

#: every time-series entity, for counting and tests
SERIES = (
    *FORCE,
    *(p for pair in POSE.values() for p in pair),
    *(p for pair in TORQUE for p in pair),
    *JOINTS,
    OBSERVER,
    *TIMING,
)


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
            plot("plots/force", "F_x vs F_x^ref [N]"),
            plot("plots/x", "x vs x^ref [m]"),
            plot("plots/y", "y vs y^ref [m]"),
            plot("plots/phi", "φ vs φ^ref [rad]"),
        ),
        rrb.Horizontal(*(plot(f"plots/torque{i}", f"τ{i} and its limits [N m]") for i in (1, 2, 3))),
        rrb.Horizontal(
            plot("plots/joints", "q vs q^ref [rad]"),
            plot("plots/observer", "τ̂_d (IDOB) [N m]"),
            plot("plots/timing", "loop timing [µs]"),
        ),
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[1, 2]),
        collapse_panels=True,
    )
