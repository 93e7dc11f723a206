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
from hpfc_hil.loop.trace import Trace

#: raw load-cell force [N] above which the tip touches: above the load cell's noise (σ 0.01 N)
CONTACT_THRESHOLD_N = 0.05


def contact_index(trace: Trace, threshold: float = CONTACT_THRESHOLD_N) -> int | None:
    """The first cycle in force mode whose raw load-cell force is above ``threshold``
    (None: no contact). The cell's noise alone stays below it: a bare ``> 0`` would count
    the first noisy sample after force on as the touch."""
    touched = np.flatnonzero((trace.mode == int(RefMode.FORCE)) & (trace.force > threshold))
    return int(touched[0]) if touched.size else None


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
    contact_threshold: float = CONTACT_THRESHOLD_N,
    loss_min_cycles: int = 20,
) -> RunMetrics:
    force_mode = trace.mode == int(RefMode.FORCE)
    if not force_mode.any():
        raise ValueError("the trace has no force-control period")
    i0 = int(np.argmax(force_mode))
    t0 = trace.t[i0]
    f_raw = trace.force[force_mode]
    touch = contact_index(trace, contact_threshold)
    contact_ms = float((trace.t[touch] - t0) * 1e3) if touch is not None else float("nan")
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


@dataclass(frozen=True)
class PushMetrics:
    """IV-C: how a pushed joint yields and recovers (per push window)."""

    yield_rad: float  #: largest |q_i - q_i(start of push)| during the push
    saturated_before_yield: bool  #: the joint's torque reached its limit during the push
    monotonic: bool  #: from saturation to the end of the push, q_i moved one way only
    overshoot_rad: float  #: after release, the largest excursion past the hold value
    settle_s: float  #: after release, time until |q_i - hold| < 5 mrad for good (NaN: never)

    def as_dict(self) -> dict:
        return asdict(self)


def push_metrics(
    trace: Trace,
    joint: int,
    start: float,
    stop: float,
    sign: float,
    torque_limit: float,
    release_until: float,
    ramp: float = 0.0,
    tol_reverse: float = 1e-4,
    settle_band: float = 5e-3,
    hold: float | None = None,
) -> PushMetrics:
    """``joint`` 0-based; ``sign`` the direction the push moves the joint (+1/-1);
    ``release_until``: end of the recovery window (the next push or the end of the run);
    monotony is judged from the first saturated cycle to the start of the push's ramp-down
    (``stop - ramp``); ``hold``: the joint angle held before any push (default: the angle
    at the start of this push)."""
    t = trace.t
    q = trace.q[:, joint]
    i0 = int(np.searchsorted(t, start))
    i1 = int(np.searchsorted(t, stop))
    i2 = int(np.searchsorted(t, release_until))
    hold = float(q[i0]) if hold is None else hold
    during = q[i0:i1] - hold
    sat = np.flatnonzero(np.abs(trace.tau[i0:i1, joint]) >= torque_limit * (1 - 1e-9))
    monotonic = True
    i_ramp = max(i0, int(np.searchsorted(t, stop - ramp)))
    if sat.size and i0 + sat[0] < i_ramp:
        seg = q[i0 + sat[0] : i_ramp] * sign
        # allow reversals within the encoder/noise tolerance
        monotonic = (
            bool(np.all(np.diff(np.maximum.accumulate(seg)) >= 0))
            and float(np.max(np.maximum.accumulate(seg) - seg)) <= tol_reverse
        )
    after = (q[i1:i2] - hold) * sign
    overshoot = float(max(0.0, -after.min())) if after.size else 0.0
    outside = np.flatnonzero(np.abs(q[i1:i2] - hold) >= settle_band)
    if not after.size:
        settle = float("nan")
    elif outside.size == 0:
        settle = 0.0
    elif outside[-1] == len(after) - 1:
        settle = float("nan")
    else:
        settle = float(t[i1 + outside[-1] + 1] - t[i1])
    return PushMetrics(
        yield_rad=float(np.max(np.abs(during))) if during.size else 0.0,
        saturated_before_yield=bool(sat.size),
        monotonic=monotonic,
        overshoot_rad=overshoot,
        settle_s=settle,
    )
