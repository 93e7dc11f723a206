"""The demo's figures against its own trace: the time to contact is from the first cycle
of force control to the first cycle whose raw load-cell force is above the contact
threshold — not to the first noisy sample (the emulated cell's noise, σ 0.01 N, made
``hpfc demo --bus`` report 0 ms). Short runs with DRAC, which reaches the wall in a few
hundred ms; the demo's progress goes to stderr and changes no figure."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hpfc_hil.control import RefMode
from hpfc_hil.experiments.demo import CONTACT_THRESHOLD_N, contact_index, demo, run_demo_over_bus, summarize

T_POSITION, T_FORCE = 2.0, 2.0


def _expected_contact_ms(trace) -> float:
    """From the trace alone: the first force-mode cycle above the threshold, in ms after
    the first force-mode cycle (cycles × T_s)."""
    force_mode = np.flatnonzero(trace.mode == int(RefMode.FORCE))
    above = force_mode[trace.force[force_mode] > CONTACT_THRESHOLD_N]
    Ts = trace.t[1] - trace.t[0]
    return float(round((above[0] - force_mode[0]) * Ts * 1e3, 6))


@pytest.fixture(scope="module")
def bus_run(robot, ctrl_cfg):
    return run_demo_over_bus(robot, ctrl_cfg, "drac", 2.0, T_POSITION, T_FORCE, progress_mode="off")


def test_time_to_contact_over_the_bus_is_the_first_cycle_above_the_threshold(bus_run, robot):
    trace = bus_run.run.trace
    figures = summarize(trace, robot, 2.0)
    expected = _expected_contact_ms(trace)
    assert figures["time_to_contact_ms"] > 0
    assert figures["time_to_contact_ms"] == expected
    # the cell's noise alone is nonzero from the first cycle of force control on: a bare
    # "force > 0" would have called that the touch
    i0 = int(np.argmax(trace.mode == int(RefMode.FORCE)))
    assert np.any(trace.force[i0 : i0 + 10] != 0.0)
    touch = contact_index(trace)
    assert touch is not None and np.all(np.abs(trace.force[i0:touch]) <= CONTACT_THRESHOLD_N)
    # the touch is a real one: the force reaches the reference afterwards
    assert trace.force[touch:].max() > 2.0


def test_demo_over_the_bus_reports_the_same_figures(bus_run, robot, ctrl_cfg):
    """demo_over_bus is run_demo_over_bus and summarize (the run is deterministic)."""
    from hpfc_hil.experiments.demo import demo_over_bus  # noqa: PLC0415

    figures = demo_over_bus(robot, ctrl_cfg, "drac", 2.0, T_POSITION, T_FORCE, progress_mode="off")
    assert figures["time_to_contact_ms"] == _expected_contact_ms(bus_run.run.trace)
    assert figures["frames_received"] == bus_run.frames_in


def test_no_contact_is_nan(robot, ctrl_cfg):
    # after the demo's 4 s joint move to X0_ref, the proposed method approaches at ~10 mm/s:
    # the wall 3 cm away is not touched within 1 s
    figures = demo(robot, ctrl_cfg, "proposed", 2.0, 4.0, 1.0, progress_mode="off")
    assert math.isnan(figures["time_to_contact_ms"])


def test_progress_goes_to_stderr_and_changes_no_figure(robot, ctrl_cfg, capsys, monkeypatch):
    import hpfc_hil.experiments.demo  # noqa: PLC0415
    from hpfc_hil.experiments.progress import Progress  # noqa: PLC0415

    quiet = demo(robot, ctrl_cfg, "drac", 2.0, T_POSITION, T_FORCE, progress_mode="off")
    capsys.readouterr()
    # lines from the first step on (no delay: this run takes less than the default's 2 s)
    monkeypatch.setattr(
        hpfc_hil.experiments.demo,
        "_demo_progress",
        lambda tp, tf, mode: Progress(tp + tf, "hpfc demo", "s simulated", decimals=1, mode=mode, delay=0.0),
    )
    loud = demo(robot, ctrl_cfg, "drac", 2.0, T_POSITION, T_FORCE, progress_mode="lines")
    out, err = capsys.readouterr()
    assert loud == pytest.approx(quiet, nan_ok=True) and list(loud) == list(quiet)
    assert out == ""
    lines = [ln for ln in err.splitlines() if ln.startswith("hpfc demo: ")]
    # a line each tenth of the 4 simulated seconds, the last at 100 %
    assert len(lines) == 10, err
    assert lines[-1].startswith("hpfc demo: 4.0/4.0 s simulated (100 %)")
