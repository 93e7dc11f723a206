"""A client slow to read its telemetry never holds up another client's commands (the
cause of a stall of the command worker that tools/stop_flood_stress.py found).

The daemon publishes telemetry at 1 kHz. A client whose telemetry callback is slower than
that stops reading its link; were telemetry sent at the replies' priority and with
blocking congestion control, the daemon's replies to that client would queue behind it,
and ``query.reply()`` would block — in the command worker, or in the one Zenoh callback
thread that answers ``stop`` and ``status`` for every client — until Zenoh closed the
link after 5 s. So telemetry, status and audit are published below the replies' priority
and dropped rather than waited for (:class:`hpfc_hil.service.zenoh_io.CommandServer`).

Real ``hpfc daemon --sim`` on its Unix socket, real Zenoh sessions; verdicts on counts (every
``status`` of the healthy client answered within its 2 s timeout, the slow client's link
never closed), not on latencies."""

from __future__ import annotations

import os
import threading
import time

from processes import wait_until

START = 90  #: s a daemon may take to load PyBullet and bring the bus up on a loaded machine


def test_a_slow_telemetry_reader_never_delays_another_clients_commands(tmp_path, procs):
    import zenoh  # noqa: PLC0415

    from hpfc_hil.service.access import command_key  # noqa: PLC0415
    from hpfc_hil.service.zenoh_io import TELEMETRY_KEY, NoDaemonError, command, session_config  # noqa: PLC0415

    runtime = tmp_path / "run"
    d = procs.hpfc("daemon", "--sim", cwd=tmp_path, env={**os.environ, "HPFC_RUNTIME_DIR": str(runtime)})
    endpoint = f"unixsock-stream/{runtime / 'zenoh.sock'}"
    healthy = zenoh.open(session_config(connect=[endpoint]))
    slow = zenoh.open(session_config(connect=[endpoint]))
    done = threading.Event()
    try:

        def idle() -> bool:
            try:
                return command(healthy, "status", timeout=2.0).get("mode") == "idle"
            except NoDaemonError:
                return False

        wait_until(idle, START, interval=0.2, what=f"idle\n{d.log(tail=30)}")
        read = [0]

        def sluggish(_sample) -> None:  # 10 ms a sample: at most 100 of the 1000 a second
            read[0] += 1
            time.sleep(0.01)

        slow.declare_subscriber(TELEMETRY_KEY, sluggish)
        in_flight: list = []

        def slow_queries() -> None:  # the slow client asks too: its replies queue behind its telemetry
            while not done.wait(0.2):
                in_flight.append(slow.get(command_key("status", None), payload="{}", timeout=10))

        t = threading.Thread(target=slow_queries, daemon=True)
        t.start()
        wait_until(lambda: read[0] >= 100, 60, what="the slow reader behind its telemetry")
        answered = 0
        for _ in range(15):
            try:
                command(healthy, "status", timeout=2.0)
                answered += 1
            except NoDaemonError:
                pass
            time.sleep(0.2)
        stop = command(healthy, "stop", timeout=2.0)
        done.set()
        t.join(5)
        assert answered == 15, f"{answered} of 15 status queries answered within 2 s\n{d.log(tail=30)}"
        assert stop["ok"], stop
        assert "Closing transport" not in d.stderr_text, d.log(tail=30)
    finally:
        done.set()
        slow.close()
        healthy.close()
