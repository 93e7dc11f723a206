"""The served web viewer, screenshotted by headless Chromium over the DevTools pipe.

Runs where the suite runs in a private network namespace with ``lo`` alone (CI), since
Chromium and the viewer reach for outside hosts; skips elsewhere, or without Chromium,
saying why. The picture is checked for what the dashboard draws: the arm in its blue,
the force curve in orange, and plot panels (not a blank or a loading page)."""

from __future__ import annotations

import numpy as np
import pytest
from bus_helpers import lockstep_telemetry
from matplotlib import image

from drivers.bus_open import only_loopback
from hpfc_hil.dashboard.browser import find_chromium, screenshot
from hpfc_hil.dashboard.columns import ARM_BLUE, ORANGE, TelemetryLogger
from hpfc_hil.dashboard.layout import blueprint
from hpfc_hil.dashboard.sinks import open_sink
from hpfc_hil.loopback import free_port
from hpfc_hil.telemetry import decode_many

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
    px = (img[..., :3] * 255).astype(int)
    return int((np.abs(px - np.array(rgb)).max(axis=2) <= tol).sum())


def test_the_served_web_viewer_shows_the_dashboard(robot, ctrl_cfg, tmp_path):
    rows = decode_many(lockstep_telemetry(robot, ctrl_cfg, 5000, force_at=3000))
    sink = open_sink(blueprint(window=5.0), serve_web=(free_port(), free_port()))
    try:
        logger = TelemetryLogger(sink.live, robot, rate=200.0)  # type: ignore[arg-type]
        logger.static(mount_x=0.48)
        for i in range(0, rows.size, 100):
            logger.send(rows[i : i + 100])
        sink.live.flush()  # type: ignore[union-attr]
        assert sink.web_url and sink.web_url.startswith("http://127.0.0.1:")
        shot = screenshot(sink.web_url, tmp_path / "dashboard.png", wait=15.0)
    finally:
        server = sink.server
        sink.close()
    assert server is not None and server.poll() is not None  # the rerun server is gone with the sink
    img = image.imread(shot)
    assert img.shape[:2] == (1000, 1600)
    arm, force = _pixels_near(img, ARM_BLUE), _pixels_near(img, ORANGE)
    light = (img[..., :3].mean(axis=2) > 0.9).mean()
    print(f"\nscreenshot {shot}: arm-blue pixels {arm}, orange pixels {force}, light share {light:.2f}")
    assert arm > 2000, "the arm is not drawn"
    assert force > 200, "the force curve is not drawn"
    assert 0.3 < light < 0.99, "a blank page, or no plot panels"
