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


def screenshot(url: str, out: Path, wait: float = 15.0, size: tuple[int, int] = (1600, 1000)) -> Path:
    """Open ``url`` in headless Chromium, wait ``wait`` s, write a PNG to ``out``."""
    exe = find_chromium()
    if exe is None:
        raise FileNotFoundError("no Chromium found (Debian: apt-get install chromium)")
    to_r, to_w = os.pipe()  # we write commands, Chromium reads them on its fd 3
    from_r, from_w = os.pipe()  # Chromium writes replies on its fd 4

    def child_fds() -> None:  # fds 3 and 4 in the child, inheritable; the rest close on exec
        a, b = os.dup(to_r), os.dup(from_w)
        os.dup2(a, 3)
        os.dup2(b, 4)

    with tempfile.TemporaryDirectory() as profile:
        args = [exe, *FLAGS, f"--window-size={size[0]},{size[1]}", f"--user-data-dir={profile}"]
        if os.geteuid() == 0:
            args.append("--no-sandbox")  # Chromium refuses to run as root with its sandbox
        args.append("--remote-debugging-pipe")
        proc = subprocess.Popen(
            args,
            preexec_fn=child_fds,  # noqa: PLW1509 - only dup/dup2 before exec
            close_fds=False,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(to_r)
        os.close(from_w)
        pipe = _Pipe(to_w, from_r)
        try:
            target = pipe.call("Target.createTarget", {"url": url})["targetId"]
            session = pipe.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
            pipe.call(
                "Emulation.setDeviceMetricsOverride",
                {"width": size[0], "height": size[1], "deviceScaleFactor": 1, "mobile": False},
                session,
            )
            time.sleep(wait)
            shot = pipe.call("Page.captureScreenshot", {"format": "png"}, session, timeout=60)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_bytes(base64.b64decode(shot["data"]))
            with contextlib.suppress(RuntimeError, TimeoutError, OSError):
                pipe.call("Browser.close", timeout=5)
        finally:
            os.close(to_w)
            os.close(from_r)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    return out
