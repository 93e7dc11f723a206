"""What the tools that run hpfc as processes share:

* :func:`reexec_in_netns` — for the tools that need a private network namespace with
  ``lo`` alone (the bus on ``udp_multicast``; Chromium and the web viewer reaching for
  outside hosts): run the script again inside ``unshare -n`` with loopback up and
  multicast routed on it;
* :data:`PY` and :func:`cli` — the ``hpfc`` command line, one client command as JSON."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

SETUP = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"


def _quote(a: str) -> str:
    return "'" + a.replace("'", "'\\''") + "'"


def reexec_in_netns(script: str, name: str) -> int:
    """Run ``script`` with this process's arguments in a fresh namespace; its exit code."""
    if os.geteuid() != 0 or not shutil.which("unshare"):
        print(
            f"{name}: needs a private network namespace with lo alone; run as root, or inside `unshare -n`",
            file=sys.stderr,
        )
        return 2
    inner = " ".join([sys.executable, _quote(str(Path(script).resolve())), *map(_quote, sys.argv[1:])])
    return subprocess.call(["unshare", "-n", "sh", "-c", f"{SETUP} && exec {inner}"])


PY = [sys.executable, "-m", "hpfc_hil.cli"]


def cli(endpoint: str, *args: str) -> tuple[int, dict]:
    """``hpfc ARGS --connect ENDPOINT --json``: its exit code and its JSON reply."""
    r = subprocess.run(
        [*PY, *args, "--connect", endpoint, "--json"], capture_output=True, text=True, timeout=30, check=False
    )
    out = r.stdout.strip().splitlines()
    return r.returncode, json.loads(out[-1]) if out else {}
