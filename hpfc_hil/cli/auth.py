"""``hpfc auth init``: the roles of the command channel (users, roles, credentials)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hpfc_hil.errors import (
    EXIT_CONFIG,
    EXIT_OK,
    EXIT_USAGE,
)


def add_parser(sub) -> None:
    """The ``auth`` verb on ``sub``."""
    au = sub.add_parser(
        "auth",
        help="roles on the command channel: `auth init DIR --operator NAME --observer NAME`",
        description="Write DIR (0700): users.txt (the daemon's dictionary), roles.json and one NAME.cred "
        "(0600) per user, with new random passwords. Point service.yaml's auth_dir at DIR; give "
        "each NAME.cred to its user (--credentials FILE or $HPFC_CREDENTIALS).",
    )
    au.add_argument("action", choices=("init",), help="init: make the directory")
    au.add_argument("dir", type=Path, help="the directory to write")
    au.add_argument("--operator", nargs="*", default=[], help="users who may command the arm")
    au.add_argument("--observer", nargs="*", default=[], help="users who may only read status and telemetry")
    au.add_argument(
        "--lab",
        action="store_true",
        help="the lab profile: a private CA, the daemon's certificate and one client certificate per user "
        "(mTLS; identities are certificate names)",
    )
    au.add_argument(
        "--host", nargs="*", default=[], help="--lab: names or addresses the daemon is reached at"
    )


def run(args: argparse.Namespace, robot, cfg) -> int:
    from hpfc_hil.service import access  # noqa: PLC0415

    try:
        made = access.init(args.dir, args.operator, args.observer, lab=args.lab, hosts=tuple(args.host))
    except access.AccessError as e:
        print(f"hpfc auth: {e}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:
        print(f"hpfc auth: cannot write {args.dir}: {e.strerror or e}", file=sys.stderr)
        return EXIT_CONFIG
    for path in made:
        print(path)
    print(f"set auth_dir: {args.dir.resolve()} in service.yaml; give each NAME.cred to its user")
    return EXIT_OK
