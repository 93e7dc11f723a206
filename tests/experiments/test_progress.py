"""``hpfc_hil.experiments.progress``: lines on a non-terminal, nothing on stdout ever, and a user's
mistake in $HPFC_PROGRESS is a warning, not a traceback."""

from __future__ import annotations

import io
import logging
import subprocess
import sys

import pytest

from hpfc_hil.experiments.progress import Progress, resolve_mode


def test_lines_every_tenth_and_the_last_one():
    err = io.StringIO()
    with Progress(20, "job", "runs", mode="lines", stream=err, delay=0.0) as p:
        for i in range(20):
            p.advance(1, f"run {i + 1}")
    lines = err.getvalue().splitlines()
    assert len(lines) == 10  # one per 10 %, the last at 100 %
    assert lines[0].startswith("job: 2/20 runs (10 %): run 2")
    assert lines[-1].startswith("job: 20/20 runs (100 %): run 20")


def test_a_job_of_nothing_shows_nothing():
    err = io.StringIO()
    with Progress(0, "job", mode="lines", stream=err, delay=0.0) as p:
        p.advance(1)
    assert p.mode == "off" and err.getvalue() == ""


def test_a_bad_env_value_is_a_warning_and_auto(monkeypatch, caplog):
    monkeypatch.setenv("HPFC_PROGRESS", "loud")
    with caplog.at_level(logging.WARNING, logger="hpfc_hil.experiments.progress"):
        assert resolve_mode(None, io.StringIO()) == "lines"  # auto on a non-terminal
    assert "HPFC_PROGRESS = 'loud'; accepted: auto, bar, lines, off (auto is used)" in caplog.text
    with pytest.raises(ValueError, match="accepted: auto, bar, lines, off"):
        resolve_mode("loud")  # a caller's own argument is a programming error


def test_a_closed_stderr_means_no_progress_and_nothing_on_stdout():
    """`hpfc demo --json 2>&-`: stdout holds the JSON alone."""
    code = (
        "import sys; sys.stderr = None\n"
        "from hpfc_hil.experiments.progress import Progress\n"
        "with Progress(10, 'job', mode='lines', delay=0.0) as p:\n"
        "    p.advance(10)\n"
        "print('result')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 0, r.stderr
    assert r.stdout == "result\n"
