"""Where the daemon's command channel lives, and who can reach it.

* **local** (the default, ``zenoh_listen: [local]`` and the CLI's ``--connect local``):
  a Unix socket, ``unixsock-stream/<runtime dir>/zenoh.sock``, the only kind of endpoint
  accepted without authentication: its directory and its own mode decide who connects.
  The runtime directory is ``$HPFC_RUNTIME_DIR`` if set, else ``/run/hpfc`` where it
  exists (the systemd unit's ``RuntimeDirectory=``: owner ``hpfc``, group
  ``hpfc-operators``, mode 0750 — members of ``hpfc-operators`` may connect), else
  ``$XDG_RUNTIME_DIR/hpfc``, else ``/tmp/hpfc-<uid>``. Only the directory's owner can
  create the socket in it, so no other user's process can take the path and answer in
  the daemon's place: the daemon makes the directory (0700) or refuses one that another
  user owns, that others may write or that is a symbolic link; the CLI refuses to talk
  through a directory that is not the daemon's (owned by this user, root or the ``hpfc``
  service user, writable by its owner alone, not a symbolic link). The socket file's
  mode is not left to the umask: :func:`restrict_socket` sets it to 0660 when its
  directory lets its group in, else 0600, and :func:`session_umask` is the umask to open
  the session under, so that the socket is never born wider.
* **loopback** (TCP, UDP, TLS or QUIC on 127.0.0.0/8, ::1 or ``localhost``): any local
  user can reach it, so the daemon refuses it unless the Zenoh config authenticates every
  peer — usrpwd (``transport.auth.usrpwd.dictionary_file``) on any protocol, or mTLS on
  ``tls/`` and ``quic/`` — and enables the access control list with
  ``default_permission: deny``. ``auth_dir`` (``hpfc auth init``) adds both.
* **network**: anything else. Only ``tls/`` or ``quic/`` with mTLS and the access control
  list (the lab profile, ``config/zenoh-lab.json5``); usrpwd alone is not enough there.

:func:`exposure_problem` applies these rules to the listen endpoints and to the Zenoh
config's connect endpoints (whatever the session connects to can send it queries), and
to its mode: a ``client`` session takes its queries from the router it connects to.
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
ENCRYPTED = ("tls", "quic")  #: the protocols mTLS applies to
SOCKET_MODE_GROUP = 0o660  #: the socket's mode when its directory lets its group in
SOCKET_MODE_OWNER = 0o600  #: the socket's mode otherwise
_ACCEPTED_LOOPBACK = (
    "accepted: the local Unix socket (local), or auth_dir from `hpfc auth init` "
    "(usrpwd: transport.auth.usrpwd.dictionary_file{mtls}, with the access control list)"
)
_ACCEPTED_NETWORK = (
    "accepted off loopback: tls/ or quic/ endpoints with mTLS and the access control list "
    "(the lab profile, config/zenoh-lab.json5; usrpwd alone is not enough there)"
)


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


def is_unix(endpoint: str) -> bool:
    """``local`` or a ``unixsock-stream/`` endpoint."""
    return endpoint == LOCAL or endpoint.startswith(UNIX_PREFIX)


def is_loopback(endpoint: str) -> bool:
    """A Unix socket, or TCP/UDP/TLS/QUIC on 127.0.0.0/8, ::1 or ``localhost``."""
    if is_unix(endpoint):
        return True
    _proto, _, rest = endpoint.partition("/")
    host = re.split(r"[?#]", rest)[0].rsplit(":", 1)[0].strip("[]").split("%")[0]
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost: it may resolve to anything


# --- what a Zenoh config enables -------------------------------------------------------


def _get(zenoh_config, key: str):
    """The value at ``key`` (``a/b/c``) as JSON data; None for a key this Zenoh lacks."""
    try:
        return json.loads(zenoh_config.get_json(key))
    except Exception:  # zenoh.ZError: a key this Zenoh does not know
        return None


def session_mode(zenoh_config) -> str:
    """``peer`` (Zenoh's default), ``client`` or ``router``."""
    return _get(zenoh_config, "mode") or "peer"


def config_endpoints(zenoh_config, key: str) -> list[str]:
    """``listen/endpoints`` or ``connect/endpoints`` for the session's mode (Zenoh allows
    a list, or an object with one list per mode)."""
    value = _get(zenoh_config, key)
    if isinstance(value, dict):
        value = value.get(session_mode(zenoh_config))
    return [str(e) for e in value] if isinstance(value, list) else []


def _has_usrpwd(zenoh_config) -> bool:
    return bool((_get(zenoh_config, "transport/auth/usrpwd") or {}).get("dictionary_file"))


def _mtls_missing(zenoh_config, side: str) -> list[str]:
    """What ``transport/link/tls`` lacks for mTLS on the ``listen`` or ``connect`` side."""
    tls = _get(zenoh_config, "transport/link/tls") or {}
    missing = [
        k for k in ("root_ca_certificate", f"{side}_certificate", f"{side}_private_key") if not tls.get(k)
    ]
    if tls.get("enable_mtls") is not True:
        missing.insert(0, "enable_mtls: true")
    return missing


def _acl_missing(zenoh_config) -> str:
    """What ``access_control`` lacks ('' when it is on and denies by default)."""
    acl = _get(zenoh_config, "access_control") or {}
    if acl.get("enabled") is not True:
        return "access_control.enabled: true"
    if acl.get("default_permission") != "deny":
        return f"access_control.default_permission is {acl.get('default_permission')!r}, not 'deny'"
    return ""


# --- the rule --------------------------------------------------------------------------


def _describe(endpoint: str, side: str, mode: str) -> str:
    """The endpoint as a message names it; a connect one with what the session does there."""
    if side == "listen":
        return f"listen endpoint {endpoint}"
    if mode == "client":
        return (
            f"connect endpoint {endpoint} (mode client: the session takes its queries from the router there)"
        )
    return (
        f"connect endpoint {endpoint} (mode {mode}: the session connects there, and what answers "
        "can query it)"
    )


def _network_problem(endpoint: str, side: str, zenoh_config) -> str | None:
    """Off loopback: tls/quic with mTLS, or why not."""
    proto = endpoint.partition("/")[0]
    if proto not in ENCRYPTED:
        return f"is not loopback and not encrypted; {_ACCEPTED_NETWORK}"
    missing = _mtls_missing(zenoh_config, side)
    if missing:
        return (
            f"is not loopback and the Zenoh config lacks mTLS (transport.link.tls: {', '.join(missing)}); "
            + _ACCEPTED_NETWORK
        )
    return None


def _loopback_problem(endpoint: str, side: str, zenoh_config) -> str | None:
    """On loopback: usrpwd, or mTLS on tls/quic, or why neither."""
    proto = endpoint.partition("/")[0]
    mtls_applies = proto in ENCRYPTED
    has_mtls = not _mtls_missing(zenoh_config, side)
    if _has_usrpwd(zenoh_config) or (mtls_applies and has_mtls):
        return None
    if mtls_applies:
        lacking = "no usrpwd, no mTLS"
    elif has_mtls:
        lacking = f"no usrpwd; the config's mTLS applies to tls/ and quic/ only, not to {proto}/"
    else:
        lacking = "no usrpwd"
    reach = "connect" if side == "listen" else "listen there"
    return (
        f"is loopback {proto.upper()} without authentication ({lacking}): any local user could {reach}; "
        + _ACCEPTED_LOOPBACK.format(mtls=", or mTLS: transport.link.tls" if mtls_applies else "")
    )


def _unix_connect_problem(endpoint: str) -> str | None:
    """A Unix socket the session connects to: its directory must be one only this user,
    root or the service user can have made the socket in (:func:`check_for_client`)."""
    resolved = resolve([endpoint])[0]
    path = socket_path(resolved)
    if path is None:  # "unixsock-stream/" with no path: Zenoh refuses it at open
        return None
    try:
        if _dir_stat(path.parent, "its directory", "refused") is None:
            return (
                f"its directory {path.parent} does not exist (anyone who may make it could listen "
                "there); accepted: a socket in an existing directory of this user, root or "
                f"{SERVICE_USER!r} that nobody else may write"
            )
        check_for_client(resolved)
    except EndpointError as e:
        return str(e)
    return None


def _endpoint_problem(endpoint: str, side: str, zenoh_config, mode: str) -> str | None:
    """Why ``endpoint`` (a ``listen`` or ``connect`` one) is not safe with this config."""
    if is_unix(endpoint):
        problem = _unix_connect_problem(endpoint) if side == "connect" else None
        return None if problem is None else f"{_describe(endpoint, side, mode)}: {problem}"
    loopback = is_loopback(endpoint)
    check = _loopback_problem if loopback else _network_problem
    problem = check(endpoint, side, zenoh_config)
    if problem is None:
        acl = _acl_missing(zenoh_config)
        if not acl:
            return None
        problem = (
            f"is {'authenticated' if loopback else 'not loopback'} but the Zenoh config has no access "
            f"control ({acl}); accepted: the access control list that auth_dir adds (`hpfc auth init`)"
        )
    return f"{_describe(endpoint, side, mode)} {problem}"


def exposure_problem(endpoints: list[str], zenoh_config) -> str | None:
    """Why a session with this Zenoh config, listening on ``endpoints``, would expose the
    command channel (None: it does not). Checked: ``endpoints`` and the config's own
    ``listen/endpoints``, its ``connect/endpoints`` and its ``mode``. Accepted without
    authentication: Unix sockets alone (one the session connects to in a directory that
    :func:`check_for_client` accepts; :func:`prepare_for_daemon` checks the listen ones).
    Loopback TCP, UDP, TLS or QUIC: usrpwd
    (``transport/auth/usrpwd/dictionary_file``) or, on tls/quic, mTLS, and
    ``access_control`` enabled with ``default_permission: deny``. Anything else: tls/quic
    with mTLS (``transport/link/tls``: enable_mtls, root_ca_certificate and the side's
    certificate and private key) and that access control."""
    mode = session_mode(zenoh_config)
    connect = config_endpoints(zenoh_config, "connect/endpoints")
    if mode == "client" and not connect:
        return (
            "the Zenoh session is in mode client with no connect endpoints: a client takes its "
            "queries from the router it connects to and none is named; accepted: mode peer "
            "(config/zenoh.json5), or mode client with connect endpoints that pass these checks"
        )
    listen = list(dict.fromkeys([*endpoints, *config_endpoints(zenoh_config, "listen/endpoints")]))
    for side, eps in (("listen", listen), ("connect", connect)):
        for e in eps:
            problem = _endpoint_problem(e, side, zenoh_config, mode)
            if problem:
                return problem
    return None


# --- the local socket ------------------------------------------------------------------


def _owner_ok_for_client(uid: int) -> bool:
    if uid in (os.getuid(), 0):
        return True
    try:
        return uid == pwd.getpwnam(SERVICE_USER).pw_uid
    except KeyError:
        return False


def _dir_stat(d: Path, what: str, verdict: str) -> os.stat_result | None:
    """``d``'s own status, opened with O_NOFOLLOW (None if it is not there);
    EndpointError if it is a symbolic link or not a directory. ``what`` names it in the
    message, ``verdict`` ends it."""
    try:
        fd = os.open(d, os.O_PATH | os.O_DIRECTORY | os.O_NOFOLLOW)
    except FileNotFoundError:
        return None
    except OSError as e:
        if os.path.islink(d):
            raise EndpointError(
                f"{what} {d} is a symbolic link (to {os.readlink(d)}); accepted: a directory, "
                f"not a link to one; {verdict}"
            ) from None
        raise EndpointError(f"{what} {d} is not a directory ({e.strerror or e}); {verdict}") from None
    try:
        return os.fstat(fd)
    finally:
        os.close(fd)


def group_may_enter(d: Path) -> bool:
    """Whether ``d`` is a directory (itself, not a link to one) that lets its group reach
    what is in it (group search permission), and that group is this process's own (the
    group a socket made here gets: the unit's ``Group=hpfc-operators`` on /run/hpfc). A
    runtime directory the daemon makes is 0700; one given by ``$HPFC_RUNTIME_DIR`` that
    lets this process's group in says that group may command the arm. A directory of
    another group gives the socket to its owner alone."""
    try:
        st = os.lstat(d)
    except OSError:
        return False
    return stat.S_ISDIR(st.st_mode) and bool(st.st_mode & stat.S_IXGRP) and st.st_gid == os.getegid()


def socket_umask(endpoint: str) -> int:
    """The umask under which a session listening on ``endpoint`` is opened, so that its
    socket is never born wider than :func:`restrict_socket` makes it: 0o007 when the
    socket's directory lets its group in, else (and for endpoints that are no Unix
    socket) 0o077."""
    path = socket_path(endpoint)
    return 0o007 if path is not None and group_may_enter(path.parent) else 0o077


def session_umask(endpoints: list[str]) -> int:
    """The strictest :func:`socket_umask` of ``endpoints``; 0o077 for none."""
    mask = 0
    for e in endpoints:
        mask |= socket_umask(e)
    return mask or 0o077


def restrict_socket(endpoint: str) -> None:
    """Set the socket file of a ``unixsock-stream/`` endpoint to 0660 when its directory
    lets its group in (the unit's /run/hpfc: group hpfc-operators, 0750), else 0600;
    nothing for another endpoint. EndpointError if the path is missing, a symbolic link or
    not a socket, or was replaced while being set."""
    path = socket_path(endpoint)
    if path is None:
        return
    mode = SOCKET_MODE_GROUP if group_may_enter(path.parent) else SOCKET_MODE_OWNER
    try:
        before = os.lstat(path)
    except OSError as e:
        raise EndpointError(f"the socket {path} cannot be found to set its mode: {e.strerror or e}") from None
    if stat.S_ISLNK(before.st_mode):
        raise EndpointError(f"{path} is a symbolic link, not the session's socket; refused")
    if not stat.S_ISSOCK(before.st_mode):
        raise EndpointError(f"{path} is not a socket (mode {stat.filemode(before.st_mode)}); refused")
    try:
        os.chmod(path, mode)
        after = os.lstat(path)
    except OSError as e:
        raise EndpointError(
            f"the mode of the socket {path} cannot be set to {mode:o}: {e.strerror or e}"
        ) from None
    if (after.st_dev, after.st_ino) != (before.st_dev, before.st_ino) or stat.S_IMODE(after.st_mode) != mode:
        raise EndpointError(f"the socket {path} was replaced while its mode was set to {mode:o}; refused")


def prepare_for_daemon(endpoint: str) -> None:
    """The daemon's side of a local socket endpoint: make its directory (0700) or check
    it is this user's, writable by nobody else and not a symbolic link; remove a socket a
    dead daemon left; EndpointError if a process already listens there (a daemon already
    running) or the directory is not safe."""
    path = socket_path(endpoint)
    if path is None:
        return
    d = path.parent
    what = "the socket directory"
    st = _dir_stat(d, what, "refused")
    if st is None:
        try:
            d.mkdir(mode=0o700, parents=True)
            os.chmod(d, 0o700)  # not left to the umask
        except FileExistsError:
            pass  # made meanwhile: checked below like any other
        except OSError as e:
            raise EndpointError(f"{what} {d} cannot be made: {e.strerror or e}") from None
        st = _dir_stat(d, what, "refused")
        if st is None:
            raise EndpointError(f"{what} {d} went away as it was made; refused")
    if st.st_uid != os.getuid():
        raise EndpointError(
            f"{what} {d} belongs to uid {st.st_uid}, not to this user ({os.getuid()}): "
            "another user could answer in the daemon's place; refused"
        )
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise EndpointError(
            f"{what} {d} is writable by group or others (mode {stat.S_IMODE(st.st_mode):o}); "
            "accepted: writable by its owner alone"
        )
    _remove_stale_socket(path)


def _remove_stale_socket(path: Path) -> None:
    """Remove a socket nobody listens on; EndpointError if something else is at ``path``."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if stat.S_ISLNK(st.st_mode):
        raise EndpointError(f"{path} is a symbolic link; accepted: nothing there, or a socket; refused")
    if not stat.S_ISSOCK(st.st_mode):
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
    """The CLI's side: EndpointError unless the socket's directory is the daemon's (and
    neither it nor the socket is a symbolic link)."""
    path = socket_path(endpoint)
    if path is None:
        return
    d = path.parent
    refuse = "not talking to whatever listens there"
    st = _dir_stat(d, "the daemon's socket directory", refuse)
    if st is None:
        return  # no daemon there: the connection fails with "no daemon answered"
    if not _owner_ok_for_client(st.st_uid):
        raise EndpointError(
            f"the daemon's socket directory {d} belongs to uid {st.st_uid} (accepted: this user, root "
            f"or {SERVICE_USER!r}); {refuse}"
        )
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise EndpointError(
            f"the daemon's socket directory {d} is writable by group or others "
            f"(mode {stat.S_IMODE(st.st_mode):o}); {refuse}"
        )
    if path.is_symlink():
        raise EndpointError(f"the daemon's socket {path} is a symbolic link (accepted: a socket); {refuse}")
