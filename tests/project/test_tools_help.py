"""Every tool's ``--help``: it exits 0 and its description is whole sentences — the
first paragraph of what the tool says it does, not a docstring cut at its first line
break (which left "…where the time goes," as a tool's description).

Each tool runs as a user runs it, ``python tools/X.py --help``, in a process of its own
with a bounded wait (killed past it)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[2] / "tools"
#: the scripts with a command line (harness.py is what the others import)
SCRIPTS = sorted(p.name for p in TOOLS.glob("*.py") if "ArgumentParser(" in p.read_text())
HELP_TIMEOUT = 120.0  #: [s] importing PyBullet, Zenoh and Rerun on a loaded 2-core machine


def test_the_tools_with_a_command_line_are_found():
    assert {"bench_controller.py", "dashboard_screenshot.py", "fault_campaign.py"} <= set(SCRIPTS)
    assert "harness.py" not in SCRIPTS


def description(help_text: str) -> str:
    """The first paragraph of the description in argparse's help: after the usage
    block (ended by the first blank line), up to the next blank line; its lines joined."""
    blocks = help_text.split("\n\n")
    if len(blocks) < 3 or not blocks[0].startswith("usage:"):
        raise AssertionError(f"no description between the usage and the options in:\n{help_text}")
    return " ".join(line.strip() for line in blocks[1].splitlines())


def test_description_takes_the_first_paragraph():
    text = "usage: x.py [-h]\n\nOne sentence,\nover two lines.\n\nMore.\n\noptions:\n  -h, --help\n"
    assert description(text) == "One sentence, over two lines."


@pytest.mark.parametrize("script", SCRIPTS)
def test_help_exits_0_with_a_whole_sentence_as_description(script):
    proc = subprocess.Popen(
        [sys.executable, str(TOOLS / script), "--help"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=TOOLS.parent,
    )
    try:
        out, err = proc.communicate(timeout=HELP_TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, f"{script} --help: exit {proc.returncode}\n{err}"
    text = description(out)
    assert len(text) > 20, f"{script}: description {text!r}"
    # a sentence's end, a closing parenthesis, or a colon introducing what follows
    assert text[-1] in ".?!):", f"{script}: the description ends mid-sentence: {text!r}"
