"""systemd's notify protocol (sd_notify(3)), without libsystemd: one datagram per message
to the AF_UNIX socket named by $NOTIFY_SOCKET ('@' = abstract namespace). Outside systemd
(no $NOTIFY_SOCKET) every call is a no-op that returns False."""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger(__name__)


class Notifier:
    def __init__(self, address: str | None = None):
        addr = address if address is not None else os.environ.get("NOTIFY_SOCKET", "")
        self.address = "\0" + addr[1:] if addr.startswith("@") else addr
        self._sock: socket.socket | None = None
        if self.address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, **fields: str | int) -> bool:
        """e.g. ``notify(READY=1, STATUS="position")``."""
        if self._sock is None:
            return False
        msg = "\n".join(f"{k}={v}" for k, v in fields.items()).encode()
        try:
            self._sock.sendto(msg, self.address)
        except OSError as e:
            log.warning("sd_notify to %r failed: %s", self.address, e)
            return False
        return True

    def watchdog_usec(self) -> int:
        """$WATCHDOG_USEC if systemd set a watchdog for this process, else 0."""
        try:
            usec = int(os.environ.get("WATCHDOG_USEC", "0"))
        except ValueError:
            return 0
        pid = os.environ.get("WATCHDOG_PID")
        return usec if not pid or pid == str(os.getpid()) else 0

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
