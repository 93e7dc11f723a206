"""A screenshot of the served web viewer with headless Chromium, over the DevTools
protocol on a pipe (``--remote-debugging-pipe``: no debugging port is opened).

Chromium's own ``--screenshot`` fires before the viewer has loaded its WebAssembly and
received data. Here nothing waits a fixed time; each step waits for what it needs, each
bounded, and a step that does not happen in time raises :class:`BrowserTimeoutError` naming it:

1. the page's ``load`` event (``Page.loadEventFired``, after ``Page.navigate``);
2. the viewer's canvas in the page with a size (polled in the page on its animation
   frames, ``Runtime.evaluate`` awaiting a promise);
3. animation frames being drawn (``requestAnimationFrame`` called back ``frames`` times);
4. ``Page.captureScreenshot`` until the picture passes the caller's test (by default:
   not blank), a few animation frames between two captures.

Software WebGL (``--disable-gpu``; SwiftShader) is enough for the viewer. Chromium and
the viewer try to reach outside hosts (updates, fonts, analytics): run this where only
loopback exists, e.g. in ``unshare -n``.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import logging
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

FLAGS = (
    "--headless=new",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-default-apps",
    "--disable-sync",
    "--no-first-run",
    "--no-default-browser-check",
    "--metrics-recording-only",
    "--mute-audio",
    "--hide-scrollbars",
)

#: [s] at least, for one capture (it waits for a frame; slow while the page is busy)
CAPTURE_TIMEOUT = 30.0

#: a picture's RGB array, height × width × 3, uint8
Picture = np.ndarray


class BrowserTimeoutError(TimeoutError):
    """A step of the browser's did not happen in time; the message names it."""


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


class _Pipe:
    """DevTools messages: JSON, each ended by a NUL byte. Replies are matched to their
    call by id; events read meanwhile are kept, in order, for :meth:`wait_event` (the
    oldest dropped past ``MAX_EVENTS``)."""

    MAX_EVENTS = 10_000

    def __init__(self, to_browser: int, from_browser: int):
        self.w, self.r = to_browser, from_browser
        self._buf = b""
        self._id = 0
        self._replies: dict[int, dict] = {}
        self._events: deque[dict] = deque(maxlen=self.MAX_EVENTS)

    def call(
        self, method: str, params: dict | None = None, session: str | None = None, timeout: float = 30
    ) -> dict:
        self._id += 1
        want = self._id
        msg: dict = {"id": want, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while want not in self._replies:
            self._read(deadline, f"no reply to {method} in {timeout:g} s")
        reply = self._replies.pop(want)
        if "error" in reply:
            raise RuntimeError(f"DevTools {method}: {reply['error']}")
        return reply.get("result", {})

    def wait_event(self, method: str, session: str | None, timeout: float, what: str) -> dict:
        """The params of the next event ``method`` (of ``session``), read or already kept;
        :class:`BrowserTimeoutError` saying ``what`` did not happen after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            for ev in self._events:
                if ev["method"] == method and (session is None or ev.get("sessionId") == session):
                    self._events.remove(ev)
                    return ev.get("params", {})
            self._read(deadline, f"{what} within {timeout:g} s")

    def _read(self, deadline: float, what: str) -> None:
        """Read once (waiting until ``deadline`` at most) and file the complete messages."""
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([self.r], [], [], left)[0]:
            raise BrowserTimeoutError(f"DevTools: {what}")
        chunk = os.read(self.r, 1 << 20)
        if not chunk:
            raise RuntimeError(f"DevTools: Chromium closed the pipe ({what})")
        *raw, self._buf = (self._buf + chunk).split(b"\0")
        for m in raw:
            msg = json.loads(m)
            if "id" in msg:
                self._replies[msg["id"]] = msg
            elif "method" in msg:
                self._events.append(msg)


def decode_png(png: bytes) -> Picture:
    """A PNG's RGB pixels (Pillow, which the dashboard extra brings with rerun-sdk)."""
    from PIL import Image  # noqa: PLC0415

    with Image.open(io.BytesIO(png)) as im:
        return np.asarray(im.convert("RGB"))


def not_blank(pic: Picture, share: float = 0.01, tol: int = 32) -> bool:
    """More than ``share`` of the pixels differ by more than ``tol`` (in a channel) from
    the most common colour: a loading page or an empty canvas is one colour, or nearly."""
    flat = pic.reshape(-1, pic.shape[-1]).astype(np.int32)
    packed = (flat[:, 0] << 16) | (flat[:, 1] << 8) | flat[:, 2]
    values, counts = np.unique(packed, return_counts=True)
    top = values[counts.argmax()]
    dominant = np.array([(top >> 16) & 255, (top >> 8) & 255, top & 255])
    return float((np.abs(flat - dominant).max(axis=1) > tol).mean()) > share


def changed_share(a: Picture, b: Picture) -> float:
    """The share of pixels that differ between two pictures of one size (1.0 if the sizes differ)."""
    if a.shape != b.shape:
        return 1.0
    return float(np.any(a != b, axis=-1).mean())


_LARGEST_CANVAS = """
new Promise((resolve) => {
  const t0 = performance.now();
  const tick = () => {
    let best = null;
    for (const c of document.querySelectorAll("canvas")) {
      if (c.width > 0 && c.height > 0 && (!best || c.width * c.height > best[0] * best[1])) {
        best = [c.width, c.height];
      }
    }
    if ((best && best[0] >= %(w)d && best[1] >= %(h)d) || performance.now() - t0 > %(ms)d) {
      resolve(best);
    } else {
      requestAnimationFrame(tick);
    }
  };
  requestAnimationFrame(tick);
})
"""

_FRAMES = """
new Promise((resolve) => {
  const t0 = performance.now();
  let n = 0;
  const tick = () => {
    n += 1;
    if (n >= %(n)d || performance.now() - t0 > %(ms)d) { resolve(n); } else { requestAnimationFrame(tick); }
  };
  requestAnimationFrame(tick);
})
"""


class HeadlessChromium:
    """A page open in headless Chromium until :meth:`close`: ``url`` is navigated to and
    its ``load`` event waited for (``load_timeout`` s) before the constructor returns."""

    def __init__(self, url: str, size: tuple[int, int] = (1600, 1000), load_timeout: float = 60.0):
        exe = find_chromium()
        if exe is None:
            raise FileNotFoundError("no Chromium found (Debian: apt-get install chromium)")
        self.url, self.size = url, size
        to_r, to_w = os.pipe()  # we write commands, Chromium reads them on its fd 3
        from_r, from_w = os.pipe()  # Chromium writes replies on its fd 4

        def child_fds() -> None:  # fds 3 and 4 in the child, inheritable; the rest close on exec
            a, b = os.dup(to_r), os.dup(from_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self._profile = tempfile.TemporaryDirectory()
        args = [exe, *FLAGS, f"--window-size={size[0]},{size[1]}", f"--user-data-dir={self._profile.name}"]
        if os.geteuid() == 0:
            args.append("--no-sandbox")  # Chromium refuses to run as root with its sandbox
        args.append("--remote-debugging-pipe")
        self._proc = subprocess.Popen(
            args,
            preexec_fn=child_fds,  # noqa: PLW1509 - only dup/dup2 before exec
            close_fds=False,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # its zygote and renderers end with it (close)
        )
        self._closed = False
        os.close(to_r)
        os.close(from_w)
        self._fds = (to_w, from_r)
        self._pipe = _Pipe(to_w, from_r)
        try:
            target = self._pipe.call("Target.createTarget", {"url": "about:blank"})["targetId"]
            flat = {"targetId": target, "flatten": True}
            self._session = self._pipe.call("Target.attachToTarget", flat)["sessionId"]
            metrics = {"width": size[0], "height": size[1], "deviceScaleFactor": 1, "mobile": False}
            self._pipe.call("Emulation.setDeviceMetricsOverride", metrics, self._session)
            self._pipe.call("Page.enable", None, self._session)
            nav = self._pipe.call("Page.navigate", {"url": url}, self._session)
            if nav.get("errorText"):
                raise RuntimeError(f"Chromium could not open {url}: {nav['errorText']}")
            self._pipe.wait_event(
                "Page.loadEventFired", self._session, load_timeout, f"no load event from {url}"
            )
        except BaseException:
            self.close()
            raise

    def evaluate(self, expression: str, timeout: float = 30.0) -> Any:
        """The value of a JavaScript expression in the page (a promise is awaited)."""
        params = {"expression": expression, "awaitPromise": True, "returnByValue": True}
        out = self._pipe.call("Runtime.evaluate", params, self._session, timeout=timeout)
        if "exceptionDetails" in out:
            raise RuntimeError(f"in the page at {self.url}: {out['exceptionDetails'].get('text', out)}")
        return out.get("result", {}).get("value")

    def wait_for_canvas(self, timeout: float = 60.0, share: float = 0.5) -> tuple[int, int]:
        """The size of the page's largest canvas, once it spans at least ``share`` of the
        window each way (a page's canvas is 300 x 150 until its script sizes it)."""
        w, h = round(share * self.size[0]), round(share * self.size[1])
        js = _LARGEST_CANVAS % {"w": w, "h": h, "ms": round(timeout * 1e3)}
        got = self.evaluate(js, timeout=timeout + 30)
        if not got or got[0] < w or got[1] < h:
            raise BrowserTimeoutError(
                f"no canvas of at least {w} x {h} px in {self.url} within {timeout:g} s (largest: {got})"
            )
        return int(got[0]), int(got[1])

    def wait_for_frames(self, frames: int = 10, timeout: float = 60.0) -> None:
        """Until the page has been called back for ``frames`` animation frames."""
        n = self.evaluate(_FRAMES % {"n": frames, "ms": round(timeout * 1e3)}, timeout=timeout + 30)
        if not n or n < frames:
            raise BrowserTimeoutError(
                f"{self.url} drew {n} animation frames of {frames} within {timeout:g} s"
            )

    def capture_png(self, timeout: float = 60.0) -> bytes:
        shot = self._pipe.call("Page.captureScreenshot", {"format": "png"}, self._session, timeout=timeout)
        return base64.b64decode(shot["data"])

    def capture(self, out: Path, timeout: float = 60.0) -> Path:
        png = self.capture_png(timeout)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(png)
        return out

    def capture_when(
        self,
        ready: Callable[[Picture], bool],
        out: Path,
        timeout: float = 120.0,
        what: str = "the page drawn",
        frames_between: int = 5,
        on_capture: Callable[[int, Picture], None] | None = None,
        stable: float | None = None,
    ) -> Path:
        """Captures until ``ready`` says yes of one, ``frames_between`` animation frames
        between two; that one is written to ``out``. With ``stable``, it must also differ
        from the capture before in at most that share of its pixels (a page that has
        finished drawing what it has). :class:`BrowserTimeoutError` naming ``what`` if none
        passes within ``timeout`` s (the last one is written all the same, to look at).
        ``on_capture(n, picture)`` is called with each."""
        deadline = time.monotonic() + timeout
        n = 0
        before: Picture | None = None
        while True:
            try:  # a capture waits for a frame: slow when the page is busy, so a bound of its own
                png = self.capture_png(timeout=max(deadline - time.monotonic(), CAPTURE_TIMEOUT))
            except BrowserTimeoutError as e:
                raise BrowserTimeoutError(f"{what}: {n} screenshots of {self.url}, then {e}") from None
            pic = decode_png(png)
            n += 1
            if on_capture is not None:
                on_capture(n, pic)
            settled = stable is None or (before is not None and changed_share(before, pic) <= stable)
            if settled and ready(pic):
                break
            before = pic
            if time.monotonic() >= deadline:
                out.parent.mkdir(parents=True, exist_ok=True)
                out.write_bytes(png)
                raise BrowserTimeoutError(
                    f"{what}: not in {n} screenshots of {self.url} within {timeout:g} s (the last: {out})"
                )
            self.wait_for_frames(frames_between, timeout=max(deadline - time.monotonic(), 1.0))
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(png)
        log.info("%s after %d screenshot(s)", what, n)
        return out

    def close(self) -> None:
        """Browser.close, then the process group killed if anything of it is left; once."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(RuntimeError, TimeoutError, OSError, ValueError):
            self._pipe.call("Browser.close", timeout=5)
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._proc.wait(timeout=10)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self._proc.pid, signal.SIGKILL)  # the renderers too
        self._proc.wait()
        with contextlib.suppress(OSError):
            self._profile.cleanup()

    def __enter__(self) -> HeadlessChromium:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def wait_until_drawing(browser: HeadlessChromium, timeout: float = 60.0) -> None:
    """The viewer's canvas there and animation frames drawn (steps 2 and 3 above), both
    within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    browser.wait_for_canvas(timeout)
    browser.wait_for_frames(10, max(deadline - time.monotonic(), 1.0))


def screenshot(
    url: str,
    out: Path,
    size: tuple[int, int] = (1600, 1000),
    ready: Callable[[Picture], bool] = not_blank,
    timeout: float = 120.0,
    what: str = "the viewer drawn",
) -> Path:
    """Open ``url`` in headless Chromium and write a PNG of it to ``out`` once it has
    loaded, its canvas draws, and a capture passes ``ready``; all within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    with HeadlessChromium(url, size, load_timeout=timeout) as browser:
        wait_until_drawing(browser, max(deadline - time.monotonic(), 1.0))
        return browser.capture_when(ready, out, max(deadline - time.monotonic(), 1.0), what)
