"""For the tools that need a private network namespace with ``lo`` alone (the bus on
``udp_multicast``; Chromium and the web viewer reaching for outside hosts): run the
script again inside ``unshare -n`` with loopback up and multicast routed on it."""

from __future__ import annotations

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
