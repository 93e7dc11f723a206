"""The figures the paper reports (Section IV), computed from a run's trace.

* maximum reaction force after the 0.05 s low-pass, over the force-control period;
* time from force-control start to contact (first sample with raw force above a
  threshold, 0.05 N by default — the load cell's noise is 0.01 N);
* mean force error F_f − F_x^ref over a window (50-100 s in the paper);
* RMS error of y and φ over the force-control period;
* peak |τ| / τ_limit per joint, and the share of cycles with any joint saturated, over
  the force-control period (the joint move before it saturates by design);
* contact losses after the first contact (raw force back below the threshold for at
  least ``loss_min_cycles``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from hpfc_hil.control import RefMode
from hpfc_hil.trace import Trace


@dataclass(frozen=True)
class RunMetrics:
    max_force_N: float
    contact_ms: float  #: NaN if no contact
    mean_force_error_N: float  #: over the window (NaN if the window is empty)
    rms_y_mm: float
    rms_phi_mrad: float
    peak_tau_ratio: tuple[float, float, float]
    saturated_share: float
    contact_losses: int

    def as_dict(self) -> dict:
        return asdict(self)


def contact_losses(force: np.ndarray, threshold: float, min_cycles: int) -> int:
    """Times the raw force drops below ``threshold`` for ``min_cycles`` or more after
    the first contact."""
    above = force > threshold
    if not above.any():
        return 0
    after = above[int(np.argmax(above)) :]
    losses, run = 0, 0
    for a in after:
        if a:
            if run >= min_cycles:
                losses += 1
            run = 0
        else:
            run += 1
    if run >= min_cycles:
        losses += 1
    return losses


def compute(
    trace: Trace,
    torque_limits: tuple[float, ...],
    fx_ref: float,
    window: tuple[float, float] = (50.0, 100.0),
    contact_threshold: float = 0.05,
    loss_min_cycles: int = 20,
) -> RunMetrics:
    force_mode = trace.mode == int(RefMode.FORCE)
    if not force_mode.any():
        raise ValueError("the trace has no force-control period")
    i0 = int(np.argmax(force_mode))
    t0 = trace.t[i0]
    f_raw = trace.force[force_mode]
    touched = np.flatnonzero(f_raw > contact_threshold)
    contact_ms = float((trace.t[i0 + touched[0]] - t0) * 1e3) if touched.size else float("nan")
    w = force_mode & (trace.t >= window[0]) & (trace.t <= window[1])
    err = float(np.mean(trace.force_filtered[w] - fx_ref)) if w.any() else float("nan")
    lim = np.asarray(torque_limits, dtype=float)
    peak = np.max(np.abs(trace.tau[force_mode]) / lim, axis=0)
    return RunMetrics(
        max_force_N=float(trace.force_filtered[force_mode].max()),
        contact_ms=contact_ms,
        mean_force_error_N=err,
        rms_y_mm=float(np.sqrt(np.mean(trace.X[force_mode, 1] ** 2)) * 1e3),
        rms_phi_mrad=float(np.sqrt(np.mean(trace.X[force_mode, 2] ** 2)) * 1e3),
        peak_tau_ratio=(float(peak[0]), float(peak[1]), float(peak[2])),
        saturated_share=float(np.mean(np.any(trace.saturated[force_mode] > 0, axis=1))),
        contact_losses=contact_losses(f_raw, contact_threshold, loss_min_cycles),
    )
