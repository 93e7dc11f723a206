"""How long this machine stops a process that only sleeps: the loop's own clock
(:class:`hpfc_hil.loop.control_loop.RealTimeClock`, 1 ms deadlines) with no work at all, for
``--seconds``; prints every stall of more than ``--report`` missed deadlines and a summary.
What it shows is the host's, not the code's: on the VMs this project runs on, gaps of
0.1-1.2 s every few seconds to minutes (the hypervisor's steal time).

    .venv/bin/python tools/host_pauses.py [--seconds 30] [--report 20]
"""

from __future__ import annotations

import argparse
import sys
import time

from hpfc_hil.loop.control_loop import RealTimeClock


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="how long to watch (default 30)")
    ap.add_argument(
        "--report", type=int, default=20, help="print stalls of more missed deadlines (default 20)"
    )
    args = ap.parse_args()
    clock = RealTimeClock()
    clock.start(0.001)
    t0 = time.monotonic()
    cycles = missed = stalls = longest = 0
    while time.monotonic() - t0 < args.seconds:
        _, _, m = clock.wait()
        cycles += 1
        if m:
            missed += m
            stalls += 1
            longest = max(longest, m)
            if m > args.report:
                print(f"{time.monotonic() - t0:8.2f} s: {m} deadlines missed", flush=True)
    print(
        f"{cycles} cycles, {missed} deadlines missed in {stalls} stalls, longest {longest} "
        f"({missed / (cycles + missed):.2%} of deadlines)",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
