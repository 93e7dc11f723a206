"""What the verbs' flags share: argparse ``type=`` validators that name the value and
the accepted range (a bad one: exit 2), and the help texts several verbs use."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from hpfc_base.schema import ENDPOINT_FORMS, Bounds, endpoint_problem

PROFILE_HELP = (
    "emulator physics: a profile name or a .yaml path (sim_bus/plant_profiles.py; default paper-fit: "
    "fitted to the paper's Table IV-B; steel-mount: the stress case, flexible joints and a 1 MN/m cell; "
    "soft: a cheap quiet plant, rigid joints and a 1 kN/m damped contact)"
)


NO_PROGRESS_HELP = (
    "no progress on stderr (default: a bar on a terminal, a line per 10 %% elsewhere; "
    "$HPFC_PROGRESS=auto|bar|lines|off)"
)


#: accepted ``--timeout`` of the client commands [s]
TIMEOUT_MAX = 3600.0


def number(name: str, lo: float, hi: float, lo_open: bool = True, hi_open: bool = False, unit: str = ""):
    """argparse type: a finite number in (lo, hi] (``lo_open``/``hi_open`` choose the
    brackets); the error names the value, what is wrong with it and the range."""
    accepted = (
        "a finite number"
        if (lo, hi) == (-math.inf, math.inf)
        else f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    )
    accepted += f" {unit}" if unit else ""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} = {text!r} is not a number; accepted: {accepted}"
            ) from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} = {text!r} is not finite; accepted: {accepted}")
        if not ((v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)):
            raise argparse.ArgumentTypeError(f"{name} = {text!r} is out of range; accepted: {accepted}")
        return v

    return parse


def bounded(name: str, b: Bounds, unit: str = ""):
    """argparse type: a number within the config field bounds ``b`` (both ends bounded)."""
    lo, hi = (b.gt if b.gt is not None else b.ge), (b.lt if b.lt is not None else b.le)
    if lo is None or hi is None:
        raise ValueError(f"{name}: bounds {b} are open-ended")  # programming error
    return number(name, lo, hi, lo_open=b.gt is not None, hi_open=b.lt is not None, unit=unit)


def positive_int(name: str, hi: int):
    """argparse type: a whole number in [1, hi]; the error names the value and the range."""
    accepted = f"a whole number in [1, {hi}]"

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} = {text!r} is not a whole number; accepted: {accepted}"
            ) from None
        if not 1 <= v <= hi:
            raise argparse.ArgumentTypeError(f"{name} = {text!r} is out of range; accepted: {accepted}")
        return v

    return parse


def finite(name: str):
    """argparse type: any finite number (the daemon checks the range it accepts)."""
    return number(name, -math.inf, math.inf, lo_open=True, hi_open=True)


def endpoint(name: str):
    """argparse type: a Zenoh endpoint (:func:`~hpfc_base.schema.endpoint_problem`)."""

    def parse(text: str) -> str:
        problem = endpoint_problem(text)
        if problem is not None:
            raise argparse.ArgumentTypeError(f"{name} = {text!r} {problem}; accepted: {ENDPOINT_FORMS}")
        return text

    return parse


def positive(name: str, hi: float, unit: str = ""):
    """argparse type: a finite number in (0, hi]."""
    return number(name, 0.0, hi, unit=unit)


def nonnegative(name: str, hi: float):
    return number(name, 0.0, hi, lo_open=False)


def three(c: argparse.ArgumentParser, names: tuple[str, ...], kind, helps: tuple[str, ...]) -> None:
    """Three positionals, each with its own name in the usage (``X|Q1 Y|Q2 PHI|Q3``), read
    back as ``args.values`` (:class:`_Parser`). One ``nargs=3`` argument would show ``V V V``,
    and a tuple metavar breaks Python 3.11's help for positionals."""
    for i, (name, help_) in enumerate(zip(names, helps, strict=True)):
        c.add_argument(f"_value{i}", type=kind, metavar=name, help=help_)


def client_args(c: argparse.ArgumentParser, timeout: float = 5.0) -> None:
    """--connect, --json and --timeout of the client commands, each checked on parsing."""
    c.add_argument(
        "--connect",
        type=endpoint("--connect"),
        default="local",
        help="the daemon's Zenoh endpoint: local (its Unix socket, the default) or e.g. tcp/127.0.0.1:7447 "
        "with --credentials (every endpoint but the Unix socket needs them)",
    )
    c.add_argument(
        "--credentials",
        type=Path,
        default=None,
        help="NAME.cred from `hpfc auth init` when the daemon has roles (default: $HPFC_CREDENTIALS)",
    )
    c.add_argument("--json", action="store_true", help="print the reply as JSON")
    c.add_argument(
        "--timeout",
        type=positive("--timeout", TIMEOUT_MAX, unit="s"),
        default=timeout,
        help=f"seconds to wait for the daemon, (0, {TIMEOUT_MAX:g}] (default {timeout:g})",
    )
