"""The command path supervised (hpfc_hil/service/service_spawner.py, daemon.py; issue 23,
"SIGTERM to the service process alone leaves no command path").

* A service process that ends while the daemon runs — SIGTERM sent to it alone (it exits
  0), then SIGKILL — is started again each time: ``status`` answers with a new service
  pid and generation, the loop keeps its mode and its cycle count, no fault.
* When it cannot be started again (its Zenoh config file broken after the daemon started,
  so every start exits 6), after ``service_restart_tries`` failed starts the loop faults
  by itself (kind ``command_path``) — read from the status block in shared memory, since
  nothing answers over Zenoh — and the daemon's log says so once. With the file repaired a
  later try starts one, the cause clears, and ``fault_reset`` brings the loop to idle.
* SIGTERM to the daemon's whole process group (systemd's stop) ends it cleanly, and no
  service process is left behind.

Real processes (``hpfc daemon --sim``) on the daemon's Unix socket in a runtime directory
of the test's own; every process is killed with its group at the end (the ``procs``
fixture), every wait is bounded, verdicts are on states, counts and log lines."""

from __future__ import annotations

import os
import shutil
import signal
import sys
import tempfile
from pathlib import Path

import pytest
import yaml
import zenoh
from processes import group_members, wait_until

from hpfc_hil.config import default_config_dir
from hpfc_hil.loop.faults import FaultKind
from hpfc_hil.service.ownership import SHM_DIR
from hpfc_hil.service.status_block import StatusReader
from hpfc_hil.service.zenoh_io import NoDaemonError, command, session_config

START = 90  #: seconds a daemon may take to load PyBullet and bring the bus up on a loaded machine


@pytest.fixture
def runtime() -> Path:
    """A short runtime directory (a Unix socket path has at most 107 bytes), removed after."""
    d = Path(tempfile.mkdtemp(prefix="hpfc-cp-", dir="/tmp"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _service_file(directory: Path, **top) -> Path:
    """config/service.yaml with top-level values replaced, its Zenoh config beside it."""
    d = yaml.safe_load((default_config_dir() / "service.yaml").read_text())
    d.update(top)
    path = directory / "service.yaml"
    path.write_text(yaml.safe_dump(d))
    shutil.copy(default_config_dir() / "zenoh.json5", directory / "zenoh.json5")
    return path


def _status(client) -> dict | None:
    try:
        return command(client, "status", timeout=2.0)
    except NoDaemonError:
        return None


def _block_status(loop_pid: int) -> dict | None:
    """The loop's status as its status block in shared memory holds it."""
    names = [n for n in os.listdir(SHM_DIR) if n.startswith(f"hpfc-{loop_pid}-") and n.endswith("-status")]
    if len(names) != 1:
        return None
    reader = StatusReader(names[0])
    try:
        return reader.read()
    finally:
        reader.close()


@pytest.fixture
def daemon(procs, tmp_path, runtime):
    """A daemon with the emulated arm, service restarts fast (0.2 s, 3 tries), a client
    session on its socket, and its service file's directory (for the Zenoh config)."""
    cfg = _service_file(tmp_path, service_restart_tries=3, service_restart_backoff=0.2)
    env = {**os.environ, "HPFC_RUNTIME_DIR": str(runtime)}
    d = procs.spawn(
        [sys.executable, "-m", "hpfc_hil.cli", "daemon", "--sim", "--config", str(cfg)],
        cwd=tmp_path,
        env=env,
    )
    client = zenoh.open(session_config(connect=[f"unixsock-stream/{runtime}/zenoh.sock"]))
    try:
        wait_until(
            lambda: (s := _status(client)) is not None and s["mode"] == "idle",
            START,
            interval=0.3,
            what=f"the daemon in idle\n{d.log(tail=40)}",
        )
        yield d, client, tmp_path
    finally:
        client.close()


def _in_position(client) -> dict:
    assert command(client, "position")["ok"]
    return wait_until(  # type: ignore[return-value]
        lambda: (s := _status(client)) is not None and s["mode"] in ("position", "hold") and s,
        30,
        what="the joint move to start",
    )


def test_a_service_process_sigtermed_or_sigkilled_alone_is_started_again(daemon):
    d, client, _cfg_dir = daemon
    st = _in_position(client)
    generation = st["service"]["generation"]
    assert generation == 1
    for sig, ended in ((signal.SIGTERM, "(exit code 0)"), (signal.SIGKILL, "(exit code -9) by SIGKILL")):
        old = st["service"]["pid"]
        os.kill(old, sig)
        assert d.wait_for_line(f"service process {old} ended {ended} while the daemon runs", 30), d.log(20)
        new = wait_until(
            lambda old=old: (s := _status(client)) is not None and s["service"]["pid"] != old and s,
            60,
            interval=0.3,
            what=f"a new service process after {sig.name}\n{d.log(tail=20)}",
        )
        generation += 1
        assert new["service"]["generation"] == generation, new["service"]
        assert new["loop_pid"] == d.pid and new["cycles"] > st["cycles"]
        assert new["mode"] in ("position", "hold") and new["fault"] == "", new
        st = new
    assert "command path lost" not in d.stderr_text
    # systemd's stop: SIGTERM to the whole unit, the service process and the loop's at
    # once; the daemon stops cleanly and leaves no service process behind, whichever of
    # the two saw the signal first
    os.killpg(d.pgid, signal.SIGTERM)
    assert d.wait(60) == 0, d.log(tail=30)
    assert "drive states at shutdown" in d.stderr_text, d.log(tail=30)
    wait_until(lambda: not group_members(d.pgid), 30, what="the daemon's process group to be gone")


def test_the_loop_stops_by_itself_when_the_service_process_cannot_be_started_again(daemon):
    d, client, cfg_dir = daemon
    st = _in_position(client)
    zenoh_file = cfg_dir / "zenoh.json5"
    good = zenoh_file.read_text()
    zenoh_file.write_text("{ listen: [ this is not json5 ")  # every new service process exits 6
    old = st["service"]["pid"]
    os.kill(old, signal.SIGKILL)
    assert d.wait_for_line(f"service process {old} ended (exit code -9) by SIGKILL", 30), d.log(20)
    faulted = wait_until(
        lambda: (s := _block_status(d.pid)) is not None and s["mode"] == "fault" and s,
        60,
        interval=0.2,
        what=f"the loop to fault by itself\n{d.log(tail=20)}",
    )
    assert faulted["fault_kinds"] == [FaultKind.COMMAND_PATH], faulted
    # the reason says why: the tries and the service process's exit code
    assert "(3 tries in a row" in faulted["fault"] and "exit code 6" in faulted["fault"], faulted
    assert any("3 tries in a row" in c for c in faulted["causes"]), faulted  # still present
    assert d.wait_for_line("service_spawner: command path lost: ", 10)
    assert d.stderr_text.count("service_spawner: command path lost: ") == 1, d.log(tail=30)
    assert _status(client) is None  # nothing answers meanwhile
    # the daemon keeps trying; a repaired file lets a new service process start
    zenoh_file.write_text(good)
    assert d.wait_for_line("command path back", 60), d.log(tail=20)
    back = wait_until(
        lambda: (s := _status(client)) is not None and s,
        60,
        interval=0.3,
        what=f"a new service process to answer\n{d.log(tail=20)}",
    )
    assert back["mode"] == "fault" and back["service"]["pid"] != old, back
    # the command path cause is gone; the operator resets the fault (a fall of the arm
    # under zero torque may have raised other causes meanwhile: reset until idle)
    wait_until(
        lambda: not any("command path" in c for c in (_status(client) or {"causes": ["?"]})["causes"]),
        10,
        what="the command path cause to clear",
    )

    def idle() -> bool:
        s = _status(client)
        if s is not None and s["mode"] == "fault":
            command(client, "fault_reset", timeout=30)
        return s is not None and s["mode"] == "idle"

    wait_until(idle, 60, interval=0.5, what=f"idle after fault_reset\n{d.log(tail=20)}")
    assert d.running()
