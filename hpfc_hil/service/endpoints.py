"""Where the daemon's command channel lives, and who can reach it.

* **local** (the default, ``zenoh_listen: [local]`` and the CLI's ``--connect local``):
  a Unix socket, ``unixsock-stream/<runtime dir>/zenoh.sock``. The runtime directory is
  ``$HPFC_RUNTIME_DIR`` if set, else ``/run/hpfc`` where it exists (the systemd unit's
  ``RuntimeDirectory=``: owner ``hpfc``, group ``hpfc-operators``, mode 0750 — members of
  ``hpfc-operators`` may connect), else ``$XDG_RUNTIME_DIR/hpfc``, else
  ``/tmp/hpfc-<uid>``. Only the directory's owner can create the socket in it, so no other
  user's process can take the path and answer in the daemon's place: the daemon makes
  the directory (0700) or refuses one that another user owns or that others may write;
  the CLI refuses to talk through a directory that is not the daemon's (owned by this
  user, root or the ``hpfc`` service user, and writable by its owner alone).
* **loopback** TCP (``tcp/127.0.0.1:PORT``): any local process can connect; what the
  tests and the tools use, each on a port of its own.
* **network**: anything else. The daemon refuses it unless its Zenoh config enables
  TLS with client certificates (mTLS) and the access control list
  (:func:`exposure_problem`) — the lab profile, ``config/zenoh-lab.json5``.
"""

from __future__ import annotations

import ipaddress
import json
import os
import pwd
import re
import socket
import stat
from pathlib import Path

LOCAL = "local"
SOCKET_NAME = "zenoh.sock"
SERVICE_USER = "hpfc"
UNIX_PREFIX = "unixsock-stream/"


class EndpointError(RuntimeError):
    """The command channel cannot be used safely as configured; the text says why."""


def runtime_dir() -> Path:
    env = os.environ.get("HPFC_RUNTIME_DIR")
    if env:
        return Path(env)
    run = Path("/run/hpfc")
    if run.is_dir():
        return run
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg:
        return Path(xdg) / "hpfc"
    return Path(f"/tmp/hpfc-{os.getuid()}")


def local_endpoint() -> str:
    return f"{UNIX_PREFIX}{runtime_dir() / SOCKET_NAME}"


def resolve(endpoints: list[str] | tuple[str, ...]) -> list[str]:
    """``local`` → the local socket's endpoint; the others as they are."""
    return [local_endpoint() if e == LOCAL else e for e in endpoints]


def socket_path(endpoint: str) -> Path | None:
    if not endpoint.startswith(UNIX_PREFIX):
        return None
    return Path(re.split(r"[?#]", endpoint[len(UNIX_PREFIX) :])[0])


def is_loopback(endpoint: str) -> bool:
    """A Unix socket, or TCP/UDP/TLS/QUIC on 127.0.0.0/8, ::1 or ``localhost``."""
    if endpoint == LOCAL or endpoint.startswith(UNIX_PREFIX):
        return True
    _proto, _, rest = endpoint.partition("/")
    host = re.split(r"[?#]", rest)[0].rsplit(":", 1)[0].strip("[]").split("%")[0]
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost: it may resolve to anything


def exposure_problem(endpoints: list[str], zenoh_config) -> str | None:
    """Why listening on ``endpoints`` with this Zenoh config would expose the command
    channel (None: it does not). Anything but loopback needs ``tls`` (or ``quic``)
    endpoints, mTLS (``transport/link/tls``: enable_mtls, root_ca_certificate,
    listen_certificate, listen_private_key) and ``access_control/enabled``."""
    exposed = [e for e in endpoints if not is_loopback(e)]
    if not exposed:
        return None
    plain = [e for e in exposed if e.partition("/")[0] not in ("tls", "quic")]
    if plain:
        return (
            f"{plain[0]} is not loopback and not encrypted; accepted off loopback: tls/ or quic/ "
            "endpoints with mTLS and the access control list (the lab profile, config/zenoh-lab.json5)"
        )

    def get(key: str):
        try:
            return json.loads(zenoh_config.get_json(key))
        except Exception:  # a key this Zenoh does not know
            return None

    tls = get("transport/link/tls") or {}
    missing = [
        k for k in ("root_ca_certificate", "listen_certificate", "listen_private_key") if not tls.get(k)
    ]
    if tls.get("enable_mtls") is not True:
        missing.insert(0, "enable_mtls: true")
    if missing:
        return (
            f"{exposed[0]} is not loopback and the Zenoh config lacks mTLS "
            f"(transport.link.tls: {', '.join(missing)}); refused"
        )
    if get("access_control/enabled") is not True:
        return (
            f"{exposed[0]} is not loopback and the Zenoh config has no access control "
            "(access_control.enabled); refused"
        )
    return None


def _owner_ok_for_client(uid: int) -> bool:
    if uid in (os.getuid(), 0):
        return True
    try:
        return uid == pwd.getpwnam(SERVICE_USER).pw_uid
    except KeyError:
        return False


def prepare_for_daemon(endpoint: str) -> None:
    """The daemon's side of a local socket endpoint: make its directory (0700) or check
    it is this user's and writable by nobody else; remove a socket a dead daemon left;
    EndpointError if a process already listens there (a daemon already running) or the
    directory is not safe."""
    path = socket_path(endpoint)
    if path is None:
        return
    d = path.parent
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = d.stat()
    except OSError as e:
        raise EndpointError(f"the socket directory {d} cannot be made: {e.strerror or e}") from None
    if st.st_uid != os.getuid():
        raise EndpointError(
            f"the socket directory {d} belongs to uid {st.st_uid}, not to this user ({os.getuid()}): "
            "another user could answer in the daemon's place; refused"
        )
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise EndpointError(
            f"the socket directory {d} is writable by group or others (mode {stat.S_IMODE(st.st_mode):o}); "
            "accepted: writable by its owner alone"
        )
    if path.exists() or path.is_symlink():
        if not stat.S_ISSOCK(path.lstat().st_mode):
            raise EndpointError(f"{path} exists and is not a socket; refused")
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(1.0)
            try:
                s.connect(str(path))
            except OSError:
                path.unlink()  # nobody listens: left by a daemon that was killed
                return
        raise EndpointError(f"a process already listens on {path} (another daemon running?)")


def check_for_client(endpoint: str) -> None:
    """The CLI's side: EndpointError unless the socket's directory is the daemon's."""
    path = socket_path(endpoint)
    if path is None:
        return
    d = path.parent
    try:
        st = d.stat()
    except FileNotFoundError:
        return  # no daemon there: the connection fails with "no daemon answered"
    if not _owner_ok_for_client(st.st_uid):
        raise EndpointError(
            f"the daemon's socket directory {d} belongs to uid {st.st_uid} (accepted: this user, root "
            f"or {SERVICE_USER!r}); not talking to whatever listens there"
        )
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise EndpointError(
            f"the daemon's socket directory {d} is writable by group or others "
            f"(mode {stat.S_IMODE(st.st_mode):o}); not talking to whatever listens there"
        )
