"""A fault dump that fails half-way leaves nothing behind (hpfc_hil/service/fault_dumps.py):
on a real full file system — a 64 KiB tmpfs, mounted in a mount namespace of its own
(``unshare -m``) so that nothing outlives the test — and, anywhere, with numpy's writer
made to fail after it has written part of the file. Verdicts on the directory's listing,
the failure count and the log line."""

from __future__ import annotations

import errno
import json
import logging
import shutil
import subprocess
import sys

import numpy as np
import pytest

from hpfc_hil.service import fault_dumps
from hpfc_hil.service.fault_dumps import FaultDumpWriter, Snapshot, check_writable, now_utc

#: run in the mount namespace: a dump too big for the tmpfs, then a small one
_ON_TMPFS = """
import json, logging, sys
from pathlib import Path
import numpy as np
from hpfc_hil.service.fault_dumps import FaultDumpWriter, Snapshot, check_writable, now_utc
logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
d = Path(sys.argv[1])
check_writable(d)  # room for a small file: the daemon would start
w = FaultDumpWriter(d, keep=20)
big = {"cycle": np.arange(500), "q": np.random.default_rng(1).random((500, 64))}  # 256 kB
w.submit(Snapshot(7, "big", big, now_utc()))
w.submit(Snapshot(8, "small", {"cycle": np.arange(5)}, now_utc()))
w.close()
print(json.dumps({"failed": w.failed, "written": [p.name for p in w.files],
                  "listing": sorted(p.name for p in d.iterdir())}))
"""


def test_a_dump_that_fills_the_disk_leaves_no_partial_file(tmp_path):
    if shutil.which("unshare") is None:
        pytest.skip("needs unshare (util-linux) to mount a tmpfs in a mount namespace of its own")
    d = tmp_path / "full"
    d.mkdir()
    script = f'mount -t tmpfs -o size=64k tmpfs "$1" || exit 97; exec "{sys.executable}" -c "$2" "$1"'
    r = subprocess.run(
        ["unshare", "--mount", "--propagation", "private", "sh", "-c", script, "sh", str(d), _ON_TMPFS],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    if r.returncode == 97 or (r.returncode != 0 and r.stderr.startswith("unshare:")):
        pytest.skip(f"cannot mount a tmpfs in a mount namespace here (needs root): {r.stderr.strip()}")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.splitlines()[-1])
    assert out["failed"] == 1, out
    assert len(out["written"]) == 1 and out["written"][0].endswith("-cycle8.npz"), out
    assert out["listing"] == out["written"], out  # no fault-…-cycle7.tmp.npz, nothing else
    assert "fault dump of cycle 7 not written to" in r.stderr and "No space left on device" in r.stderr
    assert list(d.iterdir()) == []  # the tmpfs went with its namespace


def _snapshot(cycle: int) -> Snapshot:
    return Snapshot(cycle, "test", {"cycle": np.arange(5), "q": np.zeros((5, 3))}, now_utc())


def test_a_writer_that_fails_after_writing_part_leaves_no_partial_file(tmp_path, monkeypatch, caplog):
    """numpy's writer puts part of the file on disk, then the disk is full (ENOSPC); then
    a writer that fails with something other than OSError: each time the temporary file is
    removed, the failure counted and logged, and the next dump is written."""
    real_savez = np.savez

    def full_disk(file, *args, **kwargs):
        with open(file, "wb") as f:
            f.write(b"PK\x03\x04" + b"\0" * 1000)  # the start of a zip archive
        raise OSError(errno.ENOSPC, "No space left on device")

    def broken(file, *args, **kwargs):
        with open(file, "wb") as f:
            f.write(b"PK\x03\x04")
        raise ValueError("object arrays cannot be saved")

    check_writable(tmp_path)
    w = FaultDumpWriter(tmp_path, keep=20)
    with caplog.at_level(logging.ERROR, logger=fault_dumps.__name__):
        for cycle, writer in ((1, full_disk), (2, broken), (3, real_savez)):
            monkeypatch.setattr(fault_dumps.np, "savez", writer)
            w._write(_snapshot(cycle))  # what the writer thread does with each snapshot
    w.close()
    assert w.failed == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [w.files[0].name]
    assert w.files[0].name.endswith("-cycle3.npz")
    text = caplog.text
    assert "fault dump of cycle 1 not written to" in text and "No space left on device" in text
    assert "fault dump of cycle 2 not written to" in text and "ValueError: object arrays" in text
