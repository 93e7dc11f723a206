"""The daemon at 1 kHz against the emulator in another process, beside cyclictest.

    sudo .venv/bin/python tools/bench_daemon.py [--seconds 60] [--policy both|other|fifo]
        [--load N] [--runs N] [--root CHECKOUT]

What it runs, per scheduling policy (``other``: SCHED_OTHER for both; ``fifo``: SCHED_FIFO
priority 80 for the daemon's loop thread and for cyclictest):

1. ``hpfc sim`` (PyBullet behind the emulated drives and load cell) in its own process on
   a ``udp_multicast`` bus — so the script needs a private network namespace with ``lo``
   alone; run as root it makes one itself (``unshare -n``);
2. ``hpfc daemon`` on the same bus, Zenoh on its Unix socket (in the run's directory);
3. this process subscribes to the daemon's telemetry (one sample per cycle, carrying
   the cycle number, the wake-up latency and the compute time), sends ``position`` and,
   once settled, ``force on --fx 2``;
4. at the same time and for the same number of 1 ms cycles, ``cyclictest`` (Debian's
   ``rt-tests``) measures the wake-up latency of the plain C loop on the same machine.

Printed side by side: p50/p99/p99.9/max of the wake-up latency (ours and cyclictest's,
and their ratio at p99), of our period between wake-ups and of our compute time per
cycle (wake-up → RPDO sent, which includes waiting for the emulator's TPDOs). Our wake-up
latency is given for the cycles that slept to their deadline — what cyclictest measures —
and for every cycle, where a cycle that began late because the previous one overran
counts its lateness; deadline misses (a wake-up more than 1 ms late), the loop's own overruns (late, or
compute beyond the period), and telemetry samples lost (cycle numbers missing at the
subscriber, and the daemon's own dropped count). No pass/fail: figures to read.

``--load N`` runs N busy processes (``sh -c 'while :; do :; done'``, SCHED_OTHER, killed
at the end of each run and bounded by ``timeout``) beside it all; ``--runs N`` repeats
each policy; ``--root CHECKOUT`` runs the daemon from another checkout of the project
(``PYTHONPATH``; e.g. a ``git worktree`` of the commit before a change, to measure the old
layout on the same machine in the same session), everything else from this one.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harness import PY, cli, reexec_in_netns  # noqa: E402 - tools/harness.py

from drivers.bus_open import only_loopback  # noqa: E402
from hpfc_hil.experiments.progress import Progress  # noqa: E402
from hpfc_hil.service.telemetry import decode  # noqa: E402

PCT = (50.0, 99.0, 99.9)


def _cyclictest(cycles: int, priority: int) -> subprocess.Popen:
    return subprocess.Popen(
        ["cyclictest", "-m", "-i", "1000", "-l", str(cycles), "-q", "-h", "20000", "-p", str(priority)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _histogram_percentiles(text: str) -> dict[str, float]:
    """Percentiles [µs] from cyclictest's histogram (1 µs bins); overflows count as max."""
    counts: dict[int, int] = {}
    mx = overflow = 0
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[0].isdigit() and parts[1].isdigit():
            counts[int(parts[0])] = int(parts[1])
        elif line.startswith("# Max Latencies:"):
            mx = int(line.split(":")[1].split()[0])
        elif line.startswith("# Histogram Overflows:"):
            overflow = int(line.split(":")[1].split()[0])
    bins = np.array(sorted(counts))
    n = np.array([counts[b] for b in bins])
    total = n.sum() + overflow
    cum = np.cumsum(n)
    out = {}
    for p in PCT:
        i = np.searchsorted(cum, p / 100 * total)
        out[f"p{p:g}"] = float(bins[i]) if i < len(bins) else float(mx)
    out["max"] = float(mx)
    out["n"] = float(total)
    out["over_1ms"] = float(n[bins > 1000].sum() + overflow)
    return out


def _percentiles(a_us: np.ndarray) -> dict[str, float]:
    return {**{f"p{p:g}": float(np.percentile(a_us, p)) for p in PCT}, "max": float(a_us.max())}


def _busy(n: int, seconds: float) -> list[subprocess.Popen]:
    """``n`` busy shells, each the leader of a group of its own (killed as a group: a
    SIGKILL to ``timeout`` alone would leave its shell running)."""
    return [
        subprocess.Popen(
            ["timeout", str(int(seconds) + 120), "sh", "-c", "while :; do :; done"], start_new_session=True
        )
        for _ in range(n)
    ]


def run_one(
    policy: str,
    seconds: float,
    workdir: Path,
    load: int = 0,
    root: Path | None = None,
    progress: Progress | None = None,
) -> dict:
    """One measured run; ``progress``, if given, is moved on in the seconds measured."""
    import zenoh  # noqa: PLC0415

    from hpfc_hil.service.zenoh_io import TELEMETRY_KEY, session_config  # noqa: PLC0415

    prio = 80 if policy == "fifo" else 0
    endpoint = f"unixsock-stream/{workdir / 'rt' / 'zenoh.sock'}"  # the daemon's own channel
    # the emulator stands in for the drives, which are hardware of their own: under the
    # fifo policy it gets SCHED_FIFO too (below the loop), so that it answers promptly
    chrt = ["chrt", "-f", "70"] if prio and shutil.which("chrt") else []
    sim = subprocess.Popen(
        # soft: the profile the README's figures were measured with (one physics step a cycle)
        [*chrt, *PY, "sim", "--interface", "udp_multicast", "--profile", "soft", "--mount-from", "2.0"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=workdir,
    )
    time.sleep(3.0)
    daemon_cmd = [*PY, "daemon", "--interface", "udp_multicast", "--listen", endpoint]
    daemon_cmd += [
        "--overrun-limit",
        "100000",
        "--missed-limit",
        "100000",
        "--missing-cycles",
        "1000",
    ]  # measure, never fault
    if prio:
        daemon_cmd += ["--fifo-priority", str(prio)]
    log_path = workdir / f"daemon-{policy}.log"
    log_file = log_path.open("w")
    env = dict(os.environ, PYTHONPATH=str(root)) if root is not None else None
    daemon = subprocess.Popen(daemon_cmd, stdout=subprocess.DEVNULL, stderr=log_file, cwd=workdir, env=env)
    samples: list[bytes] = []
    busy: list[subprocess.Popen] = []
    try:
        for _ in range(60):
            if cli(endpoint, "status")[0] == 0:
                break
            time.sleep(0.5)
        session = zenoh.open(session_config(connect=[endpoint]))
        sub = session.declare_subscriber(TELEMETRY_KEY, lambda s: samples.append(s.payload.to_bytes()))
        busy = _busy(load, seconds)
        ct = _cyclictest(round(seconds * 1000), prio)
        t0 = time.monotonic()
        cli(endpoint, "position")
        forced = False
        done0 = progress.done if progress is not None else 0.0
        while time.monotonic() - t0 < seconds:
            time.sleep(0.5)
            if progress is not None:
                progress.to(done0 + min(time.monotonic() - t0, seconds), f"{policy}")
            if not forced:
                forced = cli(endpoint, "force", "on", "--fx", "2")[0] == 0
        ct_out, _ = ct.communicate(timeout=seconds + 60)
        if ct.returncode != 0:
            raise RuntimeError(f"cyclictest failed ({ct.returncode}): {ct_out[-500:]}")
        _, status = cli(endpoint, "status")
        sub.undeclare()
        session.close()
    finally:
        for b in busy:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(b.pid, signal.SIGKILL)
            b.wait(timeout=10)
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=30)
        sim.send_signal(signal.SIGTERM)
        sim.wait(timeout=30)
        log_file.close()
    granted = "SCHED_FIFO priority 80: granted" in log_path.read_text()
    dec = [decode(s) for s in samples]
    cyc = np.array([d.cycle for d in dec])
    lat = np.array([d.latency for d in dec]) * 1e6
    comp = np.array([d.compute for d in dec]) * 1e6
    period = 1000.0 + np.diff(lat)
    # a cycle that did not sleep: the previous one's work (wake-up → RPDO sent) ran past
    # this one's deadline; its "latency" is our overrun, not the scheduler's wake-up
    consecutive = np.diff(cyc) == 1
    late = np.zeros(len(lat), dtype=bool)
    late[1:] = consecutive & (lat[:-1] + comp[:-1] > 1000.0)
    expected = int(cyc.max() - cyc.min() + 1)
    return {
        "policy": policy,
        "load": load,
        "layout": str(root) if root is not None else "this checkout",
        "fifo_granted": granted if prio else None,
        "samples": len(dec),
        "lost_at_subscriber": expected - len(set(cyc.tolist())),
        "daemon_dropped": status.get("telemetry", {}).get("dropped"),
        "daemon_cycles": status.get("cycles"),
        "daemon_overruns": status.get("overruns"),
        "mode_at_end": status.get("mode"),
        "misses_over_1ms": int((lat > 1000.0).sum()),
        "latency_all": _percentiles(lat),
        "latency": _percentiles(lat[~late]),
        "cycles_that_did_not_sleep": int(late.sum()),
        "period": _percentiles(period),
        "compute": _percentiles(comp),
        "cyclictest": _histogram_percentiles(ct_out),
    }


def _print(r: dict) -> None:
    c, ours = r["cyclictest"], r["latency"]
    print(
        f"\n== {r['policy']}, {r['load']} busy processes, daemon from {r['layout']}"
        f"  ({r['samples']} cycles of telemetry; mode at the end: {r['mode_at_end']})"
    )
    if r["fifo_granted"] is not None:
        print(f"   SCHED_FIFO for the loop thread: {'granted' if r['fifo_granted'] else 'REFUSED'}")
    print(f"   {'[µs]':28s} {'p50':>9s} {'p99':>9s} {'p99.9':>9s} {'max':>9s}")
    for name, d in (
        ("wake-up latency, ours", ours),
        ("  every cycle (+ overruns)", r["latency_all"]),
        ("wake-up latency, cyclictest", c),
        ("period between wake-ups", r["period"]),
        ("compute per cycle", r["compute"]),
    ):
        print(f"   {name:28s} {d['p50']:9.1f} {d['p99']:9.1f} {d['p99.9']:9.1f} {d['max']:9.1f}")
    ratio = ours["p99"] / c["p99"] if c["p99"] > 0 else float("inf")
    ratio_all = r["latency_all"]["p99"] / c["p99"] if c["p99"] > 0 else float("inf")
    print(
        f"   ratio ours/cyclictest at p99: {ratio:.2f} (target <= 1.2); every cycle: {ratio_all:.2f} "
        f"({r['cycles_that_did_not_sleep']} cycles began late because the previous one overran)"
    )
    cycles = r["daemon_cycles"] or 0
    share = 100.0 * (r["daemon_overruns"] or 0) / cycles if cycles else float("nan")
    print(
        f"   deadline misses (> 1 ms late): ours {r['misses_over_1ms']}, cyclictest {int(c['over_1ms'])} "
        f"(target: ours <= cyclictest's + 2); late cycles (late or compute > 1 ms): "
        f"{r['daemon_overruns']} of {cycles} = {share:.3f} % (target <= 0.1 %)"
    )
    r["late_share_pct"] = share
    print(
        f"   telemetry lost: {r['lost_at_subscriber']} at the subscriber, "
        f"{r['daemon_dropped']} dropped in the daemon (target 0)"
    )
    r["ratio_p99"] = ratio


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--policy", choices=("both", "other", "fifo"), default="both")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--load", type=int, default=0, help="busy processes beside the run (SCHED_OTHER)")
    ap.add_argument("--runs", type=int, default=1, help="runs of each policy")
    ap.add_argument("--root", type=Path, default=None, help="run the daemon from this checkout")
    args = ap.parse_args()
    if not shutil.which("cyclictest"):
        print("bench_daemon: cyclictest not found; install Debian's rt-tests (apt-get install rt-tests)")
        return 2
    if not only_loopback()[0]:
        return reexec_in_netns(__file__, "bench_daemon")
    results = []
    policies = ("other", "fifo") if args.policy == "both" else (args.policy,)
    total = len(policies) * args.runs * args.seconds
    with (
        tempfile.TemporaryDirectory() as wd,
        Progress(total, "bench_daemon", "s measured", decimals=0, delay=0.0) as pr,
    ):
        for policy in policies:
            for _ in range(args.runs):
                r = run_one(policy, args.seconds, Path(wd), args.load, args.root, pr)
                pr.to((len(results) + 1) * args.seconds)  # this run's seconds are done
                _print(r)
                results.append(r)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
