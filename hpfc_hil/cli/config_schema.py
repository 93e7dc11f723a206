"""``hpfc config schema``: a JSON Schema per config file."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> None:
    """The ``config`` verb on ``sub``."""
    cf = sub.add_parser(
        "config",
        help="config files: `config schema [--out DIR]` writes a JSON Schema for each",
        description="Write NAME.schema.json for each config file (robot, controller, bus, service and the "
        "scenario files), generated from the same definitions the loader checks with; YAML language "
        "servers complete and check a config file whose first line names its schema.",
    )
    cf_sub = cf.add_subparsers(
        dest="config_command", required=True, metavar="ACTION", help="schema: the JSON Schemas"
    )
    cs = cf_sub.add_parser(
        "schema",
        help="write the schemas (default: schema/ in the config dir)",
        description="Write the JSON Schemas (default: schema/ in the config dir) and print their paths.",
    )
    cs.add_argument(
        "--out",
        type=Path,
        default=None,
        help="directory to write the schemas to (default: CONFIG_DIR/schema)",
    )


def run(args: argparse.Namespace) -> int:
    """``hpfc config schema`` (runs before robot.yaml is loaded: a broken one must not block it)."""
    from hpfc_hil.config.schemas import run_config_schema  # noqa: PLC0415

    return run_config_schema(args.out or (args.config_dir / "schema" if args.config_dir else None))
