"""What a daemon owns, and how another one can tell: one master per bus, and shared
memory that only its owner (or the next daemon, once the owner is dead) removes.

**The bus lock** (:func:`take_bus_lock`). Before the daemon sends its first frame it takes
an exclusive ``flock`` (``LOCK_EX | LOCK_NB``) on a lock file in a directory every
daemon of the machine uses, whatever its runtime directory: ``$HPFC_LOCK_DIR`` if set
(for a system without the usual directories), else ``/run/lock``, else ``/var/lock``
(:func:`lock_dir`). The file is named from the bus: the python-can interface, the
channel as opened (``udp_multicast``: the multicast group and port; bus.yaml's channel is
not used there) and the inode of the process's network namespace
(``/proc/self/ns/net``), since a ``can0`` or a multicast group in another network
namespace is another bus — ``hpfc-bus-socketcan-can0-net4026531840.lock``. The kernel
releases the lock when the process ends, however it ends; the file stays (removing a
lock file that others may have open would let two daemons hold two locks). It is opened
read-write (created 0644) and, when another user made it, read-only — ``flock`` works on
a read-only descriptor. The holder writes its pid, host name, PID namespace, start time
and runtime directory into the file when it can, so that a daemon that finds the lock
held names the holder (:class:`Holder`; ``/proc/locks`` gives the holder's pid as this
PID namespace sees it). A lock file that cannot be opened or locked for another reason
is :class:`BusLockError`: the daemon refuses to start rather than run unlocked. The
in-process virtual bus (``--sim``, or ``interface: virtual``) is private to its process
and takes no lock.

**Another master heard** (:func:`listen_for_master`). The lock only sees daemons of this
machine and network namespace. Where the bus is shared with other processes or machines
(every interface but python-can's ``virtual``), bring-up first listens for
:data:`LISTEN_WINDOW` seconds, sending nothing, for what only a master sends: a SYNC, an
RPDO to one of the drives, an NMT command, an SDO request to one of the nodes, or a
heartbeat with the master's node id.

**Segment ownership** (:func:`segment_prefix`, :func:`remove_stale_segments`). The loop's
process names its shared-memory segments ``hpfc-<pid>-<n>-<kind>`` (kind: telemetry,
status, req, verdict, control) and holds, for its whole lifetime, a ``flock`` on an owner
lock file beside them, ``hpfc-<pid>-<n>.lock`` in ``/dev/shm``. The lock file is created
under a temporary name, locked, and only then linked into place (a rename that never
replaces an existing file), so its name is never seen unlocked. A daemon that starts
removes a group of segments only when it can take that group's owner lock itself — the
owner is dead, in whatever PID namespace it ran — and never when the lock is held.
Segments without an owner lock file are left alone (logged once): a pid alone cannot
tell a dead owner from one in another PID namespace.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import os
import re
import socket
import stat
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import can

from drivers.bus_config import HEARTBEAT_BASE, RPDO1_BASE, SDO_RX_BASE, BusConfig
from drivers.bus_open import UDP_GROUP, UDP_PORT, BusTap

log = logging.getLogger(__name__)

LOCK_DIR_ENV = "HPFC_LOCK_DIR"  #: overrides the bus lock's directory
LOCK_DIRS = (Path("/run/lock"), Path("/var/lock"))  #: the first that exists is used
SHM_DIR = Path("/dev/shm")  #: where POSIX shared-memory segments (and their owner locks) are
#: how long bring-up listens for another master before it sends anything [s]
LISTEN_WINDOW = 0.25
#: an unlocked temporary owner-lock file older than this is a leftover [s]
STALE_TMP_AGE = 60.0
_MAX_RECORD = 4096  #: bytes of a holder record read back
_RECORD_WAIT = 0.5  #: how long a record being written may take to appear [s]

_SEGMENT = re.compile(r"^(hpfc-\d+-\d+)-(telemetry|status|req|verdict|control)$")
_OWNER = re.compile(r"^(hpfc-\d+-\d+)\.lock$")
_TMP = re.compile(r"^\.hpfc-owner-[A-Za-z0-9_]+\.tmp$")
_reported_unowned: set[str] = set()  #: prefixes already logged as left alone


class BusTakenError(RuntimeError):
    """Another daemon holds the bus's lock; the text names the bus, the file and the holder."""

    def __init__(self, message: str, path: Path, holder: Holder):
        super().__init__(message)
        self.path = path
        self.holder = holder


class BusLockError(RuntimeError):
    """The bus lock cannot be taken for a reason other than another holder; the text says why."""


def _ns_inode(kind: str) -> int | None:
    try:
        return os.stat(f"/proc/self/ns/{kind}").st_ino
    except OSError:
        return None


def netns_inode() -> int | None:
    """The inode of this process's network namespace (None where /proc cannot tell)."""
    return _ns_inode("net")


@dataclass(frozen=True)
class BusId:
    """A bus as the lock sees it: interface, channel as opened, network namespace."""

    interface: str
    channel: str
    netns: int | None  #: inode of the network namespace; None: unknown (one name for all)

    @property
    def file_name(self) -> str:
        chan = re.sub(r"[^A-Za-z0-9._-]", "_", self.channel) or "_"
        net = f"net{self.netns}" if self.netns is not None else "net-unknown"
        return f"hpfc-bus-{self.interface}-{chan}-{net}.lock"

    def describe(self) -> str:
        ns = f"network namespace {self.netns}" if self.netns is not None else "network namespace unknown"
        return f"{self.interface} {self.channel} ({ns})"


def bus_id(interface: str, channel: str) -> BusId:
    """The bus ``drivers.bus_open.open_bus`` opens for ``interface``/``channel``."""
    if interface == "udp_multicast":
        channel = f"{UDP_GROUP}:{UDP_PORT}"  # open_bus's group and port, whatever the channel
    return BusId(interface, channel, netns_inode())


def lock_dir() -> Path:
    """``$HPFC_LOCK_DIR``, else the first of :data:`LOCK_DIRS` that exists;
    :class:`BusLockError` if none does."""
    env = os.environ.get(LOCK_DIR_ENV)
    if env:
        p = Path(env)
        if not p.is_dir():
            raise BusLockError(f"{LOCK_DIR_ENV}={env} is not a directory; the bus lock cannot be made")
        return p
    for p in LOCK_DIRS:
        if p.is_dir():
            return p
    raise BusLockError(
        f"no directory for the bus lock: neither {' nor '.join(map(str, LOCK_DIRS))} exists; set "
        f"{LOCK_DIR_ENV} to a directory every daemon of this machine uses"
    )


@dataclass(frozen=True)
class Holder:
    """Who holds a lock, as far as can be told: what it wrote into the file, and the
    pid ``/proc/locks`` shows in this PID namespace (None: not visible from here)."""

    record: Mapping[str, object] = field(default_factory=dict)
    kernel_pid: int | None = None

    @property
    def pid(self) -> int | None:
        """The holder's pid in this PID namespace if visible, else the one it wrote."""
        if self.kernel_pid:
            return self.kernel_pid
        p = self.record.get("pid")
        return p if isinstance(p, int) else None

    def describe(self) -> str:
        own = self.record.get("pid")
        own_pid = own if isinstance(own, int) else None
        same_ns = self.record.get("pidns") == _ns_inode("pid")
        if self.kernel_pid and own_pid is not None and own_pid != self.kernel_pid:
            who = f"pid {self.kernel_pid} (pid {own_pid} in its own PID namespace)"
        elif self.kernel_pid:
            who = f"pid {self.kernel_pid}"
        elif own_pid is not None:
            who = f"pid {own_pid}" + ("" if same_ns else " in another PID namespace")
        else:
            return "a process that has not written its pid into the lock file (not visible from here)"
        labels = (("host", "host"), ("since", "since"), ("runtime_dir", "runtime dir"))
        extra = [f"{label} {self.record[k]}" for k, label in labels if self.record.get(k)]
        return who + (f" ({', '.join(extra)})" if extra else "")


def _record(about: Mapping[str, object]) -> bytes:
    rec = {
        "pid": os.getpid(),
        "pidns": _ns_inode("pid"),
        "host": socket.gethostname(),
        "since": datetime.now(UTC).isoformat(timespec="seconds"),
        **about,
    }
    return (json.dumps(rec) + "\n").encode()


def _read_record(fd: int) -> dict[str, object]:
    """The holder's record (waits up to :data:`_RECORD_WAIT` for one being written)."""
    deadline = time.monotonic() + _RECORD_WAIT
    while True:
        try:
            raw = os.pread(fd, _MAX_RECORD, 0)
        except OSError:
            return {}
        if raw.endswith(b"\n"):
            try:
                rec = json.loads(raw)
            except ValueError:
                return {}
            return rec if isinstance(rec, dict) else {}
        if time.monotonic() >= deadline:
            return {}
        time.sleep(0.02)


def _kernel_holder(fd: int) -> int | None:
    """The pid /proc/locks shows for the flock on ``fd``'s file (this PID namespace's
    number; None if it is not visible from here or /proc cannot tell)."""
    try:
        st = os.fstat(fd)
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return None
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    for line in lines:
        parts = line.split()
        if "->" in parts or len(parts) < 6 or parts[1] != "FLOCK":
            continue
        if parts[5] == dev and parts[4].isdigit() and int(parts[4]) > 0:
            return int(parts[4])
    return None


def _open_lock_file(path: Path) -> tuple[int, bool]:
    """(fd, writable): read-write (made 0644 if it was not there), else read-only when
    another user made it (or the directory is mounted read-only and the file is there).
    :class:`BusLockError` if neither opens it."""
    common = os.O_CLOEXEC | os.O_NOFOLLOW
    attempts = ((os.O_RDWR | os.O_CREAT, True), (os.O_RDWR, True), (os.O_RDONLY, False))
    first: OSError | None = None  #: why it could not be opened for writing
    for flags, writable in attempts:
        try:
            fd = os.open(path, flags | common, 0o644)
        except OSError as e:
            if e.errno in (errno.EACCES, errno.EPERM, errno.EROFS):  # another user's, or read-only
                first = first or e
                continue
            if e.errno == errno.ENOENT and first is not None:  # it could not be made either
                break
            why = "a symbolic link" if e.errno == errno.ELOOP else e.strerror
            raise BusLockError(f"the bus lock {path} cannot be opened: {why}") from None
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            os.close(fd)
            raise BusLockError(f"the bus lock {path} is not a regular file")
        if writable and st.st_uid == os.geteuid() and stat.S_IMODE(st.st_mode) != 0o644:
            with contextlib.suppress(OSError):
                os.fchmod(fd, 0o644)  # others must open it to test the lock, whatever the umask
        return fd, writable
    why = first.strerror if first is not None else "permission denied"
    raise BusLockError(
        f"the bus lock {path} cannot be made or opened, not even read-only: {why} (the daemon "
        f"needs write access to {path.parent}, e.g. systemd's ReadWritePaths=, or {LOCK_DIR_ENV})"
    )


@dataclass
class BusLock:
    """A held bus lock; the kernel drops it when the process ends, :meth:`release` before."""

    bus: BusId
    path: Path
    fd: int
    writable: bool

    def release(self) -> None:
        if self.fd < 0:
            return
        if self.writable:
            with contextlib.suppress(OSError):
                os.ftruncate(self.fd, 0)  # no record of a holder that is gone
        os.close(self.fd)  # the lock goes with the last descriptor of the open file
        self.fd = -1


def take_bus_lock(
    bus: BusId, directory: Path | None = None, about: Mapping[str, object] | None = None
) -> BusLock:
    """Take ``bus``'s lock in ``directory`` (default :func:`lock_dir`) and write this
    process's record (plus ``about``) into it. :class:`BusTakenError` naming the holder
    if another process holds it; :class:`BusLockError` if it cannot be taken at all."""
    path = (directory or lock_dir()) / bus.file_name
    fd, writable = _open_lock_file(path)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = Holder(_read_record(fd), _kernel_holder(fd))
        os.close(fd)
        msg = (
            f"{bus.describe()} has a master already: another daemon holds its lock {path}, "
            f"{holder.describe()}; one master per bus: stop that daemon first"
        )
        raise BusTakenError(msg, path, holder) from None
    except OSError as e:
        os.close(fd)
        raise BusLockError(f"the bus lock {path} cannot be locked: {e.strerror}") from None
    if writable:
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, _record(about or {}), 0)
        except OSError as e:  # the lock is held; only the record for others is missing
            log.warning("bus lock %s: the holder's record not written: %s", path, e.strerror)
    return BusLock(bus, path, fd, writable)


def _master_frames(cfg: BusConfig) -> dict[int, str]:
    """What only a master sends, by COB-ID, for :func:`listen_for_master`."""
    nodes = [d.node_id for d in cfg.drives] + [cfg.load_cell.node_id]
    kinds: dict[int, str] = {0x000: "an NMT command"}
    for n in nodes:
        kinds[SDO_RX_BASE + n] = f"an SDO request to node {n}"
    for d in cfg.drives:
        kinds[RPDO1_BASE + d.node_id] = f"an RPDO to drive {d.node_id}"
    for cob in set(cfg.rpdo_cob_ids()):  # the shared layout's one RPDO (per drive: named above)
        kinds.setdefault(cob, "an RPDO to the drives")
    kinds[HEARTBEAT_BASE + cfg.master_node_id] = f"a heartbeat of the master's node id {cfg.master_node_id}"
    kinds[cfg.sync_cob_id] = "a SYNC"
    return kinds


def listen_for_master(bus: can.BusABC, cfg: BusConfig, window: float = LISTEN_WINDOW) -> str:
    """Listen on ``bus`` for ``window`` seconds, sending nothing, for a frame only a
    master sends (module docstring); return what was heard first, e.g. ``"a SYNC
    (COB-ID 0x080)"``, or ``""`` if nothing was. The wait is bounded by ``window``."""
    kinds = _master_frames(cfg)
    # a BusTap drops the COB-IDs this side sends (looped back on udp_multicast): before
    # this side has sent anything, every one of them is someone else's
    src = bus.inner if isinstance(bus, BusTap) else bus
    deadline = time.monotonic() + window
    while (left := deadline - time.monotonic()) > 0:
        msg = src.recv(timeout=left)
        if msg is None:
            break
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            continue
        what = kinds.get(msg.arbitration_id)
        if what is not None:
            return f"{what} (COB-ID 0x{msg.arbitration_id:03x})"
    return ""


# --- shared-memory segments --------------------------------------------------------------


@dataclass
class OwnerLock:
    """The owner lock of one group of segments, held while its daemon lives."""

    prefix: str
    path: Path
    fd: int

    def release(self) -> None:
        """Remove the lock file (if it is still this one) and drop the lock. Called after
        the segments are removed."""
        if self.fd < 0:
            return
        with contextlib.suppress(OSError):
            if os.stat(self.path).st_ino == os.fstat(self.fd).st_ino:
                self.path.unlink()
        os.close(self.fd)
        self.fd = -1


def segment_prefix(directory: Path = SHM_DIR) -> tuple[str, OwnerLock]:
    """A segment prefix ``hpfc-<pid>-<n>`` that no other daemon uses, with its owner lock
    ``<prefix>.lock`` in ``directory``, held (module docstring). OSError if no lock file
    can be made there."""
    pid = os.getpid()
    for attempt in range(100):
        prefix = f"hpfc-{pid}-{(time.monotonic_ns() + attempt) % 10**9}"
        names = os.listdir(directory)
        if any(n.startswith(prefix + "-") or n == f"{prefix}.lock" for n in names):
            continue
        fd, tmp = tempfile.mkstemp(prefix=".hpfc-owner-", suffix=".tmp", dir=directory)
        final = directory / f"{prefix}.lock"
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:  # taken by a cleaner as a leftover: try another name
                os.close(fd)
                continue
            os.fchmod(fd, 0o644)  # others open it to test the lock
            os.write(fd, _record({"prefix": prefix}))
            try:
                os.link(tmp, final)  # a rename that never replaces: the name appears locked
            except (FileExistsError, FileNotFoundError):
                os.close(fd)
                continue
        except BaseException:
            with contextlib.suppress(OSError):
                os.close(fd)
            raise
        finally:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        return prefix, OwnerLock(prefix, final, fd)
    raise OSError(errno.EEXIST, f"no free segment prefix in {directory} after 100 tries")


def _take_if_dead(path: Path) -> int | None:
    """The fd of ``path`` locked by this process if nobody else holds it (its owner is
    dead), else None (held, gone, or not ours to open)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        if os.stat(path).st_ino != os.fstat(fd).st_ino:  # replaced meanwhile: not that one
            raise OSError(errno.ESTALE, "replaced")
    except OSError:
        os.close(fd)
        return None
    return fd


def remove_stale_segments(directory: Path = SHM_DIR) -> list[str]:
    """Remove the segments (and owner lock files) of daemons that ended without removing
    them, as told by their owner locks (module docstring); segments whose owner lock is
    held, and segments without one, stay. Returns the names removed."""
    try:
        names = os.listdir(directory)
    except OSError:
        return []
    groups: dict[str, list[str]] = {}
    owners: set[str] = set()
    tmps: list[str] = []
    for name in names:
        if m := _SEGMENT.match(name):
            groups.setdefault(m.group(1), []).append(name)
        elif m := _OWNER.match(name):
            owners.add(m.group(1))
        elif _TMP.match(name):
            tmps.append(name)
    removed: list[str] = []
    unowned = sorted(p for p in groups if p not in owners and p not in _reported_unowned)
    for prefix in sorted(owners):
        lock_path = directory / f"{prefix}.lock"
        fd = _take_if_dead(lock_path)
        if fd is None:
            continue  # its owner lives (or the file is not ours to judge)
        try:
            left = 0
            for name in sorted(groups.get(prefix, ())):
                try:
                    (directory / name).unlink()
                    removed.append(name)
                except FileNotFoundError:
                    pass
                except OSError:
                    left += 1
            if not left:  # while the lock file exists nobody else can take this prefix
                with contextlib.suppress(OSError):
                    lock_path.unlink()
                    removed.append(lock_path.name)
        finally:
            os.close(fd)
    now = time.time()
    for name in tmps:  # a daemon killed while it made its owner lock
        path = directory / name
        with contextlib.suppress(OSError):
            if now - path.lstat().st_mtime < STALE_TMP_AGE:
                continue
            fd = _take_if_dead(path)
            if fd is not None:
                try:
                    path.unlink()
                    removed.append(name)
                finally:
                    os.close(fd)
    segments = [n for n in removed if _SEGMENT.match(n)]
    if segments:
        log.info(
            "removed %d shared-memory segments of ended daemons (their owner locks were free): %s",
            len(segments),
            segments[:5],
        )
    if unowned:
        _reported_unowned.update(unowned)
        log.info(
            "left alone: shared-memory segments in %s without an owner lock file (an older "
            "daemon's, maybe still running; remove them by hand once it is gone): %s%s",
            directory,
            ", ".join(f"{p}-*" for p in unowned[:5]),
            f" and {len(unowned) - 5} more groups" if len(unowned) > 5 else "",
        )
    return removed
