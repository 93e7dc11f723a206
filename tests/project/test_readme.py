"""The README's and docs/'s commands, checked so that neither can drift from the code.

* Every command in a ```sh block of README.md or docs/*.md is checked: an ``hpfc``
  command (bare, ``.venv/bin/hpfc`` or inside ``tools/netns_session.sh -- …``) parses
  with the real argument parser; a
  ``tools/X.py`` or ``tools/X.sh`` exists and every ``--flag`` the README gives it is in its
  ``--help``; a ``make`` target exists in the Makefile.
* The quick start (the first ```sh block under "## Quick start") runs verbatim, line by
  line in one shell, from the checkout — except ``make test``, which is the suite this
  test belongs to (``.ci/run`` runs it).

Commands that need hardware this machine does not have (a real ``can0``, root for
``ip link``) are parsed, not run; the test says which.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from hpfc_hil.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
#: the pages whose ```sh blocks are checked: the README and every page of docs/
PAGES = (README, *sorted((ROOT / "docs").glob("*.md")))

#: commands the quick start holds that this test does not run, and why
NOT_RUN_IN_QUICK_START = {"make test": "the suite this test is part of (.ci/run runs it)"}


def _sh_blocks(text: str) -> list[tuple[int, list[str]]]:
    """(line number, lines) of every ```sh block."""
    out, block, start = [], None, 0
    for n, line in enumerate(text.splitlines(), 1):
        if block is None and re.fullmatch(r"\s*```(sh|bash)\s*", line):
            block, start = [], n + 1
        elif block is not None and line.strip().startswith("```"):
            out.append((start, block))
            block = None
        elif block is not None:
            block.append(line)
    return out


def _commands(lines: list[str]) -> list[str]:
    """The block's commands: comments dropped (a ``#`` that starts a word), continuations
    joined."""
    cmds, cur = [], ""
    for raw in lines:
        line = re.sub(r"(^|\s)#.*$", "", raw).rstrip()
        if not line.strip():
            continue
        if line.endswith("\\"):
            cur += line[:-1] + " "
            continue
        cmds.append((cur + line).strip())
        cur = ""
    return cmds


def _all_commands() -> list[str]:
    return [c for page in PAGES for _, lines in _sh_blocks(page.read_text()) for c in _commands(lines)]


def test_the_readme_is_one_a_newcomer_reads_in_ten_minutes():
    """At most 250 lines; the rest lives in docs/, and every docs/ page it links exists."""
    text = README.read_text()
    assert text.count("\n") <= 250, f"README: {text.count(chr(10))} lines; accepted: at most 250"
    for link in re.findall(r"\]\((docs/[\w./-]+)\)", text):
        assert (ROOT / link).exists(), f"README links {link}, which does not exist"


def _quick_start() -> list[str]:
    text = README.read_text()
    head = text.index("\n## Quick start")
    start = text[:head].count("\n") + 2
    blocks = [b for b in _sh_blocks(text) if b[0] > start]
    assert blocks, "README: no ```sh block under ## Quick start"
    return _commands(blocks[0][1])


def _hpfc_argv(cmd: str) -> list[str] | None:
    """The argv of an ``hpfc`` command in ``cmd`` (after env assignments, sudo, a netns
    session's ``--``), else None."""
    words = shlex.split(cmd)
    if "--" in words and words[0].endswith("netns_session.sh"):
        words = words[words.index("--") + 1 :]
    while words and (re.fullmatch(r"[A-Z_]+=\S*", words[0]) or words[0] == "sudo"):
        words = words[1:]
    if words and words[0] in ("hpfc", ".venv/bin/hpfc"):
        return words[1:]
    return None


def test_the_readme_has_a_quick_start_near_the_top():
    text = README.read_text()
    assert "\n## Quick start" in text
    assert text.index("\n## Quick start") < text.index("\n## Architecture")
    qs = _quick_start()
    assert qs[0] == "make demo" and "make test" in qs
    assert any(c.startswith("tools/netns_session.sh") for c in qs)


@pytest.mark.parametrize("cmd", [c for c in _all_commands() if _hpfc_argv(c) is not None])
def test_every_hpfc_command_in_the_readme_parses(cmd, capsys):
    argv = _hpfc_argv(cmd)
    try:
        build_parser().parse_args(argv)
    except SystemExit as e:
        pytest.fail(
            f"README or docs/: `{cmd}` does not parse (exit {e.code}): {capsys.readouterr().err.strip()}"
        )


def _tool_commands() -> list[tuple[str, str]]:
    out = []
    for cmd in _all_commands():
        m = re.search(r"(?:^|\s)(tools/[\w.-]+\.(?:py|sh))(\s|$)", cmd)
        if m:
            out.append((cmd, m.group(1)))
    return out


@pytest.mark.parametrize(("cmd", "tool"), _tool_commands())
def test_every_tool_in_the_readme_takes_the_flags_it_shows(cmd, tool):
    path = ROOT / tool
    assert path.is_file(), f"README or docs/: `{cmd}`: {tool} does not exist"
    runner = [sys.executable, str(path)] if tool.endswith(".py") else ["sh", str(path)]
    done = subprocess.run(
        [*runner, "--help"], check=False, capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert done.returncode == 0, f"{tool} --help: exit {done.returncode}: {done.stderr[-500:]}"
    words = shlex.split(cmd)
    own = words[words.index(tool) + 1 :] if tool in words else []
    if "--" in own:
        own = own[: own.index("--")]
    for flag in (w.split("=")[0] for w in own if w.startswith("--")):
        shown = re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", done.stdout)
        assert shown, f"README or docs/: `{cmd}`: {tool} has no {flag} in its --help"


def test_every_make_target_in_the_readme_exists():
    targets = set(re.findall(r"^([\w-]+):", (ROOT / "Makefile").read_text(), flags=re.M))
    used = {m.group(1) for c in _all_commands() for m in [re.match(r"make (\w[\w-]*)", c)] if m}
    assert used, "README: no make target"
    assert used <= targets, f"README: make targets not in the Makefile: {sorted(used - targets)}"


def _can_make_a_namespace() -> str:
    probe = ["unshare", "-n", "true"] if os.geteuid() == 0 else ["unshare", "-rn", "true"]
    try:
        ok = subprocess.run(probe, check=False, capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        ok = False
    return "" if ok else f"`{' '.join(probe)}` is not allowed here"


def test_the_quick_start_runs_verbatim(tmp_path, procs):
    """Each quick-start line in one shell from the checkout, in order; every line must exit 0.
    The session's tour starts `hpfc sim` and `hpfc daemon` in a namespace of their own and
    stops them; the shell runs in a process group of its own, killed at the end whatever
    happened (the ``procs`` fixture)."""
    why = _can_make_a_namespace()
    if why:
        pytest.skip(f"the quick start's private network namespace cannot be made: {why}")
    lines = [c for c in _quick_start() if c not in NOT_RUN_IN_QUICK_START]
    script = "set -e\n" + "\n".join(f"echo '+ {c}'\n{c}" for c in lines) + "\n"
    env = {k: v for k, v in os.environ.items() if not k.startswith("HPFC_")}
    env["HPFC_RUNTIME_DIR"] = str(tmp_path / "run")
    p = procs.spawn(["sh", "-c", script], cwd=ROOT, env=env)
    rc = p.wait(600)
    out = p.stdout_text
    assert rc == 0, f"the quick start failed (exit {rc}):\n{out[-3000:]}\n{p.stderr_text[-3000:]}"
    for c in lines:
        assert f"+ {c}" in out
    assert "the tour is done" in out
    assert "node  device type" in out and "CiA 402 drive" in out  # the scan's table
