"""The dashboard bridge under 1 kHz telemetry: lag from publication to Rerun, and loss.

    .venv/bin/python tools/bench_dashboard.py [--seconds 60] [--no-web]

A publisher in another process puts one telemetry sample (120 bytes) per millisecond on Zenoh
(a Unix socket, the daemon's own kind of channel; paced on absolute CLOCK_MONOTONIC
deadlines, as the daemon's publisher thread would) and records when it put each cycle. This process runs the
bridge of ``hpfc dashboard`` — Zenoh subscriber → batches → ``send_columns`` — into a
``.rrd`` file and, unless ``--no-web``, into a ``rerun --serve-web`` server on 127.0.0.1
at the default live rate. For every cycle: lag = the moment its batch had been handed to
Rerun (``send_columns`` returned) − the moment it was put, both CLOCK_MONOTONIC on this
machine. Printed: p50/p99/p99.9/max lag, and samples put / received / sent / in the
``.rrd`` read back. Targets: lag p99 < 100 ms, none lost. No pass/fail: figures to read.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def publisher(endpoint: str, seconds: float, out: Path) -> int:
    import zenoh  # noqa: PLC0415

    from hpfc_hil.service.telemetry import DTYPE, MODES, VERSION  # noqa: PLC0415
    from hpfc_hil.service.zenoh_io import TELEMETRY_KEY, session_config  # noqa: PLC0415

    n = round(seconds * 1000)
    rows = np.zeros(n, dtype=DTYPE)
    rows["version"] = VERSION
    rows["cycle"] = np.arange(1, n + 1)
    rows["t"] = rows["cycle"] * 1e-3
    rows["mode"] = MODES.index("force")
    rows["force"] = 2.0 + 0.1 * np.sin(rows["t"] * 7.0)
    rows["q_hat"] = np.column_stack([0.6 * np.sin(rows["t"]), -1.2 + 0.0 * rows["t"], 0.6 + 0.0 * rows["t"]])
    put_ns = np.zeros(n, dtype=np.int64)
    session = zenoh.open(session_config(listen=[endpoint]))
    pub = session.declare_publisher(TELEMETRY_KEY)
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    sys.stdin.readline()  # the bridge is subscribed
    t0 = time.monotonic_ns()
    for k in range(n):
        delay = t0 + k * 1_000_000 - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay / 1e9)
        put_ns[k] = time.monotonic_ns()
        pub.put(rows[k : k + 1].tobytes())
    time.sleep(1.0)
    session.close()
    np.save(out, put_ns)
    return 0


def wait_publisher(pub: subprocess.Popen, seconds: float) -> None:
    """Until the publisher has ended (``seconds`` + 60 s at most), its seconds shown on stderr."""
    from hpfc_hil.experiments.progress import Progress  # noqa: PLC0415

    t0 = time.monotonic()
    with Progress(seconds, "bench_dashboard", "s published", delay=0.0) as pr:
        while True:
            try:
                pub.wait(timeout=1.0)
                break
            except subprocess.TimeoutExpired:
                if time.monotonic() - t0 > seconds + 60:
                    raise
                pr.to(min(time.monotonic() - t0, seconds))
        pr.to(seconds)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--no-web", action="store_true", help="only the .rrd file, no web viewer server")
    ap.add_argument("--publisher", nargs=2, metavar=("ENDPOINT", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.publisher:
        return publisher(args.publisher[0], args.seconds, Path(args.publisher[1]))

    import zenoh  # noqa: PLC0415
    from rerun.chunk import RrdReader  # noqa: PLC0415

    from hpfc_hil.config import load_robot  # noqa: PLC0415
    from hpfc_hil.dashboard.bridge import Bridge  # noqa: PLC0415
    from hpfc_hil.dashboard.columns import TelemetryLogger  # noqa: PLC0415
    from hpfc_hil.dashboard.layout import FORCE, blueprint  # noqa: PLC0415
    from hpfc_hil.dashboard.sinks import open_sink  # noqa: PLC0415
    from hpfc_hil.service.loopback import free_port  # noqa: PLC0415
    from hpfc_hil.service.zenoh_io import session_config  # noqa: PLC0415

    robot = load_robot()
    with tempfile.TemporaryDirectory() as wd:
        endpoint = f"unixsock-stream/{Path(wd) / 'zenoh.sock'}"
        put_file, rrd = Path(wd) / "put.npy", Path(wd) / "bench.rrd"
        pub = subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--seconds",
                str(args.seconds),
                "--publisher",
                endpoint,
                str(put_file),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert pub.stdout is not None and pub.stdin is not None
        pub.stdout.readline()
        session = zenoh.open(session_config(connect=[endpoint]))
        web = None if args.no_web else (free_port(), free_port())
        sink = open_sink(blueprint(), serve_web=web, save=rrd)
        loggers = [TelemetryLogger(sink.file, robot)]  # type: ignore[arg-type]
        if sink.live is not None:
            loggers.append(TelemetryLogger(sink.live, robot, rate=200.0))
        for lg in loggers:
            lg.static()
        bridge = Bridge(session, loggers, keep_times=True).start()
        time.sleep(0.5)
        pub.stdin.write("go\n")
        pub.stdin.flush()
        wait_publisher(pub, args.seconds)
        c = bridge.stop()
        sink.close()
        session.close()
        put_ns = np.load(put_file)
        rrd_rows = sum(
            ch.num_rows
            for ch in RrdReader(str(rrd)).store().stream()
            if ch.entity_path == "/" + FORCE and not ch.is_static
        )
    times = np.concatenate(c.times) if c.times else np.zeros((0, 3), dtype=np.int64)
    cyc = times[:, 0]
    lag_ms = (times[:, 2] - put_ns[cyc - 1]) / 1e6
    wire_ms = (times[:, 1] - put_ns[cyc - 1]) / 1e6
    n = put_ns.size

    def pct(a: np.ndarray) -> str:
        return "  ".join(f"{v:8.2f}" for v in (*np.percentile(a, (50, 99, 99.9)), a.max()))

    sinks = ".rrd" if args.no_web else ".rrd + web viewer server (200 Hz live)"
    print(f"{args.seconds:g} s at 1 kHz; sinks: {sinks}")
    print(f"  {'[ms]':34s} {'p50':>8s}  {'p99':>8s}  {'p99.9':>8s}  {'max':>8s}")
    print(f"  {'put → received by the bridge':34s} {pct(wire_ms)}")
    print(f"  {'put → handed to Rerun':34s} {pct(lag_ms)}   (target p99 < 100 ms)")
    print(
        f"  samples: put {n}, received {c.received}, sent {c.sent}, in the .rrd {rrd_rows}, "
        f"missing in the stream {c.gaps}, rejected {c.rejected}  (target: none lost)"
    )
    print(f"  batches: {c.batches} ({c.sent / max(c.batches, 1):.0f} samples each)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
