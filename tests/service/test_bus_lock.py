"""One master per bus (hpfc_hil/service/ownership.py): never two masters on one bus.

* The bus lock itself: held by another process it is refused naming the holder's pid; the
  kernel drops it when the holder is SIGKILLed; another network namespace is another bus;
  a lock file another user made is locked read-only and its holder still named.
* Listening for another master: a SYNC, an RPDO or an NMT command on a python-can virtual
  bus pair is heard and named; a quiet bus, or one with the devices' frames only, is not.
* Real processes in the private network namespace (``hpfc sim --interface
  udp_multicast`` as the arm): a second ``hpfc daemon`` on the same bus, with another
  runtime directory, exits 9 naming the first one's pid and sends no frame; the first keeps
  its mode. A daemon that hears another master's SYNC exits 9 too, and sends nothing.

Every process is killed with its group when the test ends (the ``procs`` fixture); every
wait is bounded; verdicts are on exit codes, log lines, states and frame counts."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import can
import pytest
import zenoh
from command_channel import runtime_dir_env
from processes import wait_until

from drivers.bus_config import SDO_RX_BASE, load_bus
from drivers.bus_open import UDP_GROUP, UDP_PORT, BusTap, only_loopback, produced_ids
from hpfc_hil.errors import EXIT_BUS_TAKEN
from hpfc_hil.service.ownership import (
    BusId,
    BusTakenError,
    bus_id,
    listen_for_master,
    netns_inode,
    take_bus_lock,
)
from hpfc_hil.service.zenoh_io import NoDaemonError, command, session_config

START = 90  #: seconds a daemon may take to come up on a loaded machine
BUS = load_bus()

in_private_netns = pytest.mark.skipif(
    not only_loopback()[0],
    reason="needs a private network namespace with lo alone; `.ci/run` runs the suite inside `unshare -n`",
)

#: a process that takes the bus lock of ``argv[1]`` in the directory ``argv[2]`` and holds it
HOLDER = """
import sys, time
from pathlib import Path
from hpfc_hil.service.ownership import bus_id, take_bus_lock
lock = take_bus_lock(bus_id("socketcan", sys.argv[1]), Path(sys.argv[2]), about={"runtime_dir": "/holder"})
print("locked", lock.path, flush=True)
time.sleep(600)
"""


def _holder(procs, channel: str, directory: Path, *prefix: str):
    p = procs.spawn([*prefix, sys.executable, "-c", HOLDER, channel, str(directory)], cwd=Path.cwd())
    assert p.wait_for_line("locked", 60), p.log()
    return p


@pytest.fixture
def lock_dir(tmp_path) -> Path:
    d = tmp_path / "lock"
    d.mkdir()
    return d


def test_a_lock_held_by_another_process_is_refused_naming_its_pid(procs, lock_dir):
    holder = _holder(procs, "can7", lock_dir)
    with pytest.raises(BusTakenError) as e:
        take_bus_lock(bus_id("socketcan", "can7"), lock_dir)
    assert e.value.holder.pid == holder.pid
    text = str(e.value)
    assert f"pid {holder.pid}" in text and str(e.value.path) in text and "socketcan can7" in text, text
    assert "runtime dir /holder" in text, text
    # a second open of the same file in this process is another open file description:
    # refused as well while the holder lives
    with pytest.raises(BusTakenError):
        take_bus_lock(bus_id("socketcan", "can7"), lock_dir)
    # another channel is another bus
    other = take_bus_lock(bus_id("socketcan", "can8"), lock_dir)
    other.release()


def test_two_locks_in_one_process_conflict_too(lock_dir):
    first = take_bus_lock(bus_id("socketcan", "can7"), lock_dir)
    try:
        with pytest.raises(BusTakenError) as e:
            take_bus_lock(bus_id("socketcan", "can7"), lock_dir)
        assert e.value.holder.pid == os.getpid()
    finally:
        first.release()
    take_bus_lock(bus_id("socketcan", "can7"), lock_dir).release()  # free once released


def test_the_lock_is_free_once_its_holder_is_sigkilled(procs, lock_dir):
    holder = _holder(procs, "can7", lock_dir)
    with pytest.raises(BusTakenError):
        take_bus_lock(bus_id("socketcan", "can7"), lock_dir)
    holder.kill_group()
    lock = take_bus_lock(bus_id("socketcan", "can7"), lock_dir)  # no wait: the kernel dropped it
    try:
        assert f'"pid": {os.getpid()}' in lock.path.read_text()  # the new holder's record
    finally:
        lock.release()


def test_udp_multicast_is_locked_by_its_group_whatever_the_channel_says():
    a, b = bus_id("udp_multicast", "hpfc"), bus_id("udp_multicast", "other")
    assert a == b and a.channel == f"{UDP_GROUP}:{UDP_PORT}"
    assert bus_id("socketcan", "can0") != bus_id("socketcan", "can1")


def test_another_network_namespace_is_another_bus(procs, lock_dir):
    here = bus_id("socketcan", "can7")
    assert here.netns == netns_inode() and f"net{here.netns}" in here.file_name
    assert BusId("socketcan", "can7", 1).file_name != BusId("socketcan", "can7", 2).file_name
    probe = subprocess.run(["unshare", "-n", "true"], capture_output=True, check=False)
    if probe.returncode != 0:
        pytest.skip(f"unshare -n failed (not root?): {probe.stderr.decode().strip()}")
    elsewhere = _holder(procs, "can7", lock_dir, "unshare", "-n")
    # the holder in the other namespace locked a file of another name; this one is free
    mine = take_bus_lock(here, lock_dir)
    try:
        names = sorted(p.name for p in lock_dir.iterdir())
        assert len(names) == 2 and here.file_name in names, names
    finally:
        mine.release()
    assert elsewhere.running()


def test_a_lock_file_made_by_another_user_is_locked_read_only_and_its_holder_named(procs):
    if os.geteuid() != 0:
        pytest.skip("needs root to act as another user (nobody)")
    d = Path(tempfile.mkdtemp(prefix="hpfc-lock-", dir="/tmp"))
    try:
        d.chmod(0o1777)  # like /run/lock
        take_bus_lock(bus_id("socketcan", "can7"), d).release()  # root made the file, 0644
        path = d / bus_id("socketcan", "can7").file_name
        assert path.stat().st_uid == 0 and (path.stat().st_mode & 0o777) == 0o644
        # imports first (this interpreter lives in root's home), then nobody takes the lock
        as_nobody = (
            "import os, sys, time; from pathlib import Path; "
            "from hpfc_hil.service.ownership import bus_id, take_bus_lock; "
            "os.setgroups([]); os.setgid(65534); os.setuid(65534); "
            "lock = take_bus_lock(bus_id('socketcan', 'can7'), Path(sys.argv[1])); "
            "print('locked', lock.writable, flush=True); time.sleep(600)"
        )
        holder = procs.spawn([sys.executable, "-c", as_nobody, str(d)], cwd=Path.cwd())
        assert holder.wait_for_line("locked False", 60), holder.log()  # read-only
        with pytest.raises(BusTakenError) as e:
            take_bus_lock(bus_id("socketcan", "can7"), d)
        # it could not write its record into root's file; /proc/locks names it all the same
        assert e.value.holder.record == {} and e.value.holder.pid == holder.pid, e.value.holder
        assert f"pid {holder.pid}" in str(e.value)
    finally:
        shutil.rmtree(d, ignore_errors=True)


def test_a_lock_directory_nobody_can_write_with_no_lock_file_is_refused_saying_why(procs):
    if os.geteuid() != 0:
        pytest.skip("needs root to act as another user (nobody)")
    d = Path(tempfile.mkdtemp(prefix="hpfc-lock-", dir="/tmp"))
    try:
        d.chmod(0o755)  # root's: nobody may not create a file in it
        probe = (
            "import os, sys; from pathlib import Path; "
            "from hpfc_hil.service.ownership import BusLockError, bus_id, take_bus_lock; "
            "os.setgroups([]); os.setgid(65534); os.setuid(65534)\n"
            "try:\n    take_bus_lock(bus_id('socketcan', 'can7'), Path(sys.argv[1]))\n"
            "except BusLockError as e:\n    print('refused:', e)\n"
        )
        r = subprocess.run(
            [sys.executable, "-c", probe, str(d)], capture_output=True, text=True, timeout=60, check=False
        )
        assert r.returncode == 0, r.stderr
        assert r.stdout.startswith("refused: the bus lock ") and "Permission denied" in r.stdout, r.stdout
        assert f"write access to {d}" in r.stdout and "HPFC_LOCK_DIR" in r.stdout, r.stdout
    finally:
        shutil.rmtree(d, ignore_errors=True)


def test_a_daemon_without_a_lock_directory_exits_3_before_it_opens_the_bus(procs, tmp_path):
    """HPFC_LOCK_DIR names no directory: refused, never run unlocked (the bus named here
    does not exist: without the lock check the daemon would exit 5 on it)."""
    env = {**os.environ, "HPFC_LOCK_DIR": str(tmp_path / "no-such-dir"), "HPFC_RUNTIME_DIR": str(tmp_path)}
    d = procs.hpfc("daemon", "--interface", "socketcan", "--channel", "hpfcnosuch0", cwd=tmp_path, env=env)
    assert d.wait(START) == 3, d.log(tail=20)
    err = d.stderr_text
    assert f"HPFC_LOCK_DIR={tmp_path / 'no-such-dir'} is not a directory" in err, err
    assert "never runs without its bus lock" in err and "cannot open the bus" not in err, err
    assert "Traceback" not in err


# --- listening for another master -------------------------------------------------------


def _pair():
    name = f"hpfc-test-{time.monotonic_ns()}"
    return (
        can.Bus(interface="virtual", channel=name, receive_own_messages=False),
        can.Bus(interface="virtual", channel=name, receive_own_messages=False),
    )


def _frame(cob: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=cob, data=data, is_extended_id=False)


def _keep_sending(bus: can.BusABC, msg: can.Message, stop: threading.Event, period: float = 0.005) -> None:
    while not stop.wait(period):
        bus.send(msg)


@pytest.mark.parametrize(
    "frame, heard",
    [
        (_frame(BUS.sync_cob_id), "a SYNC (COB-ID 0x080)"),
        (_frame(BUS.shared_rpdo_cob_id, bytes(6)), "an RPDO to the drives (COB-ID 0x200)"),
        (_frame(0x000, bytes([0x01, 0])), "an NMT command (COB-ID 0x000)"),
        (_frame(SDO_RX_BASE + 2, bytes(8)), "an SDO request to node 2 (COB-ID 0x602)"),
    ],
)
def test_another_masters_frames_are_heard_and_named(frame, heard):
    ours, theirs = _pair()
    stop = threading.Event()
    t = threading.Thread(target=_keep_sending, args=(theirs, frame, stop))
    t.start()
    try:
        assert listen_for_master(ours, BUS, window=2.0) == heard
    finally:
        stop.set()
        t.join(10)
        ours.shutdown()
        theirs.shutdown()


def test_a_sync_is_heard_through_a_tap_that_drops_the_masters_own_cob_ids():
    """On udp_multicast the master's bus is a BusTap that drops its own COB-IDs (looped
    back); before it has sent anything those are another master's, and are heard."""
    ours, theirs = _pair()
    tap = BusTap(ours, produced_ids(BUS, "master"))
    theirs.send(_frame(BUS.sync_cob_id))
    try:
        assert listen_for_master(tap, BUS, window=2.0) == "a SYNC (COB-ID 0x080)"
    finally:
        tap.shutdown()
        theirs.shutdown()


def test_a_quiet_bus_and_the_devices_frames_are_no_master():
    ours, theirs = _pair()
    try:
        assert listen_for_master(ours, BUS, window=0.2) == ""
        # the devices' frames: TPDOs, heartbeats, EMCY, SDO responses
        for cob in (0x181, 0x18A, 0x701, 0x081, 0x581):
            theirs.send(_frame(cob, bytes(8)))
        t0 = time.monotonic()
        assert listen_for_master(ours, BUS, window=0.2) == ""
        assert time.monotonic() - t0 < 10  # bounded by its window (generous for a loaded machine)
    finally:
        ours.shutdown()
        theirs.shutdown()


# --- real daemons on the netns udp_multicast bus ----------------------------------------


def _client(runtime: Path):
    return zenoh.open(session_config(connect=[f"unixsock-stream/{runtime}/zenoh.sock"]))


def _status(client) -> dict | None:
    try:
        return command(client, "status", timeout=2.0)
    except NoDaemonError:
        return None


class _Listener:
    """Every frame on the netns udp_multicast bus, counted by COB-ID, on a thread."""

    def __init__(self) -> None:
        self.bus = can.Bus(interface="udp_multicast", channel=UDP_GROUP, port=UDP_PORT, fd=False)
        self.counts: Counter[int] = Counter()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.1)
            if msg is not None:
                self.counts[msg.arbitration_id] += 1

    def close(self) -> Counter[int]:
        self._stop.set()
        self._t.join(10)
        self.bus.shutdown()
        return self.counts


def _bring_up_frames(counts: Counter[int]) -> dict[str, int]:
    """Frames a master sends at bring-up and never in cyclic operation: NMT, SDO requests."""
    nodes = [d.node_id for d in BUS.drives] + [BUS.load_cell.node_id]
    return {"NMT": counts[0x000], "SDO requests": sum(counts[SDO_RX_BASE + n] for n in nodes)}


DAEMON_FLAGS = ("--missing-cycles", "500", "--overrun-limit", "100000", "--missed-limit", "100000")


@in_private_netns
def test_a_second_daemon_on_the_same_bus_exits_9_before_any_frame_and_the_first_keeps_its_mode(
    procs, tmp_path, runtime_dirs
):
    sim = procs.hpfc("sim", "--interface", "udp_multicast", "--profile", "soft", cwd=tmp_path)
    assert sim.wait_for_line("emulator ready", START), sim.log()
    run_a, run_b = runtime_dirs("a"), runtime_dirs("b")
    a = procs.hpfc(
        "daemon", "--interface", "udp_multicast", *DAEMON_FLAGS, cwd=tmp_path, env=runtime_dir_env(run_a)
    )
    client = _client(run_a)
    try:
        wait_until(
            lambda: (s := _status(client)) is not None and s["mode"] == "idle",
            START,
            interval=0.3,
            what=f"daemon A in idle\n{a.log(tail=30)}",
        )
        assert command(client, "position")["ok"]
        before = wait_until(
            lambda: (s := _status(client)) is not None and s["mode"] in ("position", "hold") and s,
            30,
            what="daemon A in position",
        )
        listener = _Listener()
        try:
            b = procs.hpfc(
                "daemon",
                "--interface",
                "udp_multicast",
                *DAEMON_FLAGS,
                cwd=tmp_path,
                env=runtime_dir_env(run_b),
            )
            rc = b.wait(START)
        finally:
            counts = listener.close()
        err = b.stderr_text
        assert rc == EXIT_BUS_TAKEN, b.log(tail=30)
        assert "has a master already" in err and f"pid {a.pid}" in err, err
        lock_file = bus_id("udp_multicast", "hpfc").file_name
        assert lock_file in err and f"runtime dir {run_a}" in err, err
        assert "no frame was sent" in err and "Traceback" not in err, err
        assert "bring-up" not in err and "service process" not in err, err  # refused before both
        # daemon A's cyclic frames kept coming while B ran; no bring-up frame from anyone
        assert counts[BUS.sync_cob_id] > 0, counts
        assert _bring_up_frames(counts) == {"NMT": 0, "SDO requests": 0}, counts
        after = _status(client)
        assert after is not None and after["loop_pid"] == a.pid, after
        assert after["mode"] in ("position", "hold") and after["fault"] == "", after
        assert after["cycles"] > before["cycles"]
        assert a.running() and sim.running()
    finally:
        client.close()


@in_private_netns
def test_a_daemon_that_hears_another_masters_sync_exits_9_and_sends_nothing(procs, tmp_path, runtime_dirs):
    """A master the lock cannot see (another machine on a real bus; here a bare python-can
    sender that holds no lock) is heard before bring-up."""
    rogue = can.Bus(interface="udp_multicast", channel=UDP_GROUP, port=UDP_PORT, fd=False)
    stop = threading.Event()
    t = threading.Thread(target=_keep_sending, args=(rogue, _frame(BUS.sync_cob_id), stop, 0.002))
    t.start()
    listener = _Listener()
    try:
        d = procs.hpfc(
            "daemon",
            "--interface",
            "udp_multicast",
            *DAEMON_FLAGS,
            cwd=tmp_path,
            env=runtime_dir_env(runtime_dirs("c")),
        )
        rc = d.wait(START)
    finally:
        counts = listener.close()
        stop.set()
        t.join(10)
        rogue.shutdown()
    err = d.stderr_text
    assert rc == EXIT_BUS_TAKEN, d.log(tail=30)
    assert "has another master: heard a SYNC (COB-ID 0x080)" in err and "no frame was sent" in err, err
    assert "Traceback" not in err and "bring-up done" not in err, err
    assert _bring_up_frames(counts) == {"NMT": 0, "SDO requests": 0}, counts
    # the only SYNCs were the rogue's own (it sent them, the listener heard them)
    assert counts[BUS.sync_cob_id] > 0
    assert sum(n for cob, n in counts.items() if cob != BUS.sync_cob_id) == 0, counts
