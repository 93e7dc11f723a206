"""The IV-B and IV-C scenarios' short variants through the whole CAN stack, on the
`paper-hardware` emulator profile (IV-B: 38 s, joint move, force control from 4 s, the
proposed method with the adaptive K_f approaching at 2 mm/s: the touch 23.7 s later).
The assertions are what the emulator showed when measured (`hpfc reproduce --short`);
each states its margin."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.bus_config import load_bus
from hpfc_hil.control import RefMode
from hpfc_hil.experiments.reproduce import format_table, push_results, run_one
from hpfc_hil.experiments.scenario import load_experiment

LABELS = ("proposed-2N", "drac-2N", "proposed-5N", "drac-5N")


@pytest.fixture(scope="module")
def results(robot, ctrl_cfg, tmp_path_factory):
    exp = load_experiment("iv_b")
    runs = {r.label: r for r in exp.runs}
    out = tmp_path_factory.mktemp("iv_b")
    return {
        lab: run_one(exp, runs[lab], robot, ctrl_cfg, load_bus(), short=True, out_dir=out) for lab in LABELS
    }


def test_proposed_never_commands_torque_beyond_the_limits(results):
    for lab in ("proposed-2N", "proposed-5N"):
        r = results[lab]
        assert np.all(np.abs(r.trace.tau) <= np.array(r.torque_limits))


@pytest.mark.regression_pin(
    "the paper claims a lower peak than DRAC, not by how much; measured ratios 0.13 and 0.10"
)
def test_proposed_peak_force_is_below_dracs(results):
    # measured: 2.7 N vs 112.8 N at 2 N; 4.4 N vs 155.4 N at 5 N
    assert results["proposed-2N"].metrics.max_force_N < 0.3 * results["drac-2N"].metrics.max_force_N
    assert results["proposed-5N"].metrics.max_force_N < 0.3 * results["drac-5N"].metrics.max_force_N


def test_the_adaptive_law_caps_the_approach_speed(results, ctrl_cfg):
    """4.5 cm from X0_ref to the mount (face 0.50 m, tip radius 5 mm) at no more than
    approach_speed: the touch cannot come before 4.5 cm / v_a after force on (measured
    23.68 s at 2 mm/s; the tip needs a moment to reach v_a). DRAC, with K_f = 10 F_x^ref,
    arrives within 0.4 s."""
    v_a = ctrl_cfg.force.approach_speed
    for f in ("2N", "5N"):
        assert results[f"proposed-{f}"].metrics.contact_ms >= 1e3 * 0.045 / v_a
        assert results[f"drac-{f}"].metrics.contact_ms < 500


@pytest.mark.regression_pin(
    "the emulator's stiff contact: a constant-gain force loop bounces; measured 29 and 45 losses"
)
def test_drac_bounces_on_the_stiff_mount_and_the_proposed_holds_it_unsaturated(results):
    for f in ("2N", "5N"):
        assert results[f"drac-{f}"].metrics.contact_losses >= 5
        # the adaptive K_f with the 2 mm/s approach: no contact loss after the touch, and
        # torques far from the limits (measured 0.03 and 0.04)
        assert results[f"proposed-{f}"].metrics.contact_losses == 0
        assert max(results[f"proposed-{f}"].metrics.peak_tau_ratio) < 0.3


@pytest.mark.regression_pin(
    "the paper shows tighter y and φ than DRAC, no number; measured y ratios 0.06 and 0.01"
)
def test_proposed_holds_y_and_phi_tighter_than_drac(results):
    # measured rms y 0.09 / 0.10 mm (proposed) against 6.9 / 40.6 mm (DRAC)
    for f in ("2N", "5N"):
        p, d = results[f"proposed-{f}"].metrics, results[f"drac-{f}"].metrics
        assert p.rms_y_mm < 0.3 * d.rms_y_mm and p.rms_phi_mrad < 0.3 * d.rms_phi_mrad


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
    "the return after a 23 N m push on link 2 is measured; HPFC ends 1.9 rad away, DRAC a turn later"
)
def test_iv_c_after_link_2_hpfc_does_not_come_back(pushes):
    """Push and pull on link 2 (23 N m against a 20.7 N m limit), `paper-hardware`: the
    proposed method and DRAC end where they started (DRAC after joint 2 went round once);
    HPFC ends 1.9 rad away (joint angles beyond 14 rad on the way)."""
    _, results = pushes
    assert _final_offset(results["proposed-l2"]) < 0.005
    assert _final_offset(results["drac-l2"]) < 0.05
    assert _final_offset(results["hpfc-l2"]) > 1.0
