"""Roles on the command channel: operators move the arm, observers only read.

Enforced by the daemon's Zenoh session, not by the CLI: usrpwd authentication (a
dictionary of ``user:password`` lines the daemon checks every client against) and
Zenoh's ``access_control`` with ``default_permission: deny``:

| role | may query | may receive |
|---|---|---|
| operator | ``hpfc/cmd/<any command>/<own name>`` | ``hpfc/status``, ``hpfc/telemetry`` |
| observer | ``hpfc/cmd/status/<own name>`` | ``hpfc/status``, ``hpfc/telemetry`` |

A client names itself in the key (``hpfc/cmd/force_on/alice``), and the ACL lets user
``alice`` use only keys ending in ``/alice``: so the daemon knows who sent each command
(the audit log), and nobody can send in another's name. A query the ACL denies never
reaches the daemon and gets no reply — to a client that is exactly silence (measured
with eclipse-zenoh 1.x: zero replies, at once), so the CLI says "no daemon, or not
authorised" when nothing answers. The daemon declares one queryable per user on that
user's keys: Zenoh does not route a query to a queryable declared on a wider key than
the subject's rule allows.

``hpfc auth init DIR --operator NAME… --observer NAME…`` writes, in DIR (0700):
``users.txt`` (the dictionary, 0600: the daemon's), ``roles.json``, and one
``NAME.cred`` per user (0600: give each to its user; ``hpfc --credentials FILE`` or
``$HPFC_CREDENTIALS``). ``service.yaml`` ``auth_dir: DIR`` switches it on.
"""

from __future__ import annotations

import json
import os
import re
import secrets
from dataclasses import dataclass
from pathlib import Path

CMD_PREFIX = "hpfc/cmd"
READ_KEYS = ("hpfc/status", "hpfc/telemetry")
_NAME = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")


class AccessError(ValueError):
    """An auth directory or credentials file that cannot be used; the text says why."""


@dataclass(frozen=True)
class Roles:
    operators: tuple[str, ...]
    observers: tuple[str, ...]

    def role_of(self, user: str) -> str | None:
        return "operator" if user in self.operators else "observer" if user in self.observers else None


def _check_name(name: str) -> str:
    if not _NAME.match(name):
        raise AccessError(f"user name {name!r}; accepted: a-z first, then a-z, 0-9, _ or -, at most 32")
    return name


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)


def init(directory: Path, operators: list[str], observers: list[str]) -> list[Path]:
    """Write the dictionary, the roles and one credentials file per user (new passwords)."""
    ops = [_check_name(n) for n in operators]
    obs = [_check_name(n) for n in observers]
    both = set(ops) & set(obs)
    if both:
        raise AccessError(f"{sorted(both)[0]!r} is both operator and observer; accepted: one role each")
    if not ops and not obs:
        raise AccessError("no users; accepted: at least one --operator or --observer")
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    passwords = {n: secrets.token_urlsafe(24) for n in ops + obs}
    made = [directory / "users.txt", directory / "roles.json"]
    _write_private(made[0], "".join(f"{n}:{pw}\n" for n, pw in passwords.items()))
    _write_private(made[1], json.dumps({"operators": ops, "observers": obs}, indent=1) + "\n")
    for n, pw in passwords.items():
        path = directory / f"{n}.cred"
        _write_private(path, json.dumps({"user": n, "password": pw}) + "\n")
        made.append(path)
    return made


def load_roles(directory: Path) -> Roles:
    path = directory / "roles.json"
    try:
        d = json.loads(path.read_text())
        roles = Roles(tuple(map(_check_name, d["operators"])), tuple(map(_check_name, d["observers"])))
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise AccessError(f"{path}: {e}; accepted: what `hpfc auth init` writes") from None
    if not (directory / "users.txt").is_file():
        raise AccessError(f"{directory / 'users.txt'} is missing; accepted: what `hpfc auth init` writes")
    return roles


def read_credentials(path: Path) -> tuple[str, str]:
    try:
        st = path.stat()
        d = json.loads(path.read_text())
        user, password = _check_name(d["user"]), str(d["password"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise AccessError(f"credentials {path}: {e}; accepted: a NAME.cred from `hpfc auth init`") from None
    if st.st_mode & 0o077:
        raise AccessError(
            f"credentials {path} are readable by others (mode {st.st_mode & 0o777:o}); accepted: 0600"
        )
    return user, password


def _rule(rid: str, messages: list[str], keys: list[str]) -> dict:
    return {
        "id": rid,
        "messages": messages,
        "flows": ["ingress", "egress"],
        "permission": "allow",
        "key_exprs": keys,
    }


def apply_server(cfg, directory: Path, roles: Roles) -> None:
    """usrpwd (the dictionary) and the ACL of the table above into the daemon's config."""
    cfg.insert_json5(
        "transport/auth/usrpwd",
        json.dumps({"user": "hpfc-daemon", "password": "", "dictionary_file": str(directory / "users.txt")}),
    )
    rules, policies = [], []
    read = ["put", "declare_subscriber"]
    ask = ["query", "reply", "declare_queryable"]
    rules.append(_rule("read", read, list(READ_KEYS)))
    subjects = []
    for user in (*roles.operators, *roles.observers):
        keys = [f"{CMD_PREFIX}/*/{user}"] if user in roles.operators else [f"{CMD_PREFIX}/status/{user}"]
        rules.append(_rule(f"cmd-{user}", ask, keys))
        subjects.append({"id": f"user-{user}", "usernames": [user]})
        policies.append({"rules": ["read", f"cmd-{user}"], "subjects": [f"user-{user}"]})
    cfg.insert_json5(
        "access_control",
        json.dumps(
            {
                "enabled": True,
                "default_permission": "deny",
                "rules": rules,
                "subjects": subjects,
                "policies": policies,
            }
        ),
    )


def apply_client(cfg, user: str, password: str) -> None:
    cfg.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))


def queryable_keys(roles: Roles | None) -> list[str]:
    """What the daemon declares: one key per user with roles; ``hpfc/cmd/*`` without."""
    if roles is None:
        return [f"{CMD_PREFIX}/*"]
    return [f"{CMD_PREFIX}/*/{u}" for u in roles.operators] + [
        f"{CMD_PREFIX}/status/{u}" for u in roles.observers
    ]


def command_key(name: str, user: str | None) -> str:
    return f"{CMD_PREFIX}/{name}" + (f"/{user}" if user else "")


def parse_key(key: str) -> tuple[str, str | None]:
    """``hpfc/cmd/NAME[/USER]`` → (NAME, USER or None)."""
    parts = key.split("/")
    return parts[2] if len(parts) > 2 else "", parts[3] if len(parts) > 3 else None
