"""The served web viewer, screenshotted by headless Chromium over the DevTools pipe.

Runs where the suite runs in a private network namespace with ``lo`` alone (CI), since
Chromium and the viewer reach for outside hosts; skips elsewhere, or without Chromium,
saying why. The picture is checked for what the dashboard draws: the arm in its blue,
the force curve in orange, and plot panels (not a blank or a loading page). Nothing sleeps:
the browser waits for the page's load event, the viewer's canvas and its animation
frames, then captures until the picture shows the dashboard, each step bounded."""

from __future__ import annotations

import numpy as np
import pytest
from bus_helpers import lockstep_telemetry
from matplotlib import image

from drivers.bus_open import only_loopback
from hpfc_hil.dashboard.browser import HeadlessChromium, find_chromium, wait_until_drawing
from hpfc_hil.dashboard.columns import ARM_BLUE, ORANGE, TelemetryLogger
from hpfc_hil.dashboard.layout import blueprint
from hpfc_hil.dashboard.sinks import open_sink
from hpfc_hil.service.loopback import free_port
from hpfc_hil.service.telemetry import decode_many

pytestmark = [
    pytest.mark.skipif(
        not only_loopback()[0],
        reason="needs a private network namespace with lo alone (Chromium and the viewer call out); "
        "`.ci/run` runs the suite inside `unshare -n`",
    ),
    pytest.mark.skipif(
        find_chromium() is None, reason="no Chromium here (`.ci/run` installs Debian's chromium)"
    ),
]


def _pixels_near(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> int:
    """Pixels within ``tol`` of ``rgb`` in each channel; ``img`` in [0, 1] (matplotlib) or 0-255."""
    px = img[..., :3].astype(float)
    px = (px * 255 if img.dtype.kind == "f" else px).astype(int)
    return int((np.abs(px - np.array(rgb)).max(axis=2) <= tol).sum())


def _measure(img: np.ndarray) -> tuple[int, int, float]:
    scale = 1.0 if img.dtype.kind == "f" else 255.0
    light = float((img[..., :3].mean(axis=2) / scale > 0.9).mean())
    return _pixels_near(img, ARM_BLUE), _pixels_near(img, ORANGE), light


def _drawn(arm: int, force: int, light: float) -> bool:
    return arm > 2000 and force > 200 and 0.3 < light < 0.99


def test_the_served_web_viewer_shows_the_dashboard(robot, ctrl_cfg, tmp_path):
    """Screenshots until the viewer has drawn the dashboard (at most 240 s: it renders
    in software, slower on a loaded machine), then the checks on that one, read back from
    the PNG file."""
    rows = decode_many(lockstep_telemetry(robot, ctrl_cfg, 5000, force_at=3000))
    sink = open_sink(blueprint(window=5.0), serve_web=(free_port(), free_port()))
    shot = tmp_path / "dashboard.png"
    shots = [0]
    try:
        logger = TelemetryLogger(sink.live, robot, rate=200.0)  # type: ignore[arg-type]
        logger.static(mount_x=0.48)
        for i in range(0, rows.size, 100):
            logger.send(rows[i : i + 100])
        sink.live.flush()  # type: ignore[union-attr]
        assert sink.web_url and sink.web_url.startswith("http://127.0.0.1:")
        with HeadlessChromium(sink.web_url, (1600, 1000), load_timeout=120.0) as browser:
            wait_until_drawing(browser, timeout=120.0)
            browser.capture_when(
                lambda pic: _drawn(*_measure(pic)),
                shot,
                timeout=240.0,
                what="the dashboard drawn (arm, force curve, plot panels)",
                on_capture=lambda n, _: shots.__setitem__(0, n),
            )
    finally:
        server = sink.server
        sink.close()
    assert server is not None and server.poll() is not None  # the rerun server is gone with the sink
    img = image.imread(shot)
    arm, force, light = _measure(img)
    assert img.shape[:2] == (1000, 1600)
    print(
        f"\nscreenshot {shot} ({shots[0]} taken): arm-blue pixels {arm}, orange pixels {force}, "
        f"light share {light:.2f}"
    )
    assert arm > 2000, "the arm is not drawn"
    assert force > 200, "the force curve is not drawn"
    assert 0.3 < light < 0.99, "a blank page, or no plot panels"
