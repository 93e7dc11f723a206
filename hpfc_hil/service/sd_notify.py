"""systemd's notify protocol (sd_notify(3)), without libsystemd: one datagram per message
to the AF_UNIX socket named by $NOTIFY_SOCKET ('@' = abstract namespace). Outside systemd
(no $NOTIFY_SOCKET) every call is a no-op that returns False.

The socket is non-blocking: the loop thread sends WATCHDOG=1 and STATUS= itself, and a
datagram socket whose reader is behind (its queue is full) would block ``sendto`` — a
stalled loop because of a slow reader. A message that cannot be sent at once is dropped
and counted (``dropped``); the next WATCHDOG=1 comes a half watchdog period later."""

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
        self.dropped = 0  #: messages not sent because the reader's queue was full
        if self.address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.setblocking(False)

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
        except BlockingIOError:  # the reader is behind: never wait for it
            self.dropped += 1
            if self.dropped in (1, 10, 100) or self.dropped % 10_000 == 0:
                log.warning(
                    "sd_notify: %d messages dropped (the notify socket's reader is behind)", self.dropped
                )
            return False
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
