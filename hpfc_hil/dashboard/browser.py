"""A screenshot of the served web viewer with headless Chromium, over the DevTools
protocol on a pipe (``--remote-debugging-pipe``: no debugging port is opened).

Chromium's own ``--screenshot`` fires before the viewer has loaded its WebAssembly and
received data; here the page is opened, left to render for ``wait`` seconds, and then
captured with ``Page.captureScreenshot``. Software WebGL (``--disable-gpu``; SwiftShader)
is enough for the viewer. Chromium and the viewer try to reach outside hosts (updates,
fonts, analytics): run this where only loopback exists, e.g. in ``unshare -n``.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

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


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


class _Pipe:
    """DevTools messages: JSON, each ended by a NUL byte."""

    def __init__(self, to_browser: int, from_browser: int):
        self.w, self.r = to_browser, from_browser
        self._buf = b""
        self._id = 0

    def call(self, method: str, params: dict | None = None, session: str | None = None, timeout: float = 30):
        self._id += 1
        msg: dict = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._id:
                    if "error" in reply:
                        raise RuntimeError(f"DevTools {method}: {reply['error']}")
                    return reply.get("result", {})
            chunk = os.read(self.r, 1 << 20)
            if not chunk:
                raise RuntimeError(f"DevTools {method}: Chromium closed the pipe")
            self._buf += chunk
        raise TimeoutError(f"DevTools {method}: no reply in {timeout:g} s")


class HeadlessChromium:
    """A page open in headless Chromium until :meth:`close`; :meth:`capture` any time."""

    def __init__(self, url: str, size: tuple[int, int] = (1600, 1000)):
        exe = find_chromium()
        if exe is None:
            raise FileNotFoundError("no Chromium found (Debian: apt-get install chromium)")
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
        )
        os.close(to_r)
        os.close(from_w)
        self._fds = (to_w, from_r)
        self._pipe = _Pipe(to_w, from_r)
        try:
            target = self._pipe.call("Target.createTarget", {"url": url})["targetId"]
            flat = {"targetId": target, "flatten": True}
            self._session = self._pipe.call("Target.attachToTarget", flat)["sessionId"]
            metrics = {"width": size[0], "height": size[1], "deviceScaleFactor": 1, "mobile": False}
            self._pipe.call("Emulation.setDeviceMetricsOverride", metrics, self._session)
        except BaseException:
            self.close()
            raise

    def capture(self, out: Path) -> Path:
        shot = self._pipe.call("Page.captureScreenshot", {"format": "png"}, self._session, timeout=60)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(base64.b64decode(shot["data"]))
        return out

    def close(self) -> None:
        with contextlib.suppress(RuntimeError, TimeoutError, OSError):
            self._pipe.call("Browser.close", timeout=5)
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        try:
            self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._profile.cleanup()

    def __enter__(self) -> HeadlessChromium:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def screenshot(url: str, out: Path, wait: float = 15.0, size: tuple[int, int] = (1600, 1000)) -> Path:
    """Open ``url`` in headless Chromium, let it render ``wait`` s, write a PNG to ``out``."""
    with HeadlessChromium(url, size) as browser:
        time.sleep(wait)
        return browser.capture(out)
