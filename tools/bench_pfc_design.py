"""What a ``tref`` command costs: the PFC design (eqs. 29-39) for one joint at several
T_ref, with the forced responses in closed form (``hpfc_hil.control.pfc``) and, side by
side in the same run, by the defining sum over the horizon (what the design did before:
O(T_ref / T_s) per coincidence point). Prints the median of repeated runs and the ratio.

    .venv/bin/python tools/bench_pfc_design.py [--repeat N]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from hpfc_hil.control import pfc
from hpfc_hil.experiments.progress import Progress


def _summed(h: int, Ts: float, n: int) -> np.ndarray:
    """y_b(h) by the sum Σ_{i<h} (h-1-i) T_s² (i T_s)^b (the reference, O(h))."""
    i = np.arange(h, dtype=float)
    w = (h - 1 - i) * Ts * Ts
    return np.array([np.sum(w * (i * Ts) ** b) for b in range(n)])


def _median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=21, help="runs per figure (default 21)")
    args = ap.parse_args()
    Ts, n = 1e-3, 3
    print("T_ref [s] | closed form [µs] | by the sum [µs] | ratio | same design", flush=True)
    t_refs = (0.01, 1.0, 10.0, 60.0)
    with Progress(len(t_refs), "bench_pfc_design", "T_ref") as pr:
        for T_ref in t_refs:
            _row(T_ref, Ts, n, args.repeat, pr)
    return 0


def _row(T_ref: float, Ts: float, n: int, repeat: int, pr: Progress) -> None:
    """One T_ref's figures, printed; ``pr`` moved on."""
    closed = _median_time(lambda: pfc.design_pfc(T_ref, Ts, n), repeat)
    d_closed = pfc.design_pfc(T_ref, Ts, n)
    original = pfc.forced_response
    pfc.forced_response = _summed  # the same design code, the sum instead of the closed form
    try:
        summed = _median_time(lambda: pfc.design_pfc(T_ref, Ts, n), repeat)
        d_summed = pfc.design_pfc(T_ref, Ts, n)
    finally:
        pfc.forced_response = original
    same = (
        abs(d_closed.kp - d_summed.kp) <= 1e-9 * d_summed.kp
        and abs(d_closed.kd - d_summed.kd) <= 1e-9 * d_summed.kd
    )
    pr.write(f"{T_ref:9g} | {closed * 1e6:16.1f} | {summed * 1e6:15.1f} | {summed / closed:5.1f} | {same}")
    pr.advance(1, f"T_ref {T_ref:g} s")


if __name__ == "__main__":
    sys.exit(main())
