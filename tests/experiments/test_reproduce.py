"""The IV-B and IV-C scenarios' short variants through the whole CAN stack, on the
`paper-fit` emulator profile (the emulator fitted to the paper's Table IV-B by
`hpfc calibrate config/calibration/paper_iv_b.yaml`). IV-B: 38 s, joint move, force
control from 4 s, the proposed method with the paper's K_f = 10 F_x^ref and the baselines
with the paper's gains; the adaptive K_f in rows of its own. The IV-B assertions are the
issue's targets against the paper's numbers; the IV-C ones are what the emulator showed
when measured (`hpfc reproduce iv_c --short`), each with its margin."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.bus_config import load_bus
from hpfc_hil.control import RefMode
from hpfc_hil.experiments.paper import PAPER
from hpfc_hil.experiments.reproduce import format_table, push_results, run_one
from hpfc_hil.experiments.scenario import load_experiment

LABELS = ("proposed-2N", "hpfc-2N", "drac-2N", "proposed-5N", "hpfc-5N", "drac-5N", "adaptive-2N")


@pytest.fixture(scope="module")
def results(robot, ctrl_cfg, tmp_path_factory):
    exp = load_experiment("iv_b")
    runs = {r.label: r for r in exp.runs}
    out = tmp_path_factory.mktemp("iv_b")
    return {
        lab: run_one(exp, runs[lab], robot, ctrl_cfg, load_bus(), short=True, out_dir=out) for lab in LABELS
    }


def test_every_run_stays_within_the_torque_limits(results):
    for r in results.values():
        assert np.all(np.abs(r.trace.tau) <= np.array(r.torque_limits) * (1 + 1e-12))


def test_on_paper_fit_table_iv_b_peaks_and_times_to_contact_are_the_papers_within_25_percent(results):
    """The fit's target, through the whole CAN stack from the singular start pose (the
    fit itself runs from rest at q0_ref without the bus)."""
    for lab in LABELS[:6]:
        m, p = results[lab].metrics, PAPER[results[lab].run.paper]
        assert m.max_force_N == pytest.approx(p.max_force_N, rel=0.25), lab
        assert m.contact_ms == pytest.approx(p.contact_ms, rel=0.25), lab


def test_the_proposed_method_touches_without_a_contact_loss(results):
    for lab in ("proposed-2N", "proposed-5N"):
        assert results[lab].metrics.contact_losses == 0, lab


def test_the_adaptive_law_caps_the_approach_speed(results, robot, ctrl_cfg):
    """The adaptive K_f: the tip moves toward the mount no faster than the approach speed
    it derives from the run's declared contact class (5 % for the tip's accelerations,
    over 50 ms), so the touch cannot come before gap / v_a; the paper's constant K_f
    arrives within 0.7 s."""
    from hpfc_hil.control import ProposedController  # noqa: PLC0415
    from hpfc_hil.experiments.demo import q0_reference  # noqa: PLC0415
    from hpfc_hil.experiments.scenario import load_experiment  # noqa: PLC0415
    from sim_bus.plant_profiles import load_profile  # noqa: PLC0415

    prof = load_profile("paper-fit")
    gap = prof.mount_x - 0.45 - 0.005
    run = next(r for r in load_experiment("iv_b").runs if r.label == "adaptive-2N")
    cfg = ctrl_cfg.with_force(
        law="adaptive", max_contact_stiffness=run.max_contact_stiffness, impact_inertia=run.impact_inertia
    )
    v_a = ProposedController(robot, cfg).derived_approach_speed(q0_reference(robot, cfg.ik.elbow))
    assert 0.05 < v_a < 0.2  # a compliant class: far faster than the steel mount's ~10 mm/s
    tr = results["adaptive-2N"].trace
    x = tr.X[tr.mode == int(RefMode.FORCE), 0]
    v = (x[50:] - x[:-50]) / (50 * 1e-3)
    assert 0.5 * v_a < v.max() <= 1.05 * v_a
    touch = results["adaptive-2N"].metrics.contact_ms
    assert touch >= 1e3 * gap / v_a
    assert results["proposed-2N"].metrics.contact_ms < 700


def test_outputs_are_written(results):
    r = results["proposed-2N"]
    data = np.genfromtxt(r.csv, delimiter=",", names=True)
    assert len(data) == 38000 and set(np.unique(data["mode"])) == {int(RefMode.JOINT), int(RefMode.FORCE)}
    table = format_table(list(results.values()))
    assert "iv_b proposed-2N" in table and "5.015" in table  # the paper's number beside ours


@pytest.fixture(scope="module")
def pushes(robot, ctrl_cfg):
    exp = load_experiment("iv_c")
    runs = {r.label: r for r in exp.runs}
    labels = ("proposed-l1", "proposed-l2", "hpfc-l2", "drac-l2")
    results = {lab: run_one(exp, runs[lab], robot, ctrl_cfg, load_bus(), short=True) for lab in labels}
    return {lab: push_results(r, exp.short) for lab, r in results.items()}, results


def test_iv_c_proposed_yields_monotonically_once_saturated(pushes):
    metrics, _ = pushes
    for lab in ("proposed-l1", "proposed-l2"):
        for _, _, m in metrics[lab]:
            assert m.saturated_before_yield and m.monotonic  # measured: all four pushes


def _final_offset(result) -> float:
    """The largest joint offset at the end from the pose before the first push, each
    wrapped to (-π, π] (a joint that went round once is back where it was)."""
    tr = result.trace
    i_hold = int(np.searchsorted(tr.t, 3.0 + 1.0))
    d = tr.q[-1] - tr.q[i_hold]
    return float(np.max(np.abs((d + np.pi) % (2 * np.pi) - np.pi)))


@pytest.mark.regression_pin(
    "a saturated nonlinear plant: no closed form; measured 0.2 and 0.7 mrad at the end, link 1 "
    "without overshoot, link 2 with 0.19 rad after the push"
)
def test_iv_c_proposed_comes_back_after_pushes_on_links_1_and_2(pushes):
    metrics, results = pushes
    for _, _, m in metrics["proposed-l1"]:
        assert m.overshoot_rad < 0.005 and m.settle_s < 3.0  # measured 0 rad, 2.2 / 2.0 s
    assert _final_offset(results["proposed-l1"]) < 0.005
    assert _final_offset(results["proposed-l2"]) < 0.005


@pytest.mark.regression_pin(
    "the return after a 23 N m push on link 2 is measured: within 2 mrad for all three on paper-fit"
)
def test_iv_c_after_link_2_every_controller_comes_back(pushes):
    """Push and pull on link 2 (23 N m against a 20.7 N m limit), `paper-fit`: all three
    end where they started (a prediction: IV-C is not in the fit)."""
    _, results = pushes
    for lab in ("proposed-l2", "hpfc-l2", "drac-l2"):
        assert _final_offset(results[lab]) < 0.005, lab
