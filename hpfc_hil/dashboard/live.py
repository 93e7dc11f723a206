"""``hpfc dashboard``: the daemon's telemetry, live, into Rerun and/or an MCAP file.

Rerun is imported only when a Rerun sink is asked for (viewer, web viewer or ``.rrd``);
an MCAP-only dashboard does without it.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from hpfc_hil.config import RobotConfig
from hpfc_hil.dashboard.bridge import Bridge, BridgeCounters, RowSink
from hpfc_hil.dashboard.mcap_sink import McapSink
from hpfc_hil.service.endpoints import LOCAL, resolve
from hpfc_hil.service.zenoh_io import session_config

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LiveOptions:
    connect: str = LOCAL  #: the daemon's Zenoh endpoint; local: its Unix socket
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
    mcap: Path | None = None  #: also write every sample to this .mcap (Foxglove)

    @property
    def rerun(self) -> bool:
        """Whether a Rerun sink is asked for."""
        return bool(self.spawn or self.viewer or self.serve_web or self.save)


def run_live(
    robot: RobotConfig,
    opts: LiveOptions,
    stop: threading.Event | None = None,
    announce: Callable[[str], None] = log.info,
    on_bridge: Callable[[Bridge], None] | None = None,
) -> BridgeCounters:
    """Bridge until ``stop`` is set or ``opts.seconds`` have passed (or Ctrl-C);
    ``announce`` gets the web viewer's URL when one is served; ``on_bridge`` is given the
    running bridge (its counters), e.g. to wait for samples."""
    if not (opts.rerun or opts.mcap):
        raise ValueError("dashboard: choose at least one of spawn, connect, serve_web, save, mcap")
    stop = stop or threading.Event()
    cfg = session_config(connect=resolve([opts.connect]))
    if opts.credentials is not None:
        from hpfc_hil.service.access import apply_client  # noqa: PLC0415

        apply_client(cfg, *opts.credentials)
    session = zenoh.open(cfg)
    raw = opts.record_raw.open("wb") if opts.record_raw else None
    sink = None
    mcap: McapSink | None = None
    try:
        loggers: list[RowSink] = []
        if opts.rerun:
            from hpfc_hil.dashboard.columns import TelemetryLogger  # noqa: PLC0415 - Rerun loads only here
            from hpfc_hil.dashboard.layout import blueprint  # noqa: PLC0415
            from hpfc_hil.dashboard.sinks import open_sink  # noqa: PLC0415

            sink = open_sink(
                blueprint(opts.window),
                spawn=opts.spawn,
                connect=opts.viewer,
                serve_web=opts.serve_web,
                save=opts.save,
            )
            if sink.web_url:
                announce(f"web viewer: {sink.web_url}")
            rerun_loggers = []
            if sink.live is not None:
                rerun_loggers.append(TelemetryLogger(sink.live, robot, rate=opts.live_rate))
            if sink.file is not None:
                rerun_loggers.append(TelemetryLogger(sink.file, robot))
            for lg in rerun_loggers:
                lg.static(opts.mount_x)
            loggers += rerun_loggers
        if opts.mcap is not None:
            mcap = McapSink(opts.mcap, robot, source=opts.connect)
            loggers.append(mcap)  # last: the Rerun loggers get a batch first, as without it
        bridge = Bridge(session, loggers, batch_period=opts.batch_period, raw_out=raw).start()
        try:
            if on_bridge is not None:
                on_bridge(bridge)
            with contextlib.suppress(KeyboardInterrupt):
                stop.wait(opts.seconds)
        finally:
            counters = bridge.stop()
        log.info(
            "dashboard: %d samples received, %d sent to the sinks, %d missing in the stream, %d rejected",
            counters.received,
            counters.sent,
            counters.gaps,
            counters.rejected,
        )
        return counters
    finally:
        if mcap is not None:
            s = mcap.close()
            log.info("dashboard: %d samples and %d events written to %s", s.rows, s.events, s.path)
        if sink is not None:
            sink.close()
        session.close()
        if raw is not None:
            raw.close()
