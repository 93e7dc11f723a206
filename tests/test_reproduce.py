"""The IV-B scenario's short variant (8 s: joint move, force control from 4 s) through the
whole CAN stack. The assertions are what the emulator showed when measured
(`hpfc reproduce --short`); each states its margin."""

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
    "the paper claims a lower peak than DRAC, not by how much; measured ratios 0.73 and 0.50"
)
def test_proposed_peak_force_is_below_dracs(results):
    # measured: 7.31 N vs 10.00 N at 2 N; 9.12 N vs 18.06 N at 5 N
    assert results["proposed-2N"].metrics.max_force_N < 0.85 * results["drac-2N"].metrics.max_force_N
    assert results["proposed-5N"].metrics.max_force_N < 0.6 * results["drac-5N"].metrics.max_force_N


def test_proposed_keeps_contact_at_5n_and_settles_on_the_reference(results):
    m = results["proposed-5N"].metrics
    assert m.contact_losses == 0  # measured 0 (DRAC: 1)
    assert abs(m.mean_force_error_N) < 0.01  # measured 0.0001 N over 6-8 s


@pytest.mark.regression_pin(
    "the paper shows tighter y and φ than DRAC, no number; measured y ratios 0.14 and 0.10"
)
def test_proposed_holds_y_and_phi_tighter_than_drac(results):
    # measured rms y 2.4 / 1.3 mm (proposed) against 16.8 / 13.3 mm (DRAC)
    for f in ("2N", "5N"):
        p, d = results[f"proposed-{f}"].metrics, results[f"drac-{f}"].metrics
        assert p.rms_y_mm < 0.3 * d.rms_y_mm and p.rms_phi_mrad < 0.3 * d.rms_phi_mrad


def test_outputs_are_written(results):
    r = results["proposed-2N"]
    data = np.genfromtxt(r.csv, delimiter=",", names=True)
    assert len(data) == 8000 and set(np.unique(data["mode"])) == {int(RefMode.JOINT), int(RefMode.FORCE)}
    table = format_table(list(results.values()))
    assert "iv_b proposed-2N" in table and "5.015" in table  # the paper's number beside ours


@pytest.fixture(scope="module")
def pushes(robot, ctrl_cfg):
    exp = load_experiment("iv_c")
    runs = {r.label: r for r in exp.runs}
    labels = ("proposed-l1", "proposed-l2", "proposed-l3", "hpfc-l3", "drac-l3")
    results = {lab: run_one(exp, runs[lab], robot, ctrl_cfg, load_bus(), short=True) for lab in labels}
    return {lab: push_results(r, exp.short) for lab, r in results.items()}, results


def test_iv_c_proposed_yields_monotonically_once_saturated(pushes):
    metrics, _ = pushes
    for lab in ("proposed-l1", "proposed-l2", "proposed-l3"):
        for _, _, m in metrics[lab]:
            assert m.saturated_before_yield and m.monotonic  # measured: all six pushes


@pytest.mark.regression_pin(
    "a saturated nonlinear plant: no closed form; measured at most 1.5 mrad and 1.9 s"
)
def test_iv_c_proposed_returns_without_overshoot_on_links_1_and_2(pushes):
    metrics, _ = pushes
    for lab in ("proposed-l1", "proposed-l2"):
        for _, _, m in metrics[lab]:
            assert m.overshoot_rad < 0.005  # measured 0, 0, 1.5 and 0.8 mrad
            assert m.settle_s < 2.5  # measured 1.4-1.9 s to within 5 mrad


@pytest.mark.regression_pin(
    "the return after a 14 N m push on link 3 is measured (5.5 mrad, 3.0 s); no analytic value"
)
def test_iv_c_after_link_3_only_the_proposed_returns_to_its_pose(pushes):
    """Push and pull on link 3 (14 N m against a 12.7 N m limit). Measured on the short
    variant: the proposed method has joint 3 back within 5 mrad of its pre-push angle 3.0 s
    after the pull (overshoot 0.28 rad on the way); HPFC runs away (joint angles beyond
    10 rad) and DRAC comes back to X0_ref on the other elbow branch."""
    metrics, results = pushes
    pull = metrics["proposed-l3"][1][2]
    assert pull.overshoot_rad < 0.5 and pull.settle_s < 3.5

    def final_offset(lab):
        tr = results[lab].trace
        i_hold = int(np.searchsorted(tr.t, 3.0 + 1.0))  # the pose before the first push
        return float(np.max(np.abs(tr.q[-1] - tr.q[i_hold])))

    assert final_offset("proposed-l3") < 0.02  # measured 5.5 mrad (all joints) at the end
    assert final_offset("hpfc-l3") > 1.0 and final_offset("drac-l3") > 1.0
