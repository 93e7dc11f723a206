"""The paper's figures computed from traces whose answers are known by construction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hpfc_hil.experiments.metrics import compute, contact_losses
from hpfc_hil.loop.trace import Trace

TS = 1e-3


def synthetic(n=4000, i_force=1000, i_contact=1522):
    t = np.arange(n) * TS
    mode = np.where(np.arange(n) >= i_force, 2, 0).astype(np.int8)
    force = np.zeros(n)
    force[i_contact:] = 2.0
    ff = force.copy()
    ff[i_contact + 100] = 5.0152  # the peak
    X = np.zeros((n, 3))
    X[:, 1] = 0.001 * np.sin(np.arange(n))  # rms 0.707 mm
    X[:, 2] = 0.002
    tau = np.zeros((n, 3))
    tau[2000, 0] = 20.736
    tau[2001, 2] = -6.336
    sat = np.zeros((n, 3))
    sat[2000:2300, 0] = 1
    return Trace(
        t=t,
        q=np.zeros((n, 3)),
        tau=tau,
        force=force,
        force_filtered=ff,
        X=X,
        X_ref=np.zeros((n, 3)),
        tau_d_hat=np.zeros((n, 3)),
        saturated=sat,
        mode=mode,
    )


def test_metrics_of_a_known_trace():
    m = compute(synthetic(), (20.736, 20.736, 12.672), 2.0, window=(2.0, 4.0))
    assert m.max_force_N == pytest.approx(5.0152)
    assert m.contact_ms == pytest.approx(522.0)
    assert m.mean_force_error_N == pytest.approx(0.0, abs=1e-12)
    assert m.rms_y_mm == pytest.approx(1 / math.sqrt(2), rel=1e-2)
    assert m.rms_phi_mrad == pytest.approx(2.0)
    assert m.peak_tau_ratio == pytest.approx((1.0, 0.0, 0.5))
    tr = synthetic()
    tr.tau[10, 1] = 100.0  # before force control: not counted
    assert compute(tr, (20.736, 20.736, 12.672), 2.0).peak_tau_ratio[1] == 0.0
    assert m.saturated_share == pytest.approx(300 / 3000)
    assert m.contact_losses == 0


def test_no_contact_and_no_window():
    tr = synthetic()
    tr.force[:] = 0.0
    m = compute(tr, (1.0, 1.0, 1.0), 2.0, window=(50.0, 100.0))
    assert math.isnan(m.contact_ms) and math.isnan(m.mean_force_error_N)


def test_contact_losses_count_gaps_long_enough():
    f = np.array([0, 0, 1, 1, 0, 0, 0, 1, 0, 1, 1, 0, 0, 0, 0], dtype=float)
    assert contact_losses(f, 0.5, min_cycles=3) == 2  # the gap of 3 and the final 4
    assert contact_losses(f, 0.5, min_cycles=5) == 0
    assert contact_losses(np.zeros(5), 0.5, 1) == 0


def test_a_trace_without_force_mode_is_refused():
    tr = synthetic()
    tr.mode[:] = 0
    with pytest.raises(ValueError, match="no force-control period"):
        compute(tr, (1.0, 1.0, 1.0), 2.0)
