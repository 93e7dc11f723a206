"""Loopback helpers shared by the tools, the tests and the dashboard's servers (the web
viewer's ports). The daemon's command channel is its Unix socket; loopback TCP for it
needs the credentials of ``hpfc auth init`` (:mod:`hpfc_hil.service.endpoints`)."""

from __future__ import annotations

import socket


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
