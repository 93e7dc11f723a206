"""Mutation testing of the code where a bug hurts, with mutmut 3 (see docs/mutation.md).

    .venv/bin/python tools/mutation.py                      # every module in MODULES
    .venv/bin/python tools/mutation.py --module supervisor --module control/pfc --budget 600
    .venv/bin/python tools/mutation.py --list               # the module -> test files table

Per module, mutmut runs in its own work directory ``.mutation/<module>/``: a copy of the
checkout (source packages, ``tests/``, ``config/``, ``pyproject.toml``) whose
``[tool.mutmut]`` section is rewritten so that only that module's files are mutated and only
the fast test files that exercise it run (``MODULES`` below). mutmut copies that work
directory again into ``.mutation/<module>/mutants/`` and runs the tests there, with that
directory first on ``sys.path``, so the tests import the mutated code and not the editable
install (``hpfc_base/paths.py`` finds ``config/`` one level up, which is why ``config`` is
copied too). The work directories are kept between runs: mutmut caches the verdicts and only
re-tests mutants of functions that changed.

Each module gets a wall-clock budget (``--budget`` seconds, default 600); when it runs out,
mutmut is stopped and the mutants it had not reached count as "not checked". The report per
module: killed / checked, the score, timeouts and suspicious (crashes, segfaults) counted
apart, and the surviving mutants with file:line and the mutation (a one-line diff).

Tests that need a network namespace, vcan, zenoh or start processes (tests/processes.py) are
never in the table: they are slow and the machine is shared.
"""

from __future__ import annotations

import argparse
import difflib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / ".mutation"
PACKAGES = ("hpfc_base", "hpfc_hil", "drivers", "sim_bus")
COPY = (*PACKAGES, "tests", "config")


def _t(*names: str) -> tuple[str, ...]:
    """The test files ``tests/<layer>/test_<name>.py`` of ``names`` (relative to the root)."""
    out = []
    for n in names:
        found = sorted((ROOT / "tests").glob(f"*/test_{n}.py"))
        if len(found) != 1:
            raise SystemExit(f"mutation.py: test_{n}.py: {len(found)} files in tests/*/, expected one")
        out.append(str(found[0].relative_to(ROOT)))
    return tuple(out)


#: module -> (files mutated, fast test files that exercise them). Read from the tests'
#: imports and what they assert; only in-process tests (python-can ``virtual`` bus, no
#: processes, no vcan/netns/zenoh). ``test_controllers`` (closed loops of several simulated
#: seconds) is not in the control rows: mutmut does not run the fastest test first, and a
#: mutant that met a closed loop first cost 10 s; the contract tests check one cycle of
#: each law against its equation instead.
MODULES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "control/saturation": (
        ("hpfc_hil/control/saturation.py",),
        _t("control_contracts", "supervisor"),
    ),
    "control/force_law": (
        ("hpfc_hil/control/force_law.py",),
        _t("control_contracts", "oracles"),
    ),
    "control/drac": (("hpfc_hil/control/drac.py",), _t("control_contracts", "config")),
    "control/hpfc": (("hpfc_hil/control/hpfc.py",), _t("control_contracts")),
    "control/proposed": (("hpfc_hil/control/proposed.py",), _t("control_contracts")),
    "control/base": (
        ("hpfc_hil/control/base.py", "hpfc_hil/control/types.py", "hpfc_hil/control/__init__.py"),
        _t("control_contracts", "supervisor"),
    ),
    "control/pfc": (
        ("hpfc_hil/control/pfc.py",),
        _t("control_contracts", "pfc", "oracles", "boundaries"),
    ),
    "control/idob": (("hpfc_hil/control/idob.py",), _t("control_contracts", "idob")),
    "control/inverse_kinematics": (
        ("hpfc_hil/control/inverse_kinematics.py",),
        _t("control_contracts", "ik"),
    ),
    "supervisor": (
        ("hpfc_hil/loop/supervisor.py", "hpfc_hil/loop/requests.py", "hpfc_hil/loop/faults.py"),
        _t(
            "supervisor_contracts",
            "supervisor",
            "requests",
            "fault_kinds",
            "boundaries",
            "oracles",
            "command_robustness",
        ),
    ),
    "commands": (
        ("hpfc_hil/service/commands.py",),
        _t("command_contracts", "command_robustness", "recovery"),
    ),
    "config": (
        (
            "hpfc_hil/config/__init__.py",
            "hpfc_hil/config/controller.py",
            "hpfc_base/robot.py",
            "hpfc_base/schema.py",
        ),
        _t("config_contracts", "config", "boundaries"),
    ),
    "config/service": (
        ("hpfc_hil/config/service.py",),
        _t("config_contracts", "config", "boundaries", "supervisor", "rt_loop"),
    ),
    "drivers/cia402": (("drivers/cia402.py",), _t("driver_contracts", "oracles", "bring_up", "shutdown")),
    "drivers/bring_up": (
        ("drivers/bring_up.py",),
        _t("driver_contracts", "bring_up", "oracles", "shutdown", "faults"),
    ),
    "drivers/pdo": (("drivers/pdo.py",), _t("driver_contracts", "bus_load", "oracles", "bring_up", "faults")),
    "drivers/bus_load": (("drivers/bus_load.py",), _t("driver_contracts", "bus_load", "oracles")),
    "drivers/bus_config": (
        ("drivers/bus_config.py",),
        _t("driver_contracts", "bus_load", "boundaries", "bring_up"),
    ),
    "drivers/arm_io": (
        ("drivers/arm_io.py",),
        _t("driver_contracts", "oracles", "boundaries", "bring_up", "faults", "bus_closed_loop"),
    ),
    "drivers/shutdown": (("drivers/shutdown.py",), _t("driver_contracts", "shutdown")),
    "sim_bus/ds402_device": (
        ("sim_bus/ds402_device.py",),
        _t("emulator_contracts", "oracles", "bring_up", "shutdown"),
    ),
    "sim_bus/devices": (
        ("sim_bus/devices.py",),
        _t("emulator_contracts", "oracles", "boundaries", "bring_up", "shutdown", "faults"),
    ),
    "sim_bus/faults": (
        ("sim_bus/faults.py",),
        _t("emulator_contracts", "faults", "command_robustness", "bring_up"),
    ),
}
#: In the issue's list but only exercised by process / vcan tests: not run here.
NOT_COVERED = {"drivers/bus_open.py": "only tests that start processes or need vcan0 open a real bus"}

EXIT_STATUS = {  # mutmut.stats.status_by_exit_code, folded into what the report counts
    1: "killed",
    3: "killed",
    0: "survived",
    5: "no tests",
    33: "no tests",
    34: "skipped",
    36: "timeout",
    24: "timeout",
    -24: "timeout",
    152: "timeout",
    255: "timeout",
    37: "killed",
    None: "not checked",
    2: "not checked",
}


@dataclass
class Result:
    module: str
    counts: dict[str, int] = field(default_factory=dict)
    survivors: list[tuple[str, str]] = field(default_factory=list)  # (file:line, mutation)
    seconds: float = 0.0
    stopped: bool = False
    #: ``# pragma: no mutate`` lines in the module's files (not mutated, so not counted)
    pragmas: list[str] = field(default_factory=list)
    error: str = ""

    @property
    def killed(self) -> int:
        return self.counts.get("killed", 0)

    @property
    def checked(self) -> int:
        return sum(v for k, v in self.counts.items() if k not in ("not checked", "skipped"))

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def score(self) -> str:
        return f"{100 * self.killed / self.checked:.1f}%" if self.checked else "-"


def _slug(module: str) -> str:
    return module.replace("/", "__")


def _mutmut_section(files: tuple[str, ...], tests: tuple[str, ...], base: dict) -> str:
    cfg = dict(base)
    cfg.update(
        source_paths=list(PACKAGES),
        only_mutate=list(files),
        also_copy=["config"],
        pytest_add_cli_args_test_selection=list(tests),
    )
    lines = ["[tool.mutmut]"]
    for key, value in cfg.items():
        lines.append(f"{key} = {json.dumps(value)}")  # str/list/num/bool: JSON is valid TOML here
    return "\n".join(lines) + "\n"


def _strip_section(text: str, name: str) -> str:
    """``text`` without the TOML table ``[name]`` (to the next table header)."""
    out, skipping = [], False
    for line in text.splitlines(keepends=True):
        if re.match(r"^\s*\[", line):
            skipping = line.strip() == f"[{name}]"
        if not skipping:
            out.append(line)
    return "".join(out)


def _sync_tree(src: Path, dst: Path) -> None:
    """Copy ``src`` over ``dst``: changed files only (mtime kept), files gone from src removed."""
    if src.is_file():
        if (
            not dst.exists()
            or dst.stat().st_mtime != src.stat().st_mtime
            or dst.read_bytes() != src.read_bytes()
        ):
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
        return
    seen = set()
    for path in src.rglob("*"):
        if "__pycache__" in path.parts or path.suffix == ".pyc":
            continue
        rel = path.relative_to(src)
        seen.add(rel)
        if path.is_file():
            _sync_tree(path, dst / rel)
    if dst.exists():
        for path in sorted(dst.rglob("*"), reverse=True):
            rel = path.relative_to(dst)
            if "__pycache__" in rel.parts:
                continue
            if rel not in seen:
                path.unlink() if path.is_file() else shutil.rmtree(path, ignore_errors=True)


def prepare(module: str) -> Path:
    files, tests = MODULES[module]
    work = WORK / _slug(module)
    work.mkdir(parents=True, exist_ok=True)
    for name in COPY:
        _sync_tree(ROOT / name, work / name)
    text = (ROOT / "pyproject.toml").read_text()
    base = tomllib.loads(text).get("tool", {}).get("mutmut", {})
    base = {k: v for k, v in base.items() if k not in ("only_mutate", "pytest_add_cli_args_test_selection")}
    new = _strip_section(text, "tool.mutmut").rstrip() + "\n\n" + _mutmut_section(files, tests, base)
    target = work / "pyproject.toml"
    if not target.exists() or target.read_text() != new:
        target.write_text(new)
    return work


def run_mutmut(work: Path, budget: float, jobs: int) -> tuple[bool, str]:
    """Run ``mutmut run`` in ``work`` for at most ``budget`` s. Returns (stopped, log tail)."""
    log = work / "mutmut-run.log"
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    env.pop("CI", None)
    with log.open("w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "mutmut", "run", "--max-children", str(jobs)],
            cwd=work,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
        try:
            proc.wait(timeout=budget)
            stopped = False
        except subprocess.TimeoutExpired:
            stopped = True
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    tail = log.read_text(errors="replace")[-3000:]
    return stopped, tail


def _mutant_line_and_diff(work: Path, source: str, key: str, spans: dict) -> tuple[int, str]:
    """First changed line (in the original file) and a one-line description of a mutant."""
    mutated = (work / "mutants" / source).read_text()
    original = (work / source).read_text()
    # mutmut keeps each mutant as a function ``x_<name>__mutmut_<n>`` next to ``..._orig``
    fn_key = key.rsplit(".", 1)[-1]
    orig_key = fn_key.rsplit("__mutmut_", 1)[0] + "__mutmut_orig"

    lines = mutated.splitlines()

    def body(name: str) -> list[str] | None:
        """The lines of ``def name(...)`` after its signature, up to the next line that is
        indented no deeper than the ``def``."""
        for i, line in enumerate(lines):
            if line.lstrip().startswith(f"def {name}("):
                indent = len(line) - len(line.lstrip())
                out = [line]
                for nxt in lines[i + 1 :]:
                    if nxt.strip() and len(nxt) - len(nxt.lstrip()) <= indent:
                        break
                    out.append(nxt)
                return out
        return None

    orig_body, mut_body = body(orig_key), body(fn_key)
    if orig_body is None or mut_body is None:
        return 0, "(diff unavailable)"
    removed, added = [], []
    for line in difflib.unified_diff(orig_body[1:], mut_body[1:], lineterm="", n=0):
        if line.startswith("-") and not line.startswith("---"):
            removed.append(line[1:].strip())
        elif line.startswith("+") and not line.startswith("+++"):
            added.append(line[1:].strip())
    lineno = 0
    span = spans.get(key)  # mutmut >= 3.10 records the original line of each mutant
    if span:
        lineno = int(span[0])
    if removed and not lineno:
        for i, text in enumerate(original.splitlines(), 1):
            if text.strip() == removed[0]:
                lineno = i
                break
    removed, added = [r for r in removed if r], [a for a in added if a]
    desc = " / ".join(removed) + "  ->  " + " / ".join(added) if removed or added else "(no textual change)"
    return lineno, desc


def _read_json(path: Path) -> dict:
    """A mutmut state file; retried, since a running mutmut may be rewriting it."""
    for _ in range(10):
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError:
            time.sleep(0.5)
    return json.loads(path.read_text())


def collect(module: str, work: Path) -> Result:
    files, _ = MODULES[module]
    res = Result(module)
    for source in files:
        meta = work / "mutants" / (source + ".meta")
        if not meta.exists():
            continue
        data = _read_json(meta)
        for key, code in data.get("exit_code_by_key", {}).items():
            status = EXIT_STATUS.get(code, "suspicious")
            res.counts[status] = res.counts.get(status, 0) + 1
            if status in ("survived", "no tests"):
                lineno, desc = _mutant_line_and_diff(work, source, key, data.get("source_span_by_key", {}))
                tag = "" if status == "survived" else " [no test covers it]"
                res.survivors.append((f"{source}:{lineno}", f"{desc}{tag}  ({key.rsplit('.', 1)[-1]})"))
    for source in files:
        for i, text in enumerate((ROOT / source).read_text().splitlines(), 1):
            if "# pragma: no mutate" in text:
                res.pragmas.append(f"{source}:{i}: {text.split('# pragma: no mutate', 1)[1].strip(' :')}")
    res.survivors.sort(key=lambda s: (s[0].split(":")[0], int(s[0].split(":")[1])))
    return res


def report(results: list[Result], out=sys.stdout) -> None:
    w = out.write
    w("\n| module | killed / checked | score | timeout | suspicious | survived | no tests ")
    w("| not checked | pragma | s |\n")
    w("|---|---|---|---|---|---|---|---|---|---|\n")
    for r in results:
        c = r.counts
        w(
            f"| {r.module} | {r.killed} / {r.checked} | {r.score()} | {c.get('timeout', 0)} | "
            f"{c.get('suspicious', 0)} | {c.get('survived', 0)} | {c.get('no tests', 0)} | "
            f"{c.get('not checked', 0)}{' (budget)' if r.stopped else ''} | {len(r.pragmas)} | "
            f"{r.seconds:.0f} |\n"
        )
    for r in results:
        if r.error:
            w(f"\n{r.module}: ERROR {r.error}\n")
        if r.survivors:
            w(f"\n### {r.module}: {len(r.survivors)} surviving\n")
            for where, what in r.survivors:
                w(f"- {where}: {what}\n")
        if r.pragmas:
            w(f"\n{r.module}: {len(r.pragmas)} line(s) marked `# pragma: no mutate`\n")
            for line in r.pragmas:
                w(f"- {line}\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--module", action="append", help="a key of MODULES (repeatable); default all")
    ap.add_argument("--budget", type=float, default=600.0, help="wall-clock seconds per module (default 600)")
    ap.add_argument("--jobs", type=int, default=2, help="mutants tested in parallel (default 2)")
    ap.add_argument("--list", action="store_true", help="print the module -> test files table and exit")
    ap.add_argument("--report-only", action="store_true", help="report the cached verdicts, run nothing")
    ap.add_argument("--json", type=Path, help="also write the results as JSON here")
    args = ap.parse_args(argv)

    if args.list:
        for name, (files, tests) in MODULES.items():
            print(f"{name:28s} {' '.join(files)}\n{'':28s}   <- {' '.join(tests)}")
        for path, why in NOT_COVERED.items():
            print(f"{'(not run)':28s} {path}: {why}")
        return 0
    modules = args.module or list(MODULES)
    unknown = [m for m in modules if m not in MODULES]
    if unknown:
        ap.error(f"unknown module(s) {unknown}; see --list")

    results = []
    for module in modules:
        t0 = time.monotonic()
        work = prepare(module)
        stopped, tail = (False, "") if args.report_only else run_mutmut(work, args.budget, args.jobs)
        res = collect(module, work)
        res.seconds, res.stopped = time.monotonic() - t0, stopped
        if not res.total and not args.report_only:
            res.error = "no mutants recorded; mutmut said:\n" + tail
        results.append(res)
        print(
            f"{module}: {res.killed}/{res.checked} killed ({res.score()}), {res.counts}, {res.seconds:.0f}s",
            flush=True,
        )
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=False
        ).stdout.strip()
    except OSError:
        commit = "?"
    print(f"\nmutation scores, {stamp}, commit {commit} (working tree as copied at the start)")
    report(results)
    if args.json:
        args.json.write_text(json.dumps([r.__dict__ for r in results], indent=1, default=str))
    return 1 if any(r.error for r in results) else 0


if __name__ == "__main__":
    raise SystemExit(main())
