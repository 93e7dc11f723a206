"""A screenshot of the live dashboard during a 2 N force experiment (the README's picture).

    sudo .venv/bin/python tools/dashboard_screenshot.py [--out docs/dashboard.png] [--rrd runs/dashboard.rrd]

In a private network namespace with ``lo`` alone (made here when run as root): ``hpfc
sim`` (the emulated arm, its own process, udp_multicast bus), ``hpfc daemon``, ``hpfc
dashboard --serve-web --save``; then ``hpfc position``, ``hpfc force on --fx 2`` once the
move has settled, and ``--force-seconds`` of force control (the daemon's cycles). Then
the dashboard process is paused (SIGSTOP; its viewer server runs on) while headless
Chromium opens the web viewer: the server hands it the newest data first, and with no
more coming, the viewer — which renders in software and falls ever further behind a
1 kHz live feed on two cores — draws the moment of the pause and then holds still. The
screenshot is the first capture that shows the dashboard (the arm in its blue, the force
curve in orange, the plot panels) and equals the one before; the dashboard goes on
afterwards and writes the ``.rrd`` (whose stream has the pause's samples, late).

Nothing sleeps a fixed time: each step waits for what says it is done — a process's
"ready" line, a command accepted, the daemon's cycle count, the page's load event, the
viewer's canvas and its animation frames, a screenshot of the dashboard that holds still
— each bounded by ``--timeout``, past which the tool stops and names the step. Progress
goes to stderr (one line a step in a log, a bar on a terminal; ``HPFC_PROGRESS=off`` for
none).
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harness import PY, Child, cli, reexec_in_netns  # noqa: E402 - tools/harness.py

from drivers.bus_open import only_loopback  # noqa: E402
from hpfc_hil.dashboard.browser import (  # noqa: E402
    BrowserTimeoutError,
    HeadlessChromium,
    Picture,
    find_chromium,
    wait_until_drawing,
)
from hpfc_hil.dashboard.columns import ARM_BLUE, ORANGE  # noqa: E402
from hpfc_hil.experiments.progress import Progress  # noqa: E402
from hpfc_hil.service.loopback import free_port  # noqa: E402

STEPS = (
    "emulator ready",
    "daemon answering",
    "dashboard serving",
    "force control on",
    "force control run",
    "viewer loaded and drawing",
    "screenshot of the dashboard",
)
#: the mount's face [m]: 1 cm from the tip at X0_ref (0.45 m, tip radius 5 mm), touched
#: about 5 s after force on at the adaptive law's 2 mm/s (the shipped 0.48 m takes 13 s)
MOUNT_X = 0.465
#: the share of pixels two captures of a viewer that holds still may differ in (the
#: latency readout and the memory figure change as it takes in the history)
STILL = 0.005


def colour_pixels(pic: Picture, rgb: tuple[int, int, int], tol: int = 40) -> int:
    """Pixels within ``tol`` of ``rgb`` in every channel."""
    return int((np.abs(pic[..., :3].astype(int) - np.array(rgb)).max(axis=2) <= tol).sum())


def dashboard_drawn(pic: Picture) -> bool:
    """The viewer shows the dashboard: the arm (its blue), the force curve (orange) and
    light plot panels, not the dark loading page or Rerun's welcome page."""
    light = float((pic[..., :3].mean(axis=2) > 0.9 * 255).mean())
    return colour_pixels(pic, ARM_BLUE) > 2000 and colour_pixels(pic, ORANGE) > 200 and 0.3 < light < 0.99


def until(what: str, timeout: float, ok) -> None:
    """Call ``ok()`` until it is true; RuntimeError naming ``what`` after ``timeout`` s.
    ``ok`` is a client command (a process of its own, a second or so): that paces it."""
    deadline = time.monotonic() + timeout
    while not ok():
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what}: not within {timeout:g} s")


def keep(folder: Path | None):
    """``on_capture`` writing each capture to ``folder`` as capture-NNN.png (None: nothing)."""
    if folder is None:
        return None
    from PIL import Image  # noqa: PLC0415 - with rerun-sdk

    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()

    def write(n: int, pic: Picture) -> None:
        Image.fromarray(pic).save(folder / f"capture-{n:03d}.png")
        print(f"capture {n} at {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)

    return write


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "dashboard.png")
    ap.add_argument("--rrd", type=Path, default=ROOT / "runs" / "dashboard.rrd")
    ap.add_argument(
        "--force-seconds",
        type=float,
        default=10.0,
        help="force control before the screenshot [s of cycles] (default 10: the touch about 5 s "
        "after force on, then the force settling at 2 N)",
    )
    ap.add_argument("--timeout", type=float, default=90.0, help="bound on each step [s] (default 90)")
    ap.add_argument(
        "--keep-captures", type=Path, default=None, help="write every capture here too (what the viewer did)"
    )
    ap.add_argument(
        "--live-rate",
        default="50",
        help="hpfc dashboard --live-rate (samples/s to the viewer; default 50: the software renderer takes "
        "in the history 4 times sooner than at the command's 200)",
    )
    args = ap.parse_args()
    if not 0.0 <= args.force_seconds <= 600.0:
        ap.error(f"--force-seconds: {args.force_seconds:g}; accepted: 0 to 600 s")
    if not 1.0 <= args.timeout <= 3600.0:
        ap.error(f"--timeout: {args.timeout:g}; accepted: 1 to 3600 s")
    if find_chromium() is None:
        print("dashboard_screenshot: no Chromium (apt-get install chromium)", file=sys.stderr)
        return 2
    # SIGTERM/SIGHUP (timeout, a closed terminal) unwind like Ctrl-C: the finally blocks
    # continue the paused dashboard and stop every child
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, lambda *_: sys.exit(143))
    if not only_loopback()[0]:
        return reexec_in_netns(__file__, "dashboard_screenshot")
    try:
        return shoot(args)
    except (RuntimeError, BrowserTimeoutError) as e:
        print(f"dashboard_screenshot: {e}", file=sys.stderr)
        return 1


def shoot(args: argparse.Namespace) -> int:
    t0 = time.monotonic()
    grpc, web = free_port(), free_port()  # the web viewer's servers on 127.0.0.1
    children: list[Child] = []
    with tempfile.TemporaryDirectory() as wd, Progress(len(STEPS), "dashboard_screenshot", delay=0.0) as pr:
        # the daemon's command channel: its Unix socket, in a runtime directory of this run's own
        endpoint = f"unixsock-stream/{Path(wd) / 'rt' / 'zenoh.sock'}"

        def done(step: str) -> None:
            pr.advance(1, f"{step} at {time.monotonic() - t0:.1f} s")

        browser: HeadlessChromium | None = None
        try:
            # the emulated drives and the loop at real-time priority, as on the controller PC (the
            # unit grants SCHED_FIFO 80): Chromium's software WebGL would starve them on 2 cores;
            # the soft profile: the README's picture is of a force experiment settled in seconds
            sim = [*PY, "sim", "--interface", "udp_multicast", "--profile", "soft", "--mount-from", "2.0"]
            sim += ["--mount-x", str(MOUNT_X)]
            children.append(Child("hpfc sim", ["chrt", "-f", "70", *sim], cwd=wd))
            children[-1].wait_for_line("emulator ready", args.timeout)
            done(STEPS[0])
            daemon = [*PY, "daemon", "--interface", "udp_multicast", "--listen", endpoint]
            daemon += ["--missing-cycles", "50", "--overrun-limit", "1000", "--missed-limit", "1000"]
            daemon += ["--fifo-priority", "80"]
            children.append(Child("hpfc daemon", daemon, cwd=wd))
            children[-1].wait_for_line("daemon ready", args.timeout)
            until("hpfc status answered", args.timeout, lambda: cli(endpoint, "status")[0] == 0)
            done(STEPS[1])
            dash = [*PY, "dashboard", "--connect", endpoint, "--serve-web", "--grpc-port", str(grpc)]
            dash += ["--web-port", str(web), "--save", str(args.rrd.resolve()), "--live-rate", args.live_rate]
            dash += ["--mount-x", str(MOUNT_X)]
            children.append(Child("hpfc dashboard", dash, cwd=wd))
            url = children[-1].wait_for_line("web viewer: ", args.timeout, stream="stdout").split(": ", 1)[1]
            pr.write(f"dashboard at {url.strip()}")
            done(STEPS[2])
            if cli(endpoint, "position")[0] != 0:
                raise RuntimeError("hpfc position was refused")
            # refused until the joint move has settled
            until(
                "hpfc force on --fx 2 accepted (the move settled)",
                args.timeout,
                lambda: cli(endpoint, "force", "on", "--fx", "2")[0] == 0,
            )
            _, st = cli(endpoint, "status")
            target = int(st.get("cycles", 0)) + round(args.force_seconds * 1000)
            done(STEPS[3])
            until(
                f"{args.force_seconds:g} s of force control (daemon cycle {target})",
                args.timeout + args.force_seconds,
                lambda: int(cli(endpoint, "status")[1].get("cycles", 0)) >= target,
            )
            done(STEPS[4])
            _, st = cli(endpoint, "status")
            dashboard = children[-1]
            try:
                dashboard.popen.send_signal(signal.SIGSTOP)  # the viewer's feed paused
                # the experiment is over: the two cores are the software renderer's now
                for c in children[:-1]:
                    c.send(signal.SIGTERM)  # waited for at the end
                browser = HeadlessChromium(url.strip(), (1600, 1000), load_timeout=args.timeout)
                wait_until_drawing(browser, args.timeout)
                done(STEPS[5])
                shot = browser.capture_when(
                    dashboard_drawn,
                    args.out,
                    timeout=args.timeout,
                    what="the dashboard drawn (the arm, the force curve, the plot panels) and still",
                    stable=STILL,
                    on_capture=keep(args.keep_captures),
                )
                done(STEPS[6])
            finally:
                dashboard.popen.send_signal(signal.SIGCONT)
            pr.write(f"screenshot: {shot} (daemon mode {st.get('mode')} at cycle {st.get('cycles')})")
        finally:
            with contextlib.ExitStack() as cleanup:  # every step runs, whichever raises
                for c in children:  # the dashboard ends on SIGINT (it saves the .rrd)
                    cleanup.callback(c.stop, signal.SIGINT if c.name == "hpfc dashboard" else signal.SIGTERM)
                if browser is not None:
                    cleanup.callback(browser.close)
    print(f"dashboard_screenshot: {time.monotonic() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
