"""Where the dashboard's recording goes, with the blueprint as its default layout.

* ``spawn`` — start the native viewer, its gRPC server on 127.0.0.1 (needs a display);
* ``connect`` — a viewer or proxy that is already running (``rerun+http://…/proxy``);
* ``serve_web`` — the ``rerun`` command serves the web viewer and its gRPC proxy bound to
  127.0.0.1 only (``rerun --serve-web --bind 127.0.0.1``; Rerun's Python
  ``serve_grpc``/``serve_web_viewer`` would bind every interface), and the recording
  connects to it; open the printed URL in a browser on this machine, or through an SSH
  tunnel;
* ``save`` — a ``.rrd`` file (may be combined with any of the above).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import signal
import socket
import subprocess
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import rerun as rr
import rerun.blueprint as rrb

from hpfc_hil.service.loopback import free_port

APP_ID = "hpfc-hil"


@dataclass
class Sink:
    """Up to two recording streams: ``live`` (viewers) and ``file`` (the .rrd), so that a
    viewer can be sent fewer samples per second than the file keeps."""

    live: rr.RecordingStream | None = None
    file: rr.RecordingStream | None = None
    web_url: str | None = None
    grpc_url: str | None = None
    _server: subprocess.Popen | None = field(default=None, repr=False)

    @property
    def server(self) -> subprocess.Popen | None:
        """The viewer or web server this sink started, if any (stopped by :meth:`close`)."""
        return self._server

    @property
    def streams(self) -> list[rr.RecordingStream]:
        return [r for r in (self.live, self.file) if r is not None]

    def close(self) -> None:
        for rec in self.streams:
            rec.flush()
            rec.disconnect()
        if self._server is not None:
            stop_process(self._server)


def rerun_command() -> str:
    """The ``rerun`` binary that came with rerun-sdk. Not the ``rerun`` script in the venv's
    ``bin/``: that is a Python wrapper which runs the binary as its child, so stopping the
    wrapper would leave the server running."""
    try:
        import rerun_cli  # noqa: PLC0415 - shipped with rerun-sdk

        binary = Path(rerun_cli.__file__).with_name("rerun")
        if binary.exists():
            return str(binary)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if not found:
        raise FileNotFoundError("the `rerun` command of rerun-sdk is not installed (pip install rerun-sdk)")
    return found


def stop_process(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    """SIGTERM to the process group it leads (see :func:`start_server`), then SIGKILL."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the dashboard that started it dies, even by
    SIGKILL (Linux's PR_SET_PDEATHSIG; a group of its own keeps it from a terminal's
    Ctrl-C, so nothing else would end it). Elsewhere nothing."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def start_server(args: list[str], ports: tuple[int, ...]) -> subprocess.Popen:
    """``rerun`` with ``args``, in a process group of its own, ended with the dashboard
    (:func:`_die_with_parent`; started from the main thread, whose end is the process's);
    returns once it listens."""
    proc = subprocess.Popen(
        [rerun_command(), *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        preexec_fn=_die_with_parent,  # noqa: PLW1509 - one prctl call before exec
    )
    try:
        for port in ports:
            _wait_for_port(port, proc)
    except BaseException:
        stop_process(proc)
        raise
    return proc


class ViewerError(RuntimeError):
    """The Rerun viewer or web server could not be started."""


def _wait_for_port(port: int, proc: subprocess.Popen, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    what = " ".join(str(a) for a in proc.args[1:3]) if isinstance(proc.args, list) else "rerun"
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            hint = (
                " (the native viewer needs a display: try --serve-web)" if "--serve-web" not in what else ""
            )
            raise ViewerError(f"`rerun {what} …` exited with {proc.returncode}{hint}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise ViewerError(f"`rerun {what} …` did not listen on 127.0.0.1:{port} within {timeout:g} s")


def start_web_server(grpc_port: int, web_port: int, memory_limit: str = "1GiB") -> subprocess.Popen:
    args = [
        "--serve-web",
        "--bind",
        "127.0.0.1",
        "--port",
        str(grpc_port),
        "--web-viewer-port",
        str(web_port),
    ]
    args += ["--server-memory-limit", memory_limit]
    args += ["--newest-first"]  # a browser that joins late sees now first, then the history
    return start_server(args, (grpc_port, web_port))


def open_sink(
    blueprint: rrb.Blueprint,
    *,
    spawn: bool = False,
    connect: str | None = None,
    serve_web: tuple[int, int] | None = None,
    save: Path | None = None,
    recording_name: str = "hpfc",
) -> Sink:
    """A recording stream with the sinks asked for (at least one)."""
    if not (spawn or connect or serve_web or save):
        raise ValueError("dashboard: choose at least one of spawn, connect, serve_web, save")
    if spawn and serve_web:
        raise ValueError("dashboard: spawn and serve_web start a viewer each; choose one")
    sink = Sink()
    live: list = []
    if spawn:
        port = free_port()
        sink._server = start_server(["--bind", "127.0.0.1", "--port", str(port)], (port,))
        live.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
    if serve_web is not None:
        grpc_port, web_port = serve_web
        sink._server = start_web_server(grpc_port, web_port)
        sink.grpc_url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        sink.web_url = f"http://127.0.0.1:{web_port}/?url={quote(sink.grpc_url, safe='')}"
        live.append(rr.GrpcSink(sink.grpc_url))
    if connect:
        live.append(rr.GrpcSink(connect))
    if live:
        sink.live = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())
        sink.live.send_recording_name(f"{recording_name} (live)")
        sink.live.set_sinks(*live, default_blueprint=blueprint)
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        sink.file = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())
        sink.file.send_recording_name(recording_name)
        sink.file.set_sinks(rr.FileSink(str(save)), default_blueprint=blueprint)
    return sink
