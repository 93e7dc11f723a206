"""``hpfc dashboard``: the daemon's telemetry, live, into Rerun."""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from hpfc_hil.config import RobotConfig
from hpfc_hil.dashboard.bridge import Bridge, BridgeCounters
from hpfc_hil.dashboard.columns import TelemetryLogger
from hpfc_hil.dashboard.layout import blueprint
from hpfc_hil.dashboard.sinks import open_sink
from hpfc_hil.service.zenoh_io import session_config

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LiveOptions:
    connect: str = "tcp/127.0.0.1:7447"  #: the daemon's Zenoh endpoint
    credentials: tuple[str, str | dict] | None = None  #: (user, password or certificate) with roles
    spawn: bool = False
    viewer: str | None = None  #: a running viewer/proxy, rerun+http://…/proxy
    serve_web: tuple[int, int] | None = None  #: (gRPC port, web port) on 127.0.0.1
    save: Path | None = None
    record_raw: Path | None = None  #: also write the raw samples (.bin) for later
    window: float = 10.0
    seconds: float | None = None
    mount_x: float | None = 0.48
    batch_period: float = 0.05
    live_rate: float | None = 200.0  #: samples per second to viewers (None: all); the .rrd gets all


def run_live(
    robot: RobotConfig,
    opts: LiveOptions,
    stop: threading.Event | None = None,
    announce: Callable[[str], None] = log.info,
) -> BridgeCounters:
    """Bridge until ``stop`` is set or ``opts.seconds`` have passed (or Ctrl-C);
    ``announce`` gets the web viewer's URL when one is served."""
    stop = stop or threading.Event()
    cfg = session_config(connect=[opts.connect])
    if opts.credentials is not None:
        from hpfc_hil.service.access import apply_client  # noqa: PLC0415

        apply_client(cfg, *opts.credentials)
    session = zenoh.open(cfg)
    raw = opts.record_raw.open("wb") if opts.record_raw else None
    bp = blueprint(opts.window)
    sink = open_sink(bp, spawn=opts.spawn, connect=opts.viewer, serve_web=opts.serve_web, save=opts.save)
    try:
        if sink.web_url:
            announce(f"web viewer: {sink.web_url}")
        loggers = []
        if sink.live is not None:
            loggers.append(TelemetryLogger(sink.live, robot, rate=opts.live_rate))
        if sink.file is not None:
            loggers.append(TelemetryLogger(sink.file, robot))
        for lg in loggers:
            lg.static(opts.mount_x)
        bridge = Bridge(session, loggers, batch_period=opts.batch_period, raw_out=raw).start()
        with contextlib.suppress(KeyboardInterrupt):
            stop.wait(opts.seconds)
        counters = bridge.stop()
        log.info(
            "dashboard: %d samples received, %d sent to Rerun, %d missing in the stream, %d rejected",
            counters.received,
            counters.sent,
            counters.gaps,
            counters.rejected,
        )
        return counters
    finally:
        sink.close()
        session.close()
        if raw is not None:
            raw.close()
