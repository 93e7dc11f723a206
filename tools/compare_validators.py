"""Compare the hand-written config validator (hpfc_base.schema.build) with pydantic v2 on
the same bad inputs: does each message name the key path, the value and the accepted
range? And what do importing and validating cost?

    .venv/bin/python tools/compare_validators.py            # the table (Markdown)
    .venv/bin/python tools/compare_validators.py --repeat 200

The pydantic models below are written by hand as a careful user would write them to
replace ``BusConfig`` and ``RobotConfig`` (extra keys forbidden, strict numbers so that a
bool or a string is not a number, no NaN/inf, fixed list lengths, Literal choices, the
joint-limit relation as a model validator; lists, not tuples: see vec()). The bad inputs are the shipped
``config/bus.yaml`` and ``config/robot.yaml`` with one change each.

"Names the range" means every end of the accepted range (each bound, each choice, each
accepted key, the length) appears in the message, in any spelling (1e+06 or 1000000).
Times: the median of a few fresh interpreters for imports (PyYAML, canopen first in both),
and of ``--repeat`` calls per input for validation; the machine is shared, so they are
orders of magnitude, not benchmarks.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import math
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DELETE = object()


def define_models() -> dict[str, type]:
    """The pydantic v2 equivalents of BusConfig and RobotConfig (imports pydantic)."""
    from typing import Annotated, Literal  # noqa: PLC0415

    from pydantic import BaseModel, ConfigDict, Field, Strict, model_validator  # noqa: PLC0415

    class Model(BaseModel):
        model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    def i(**kw: Any) -> Any:
        return Annotated[int, Strict(), Field(**kw)]

    def f(**kw: Any) -> Any:
        return Annotated[float, Strict(), Field(**kw)]

    def vec(n: int, **kw: Any) -> Any:
        # list, not tuple[X, ...]: with a length constraint, pydantic 2.14 adds to a bad
        # element of a tuple a second, wrong error ("should have at least 3 items ... not 2")
        return Annotated[list[f(**kw)], Field(min_length=n, max_length=n)]

    import dataclasses  # noqa: PLC0415

    from drivers.bus_config import DriveConfig  # noqa: PLC0415

    has_eds = "eds" in {x.name for x in dataclasses.fields(DriveConfig)}  # the EDS path, if bus.yaml has it

    class Drive(Model):
        node_id: i(ge=1, le=127)
        if has_eds:
            eds: Annotated[str, Strict()]
        encoder_counts_per_motor_rev: i(ge=1, le=2**24)
        gear_ratio: f(gt=0.0, le=10_000.0)
        motor_rated_torque_mnm: i(ge=1, le=10_000_000)
        max_torque_permille: i(ge=1, le=32767)

    class LoadCell(Model):
        node_id: i(ge=1, le=127)
        if has_eds:
            eds: Annotated[str, Strict()]
        newton_per_count: f(gt=0.0, le=1.0)
        rated_force: f(gt=0.0, le=1e5) = 50.0

    class Bus(Model):
        interface: Literal["virtual", "socketcan", "udp_multicast"]
        channel: Annotated[str, Strict()]
        bitrate: i(ge=10_000, le=1_000_000)
        master_node_id: i(ge=1, le=127)
        sync_cob_id: i(ge=1, le=0x7FF)
        heartbeat_period_ms: i(ge=1, le=65535)
        heartbeat_misses: i(ge=1, le=100)
        rpdo_timeout_cycles: i(ge=1, le=10_000)
        rpdo_layout: Literal["shared", "per_drive"]
        shared_rpdo_cob_id: i(ge=1, le=0x7FF)
        drives: Annotated[list[Drive], Field(min_length=3, max_length=3)]
        load_cell: LoadCell

    class Links(Model):
        lengths: vec(3, gt=0.0, le=5.0)
        masses: vec(3, gt=0.0, le=100.0)
        motor_masses: vec(2, ge=0.0, le=100.0)

    class JointLimits(Model):
        lower: vec(3, ge=-6.3, le=6.3)
        upper: vec(3, ge=-6.3, le=6.3)

        @model_validator(mode="after")
        def _ordered(self) -> JointLimits:
            for k, (lo, hi) in enumerate(zip(self.lower, self.upper, strict=True)):
                if not lo < hi:
                    raise ValueError(f"upper[{k}] = {hi} is not above lower[{k}] = {lo}")
            return self

    class Workspace(Model):
        x: vec(2, ge=-10.0, le=10.0)
        y: vec(2, ge=-10.0, le=10.0)
        phi: vec(2, ge=-6.3, le=6.3)

    class Robot(Model):
        sample_time: f(gt=0.0, le=0.1)
        links: Links
        nominal_inertia: vec(3, gt=0.0, le=1e3)
        torque_limits: vec(3, gt=0.0, le=1e4)
        joint_limits: JointLimits
        workspace_limits: Workspace

    return {"bus": Bus, "robot": Robot}


@dataclass(frozen=True)
class Case:
    """One bad input: the shipped file with ``path`` set to ``value`` (or deleted)."""

    file: str
    path: tuple[str | int, ...]
    value: Any
    what: str
    #: the ends of the accepted range; each a tuple of acceptable spellings
    accepted: tuple[tuple[str, ...], ...]


CASES = [
    Case("bus", ("bitrate",), 9_999, "out of range", (("10000",), ("1000000", "1e+06"))),
    Case("bus", ("interface",), "pcan", "wrong choice", (("virtual",), ("socketcan",), ("udp_multicast",))),
    Case("bus", ("drives", 1, "node_id"), 0, "out of range in a list", (("1",), ("127",))),
    Case("bus", ("sync_cob_id",), True, "bool for an int", (("1",), ("2047",))),
    Case("bus", ("heartbeat_misses",), 2.5, "not an integer", (("integer",), ("1",), ("100",))),
    Case(
        "bus",
        ("load_cell", "gain"),
        1.0,
        "unknown key",
        (("node_id",), ("newton_per_count",), ("rated_force",)),
    ),
    Case("bus", ("drives", 0, "gear_ratio"), DELETE, "missing key", (("0",), ("10000", "1e+04"))),
    Case("bus", ("drives",), [], "wrong length", (("3",),)),
    Case("robot", ("links", "lengths"), [0.2, 0.2], "wrong vector length", (("3",),)),
    Case("robot", ("links", "masses", 1), 100.5, "element out of range", (("0",), ("100",))),
    Case("robot", ("sample_time",), math.nan, "not finite (.nan)", (("finite",), ("0",), ("0.1",))),
    Case("robot", ("torque_limits", 0), "big", "wrong type", (("number",), ("0",), ("10000", "1e+04"))),
    Case("robot", ("joint_limits", "upper", 2), -3.0, "relation: upper <= lower", (("lower",),)),
]


def _changed(data: Any, case: Case) -> Any:
    out = copy.deepcopy(data)
    node = out
    for k in case.path[:-1]:
        node = node[k]
    if case.value is DELETE:
        del node[case.path[-1]]
    else:
        node[case.path[-1]] = case.value
    return out


def _bracket_path(parts: tuple[str | int, ...]) -> str:
    out = ""
    for k in parts:
        out = f"{out}[{k}]" if isinstance(k, int) else (f"{out}.{k}" if out else str(k))
    return out


def _names(
    msg: str, case: Case, relation_key: tuple[str | int, ...] | None = None
) -> tuple[bool, bool | None, bool]:
    """(names the key path, the value (None: there is none), every end of the range)."""
    parts = relation_key or case.path
    path_ok = _bracket_path(parts) in msg or ".".join(map(str, parts)) in msg
    value_ok = None if case.value is DELETE else (repr(case.value) in msg or str(case.value) in msg)
    range_ok = all(any(s in msg for s in alts) for alts in case.accepted)
    return path_ok, value_ok, range_ok


def _one_line(e: Exception) -> str:
    """pydantic's message on one line, without its 'For further information' URL lines."""
    lines = [ln.strip() for ln in str(e).splitlines() if not ln.strip().startswith("For further information")]
    return " / ".join(lines)


def _median_time(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        with contextlib.suppress(Exception):  # bad inputs raise; only the time counts
            fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


_IMPORT_SNIPPETS = {
    "hand": "import drivers.bus_config, hpfc_base.robot",
    "pydantic": "import drivers.bus_config, tools.compare_validators as c; c.define_models()",
}


def _import_time(which: str, runs: int = 3) -> float:
    """Median seconds, in a fresh interpreter, to import the validator and define the two
    configs' classes (PyYAML and canopen, which drivers.bus_config needs, imported
    beforehand in both; the pydantic side imports drivers.bus_config too, for one check)."""
    code = (
        f"import sys, time; sys.path.insert(0, {str(ROOT)!r}); import yaml, canopen; "
        "t0 = time.perf_counter(); "
        f"{_IMPORT_SNIPPETS[which]}; print(time.perf_counter() - t0)"
    )
    out = []
    for _ in range(runs):
        r = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
        )
        out.append(float(r.stdout.strip().splitlines()[-1]))
    return statistics.median(out)


def _yn(v: bool | None) -> str:
    return "-" if v is None else ("yes" if v else "**no**")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--repeat", type=int, default=100, help="validations per input for the times (default 100)"
    )
    args = p.parse_args(argv)

    from pydantic import ValidationError  # noqa: PLC0415

    from drivers.bus_config import BusConfig  # noqa: PLC0415
    from hpfc_base.robot import RobotConfig  # noqa: PLC0415
    from hpfc_base.schema import ConfigError, build, parse_yaml  # noqa: PLC0415

    models = define_models()
    classes = {"bus": BusConfig, "robot": RobotConfig}
    shipped = {k: parse_yaml((ROOT / "config" / f"{k}.yaml").read_text(encoding="utf-8")) for k in classes}
    for k, cls in classes.items():  # both take the shipped files
        build(cls, shipped[k])
        models[k].model_validate(shipped[k])

    print(
        "| # | bad input | hand-written (ConfigError) | P | V | R "
        "| pydantic 2 (ValidationError) | P | V | R |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    score = {"hand": [0, 0, 0], "pydantic": [0, 0, 0]}
    hand_t, pyd_t = [], []
    for n, case in enumerate(CASES, 1):
        data = _changed(shipped[case.file], case)
        try:
            build(classes[case.file], data)
            hand = "(accepted)"
        except ConfigError as e:
            hand = str(e)
        try:
            models[case.file].model_validate(data)
            pyd = "(accepted)"
        except ValidationError as e:
            pyd = _one_line(e)
        # a relation is checked by the parent object: both name the key inside it
        rel = case.path if case.what.startswith("relation") else None
        h, py = _names(hand, case, rel), _names(pyd, case, rel)
        for who, got in (("hand", h), ("pydantic", py)):
            for j, ok in enumerate(got):
                score[who][j] += bool(ok)
        shown = "(deleted)" if case.value is DELETE else repr(case.value)
        label = f"{case.file}.yaml `{_bracket_path(case.path)}` = {shown}: {case.what}"
        print(
            f"| {n} | {label} | `{hand}` | {' | '.join(map(_yn, h))} | `{pyd}` | {' | '.join(map(_yn, py))} |"
        )
        hand_t.append(_median_time(lambda d=data, c=classes[case.file]: build(c, d), args.repeat))
        pyd_t.append(_median_time(lambda d=data, m=models[case.file]: m.model_validate(d), args.repeat))

    n = len(CASES)
    n_values = sum(c.value is not DELETE for c in CASES)
    print()
    print(f"| names (of {n} inputs) | key path | value (of {n_values}) | whole accepted range |")
    print("|---|---|---|---|")
    for who in ("hand", "pydantic"):
        print(f"| {who} | {score[who][0]} | {score[who][1]} | {score[who][2]} |")
    ok_t = {
        "hand": [_median_time(lambda k=k: build(classes[k], shipped[k]), args.repeat) for k in classes],
        "pydantic": [
            _median_time(lambda k=k: models[k].model_validate(shipped[k]), args.repeat) for k in classes
        ],
    }
    print()
    print("| cost | hand-written | pydantic 2 |")
    print("|---|---|---|")
    print(
        f"| import + define BusConfig, RobotConfig (fresh interpreter) | {_import_time('hand') * 1e3:.0f} ms "
        f"| {_import_time('pydantic') * 1e3:.0f} ms |"
    )
    print(
        "| validate the shipped bus.yaml / robot.yaml "
        f"| {ok_t['hand'][0] * 1e6:.0f} / {ok_t['hand'][1] * 1e6:.0f} µs "
        f"| {ok_t['pydantic'][0] * 1e6:.0f} / {ok_t['pydantic'][1] * 1e6:.0f} µs |"
    )
    print(
        f"| refuse a bad input (median of the {n}) | {statistics.median(hand_t) * 1e6:.0f} µs "
        f"| {statistics.median(pyd_t) * 1e6:.0f} µs |"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
