"""Roles on the command channel: operators move the arm, observers only read.

Enforced by the daemon's Zenoh session, not by the CLI: usrpwd authentication (a
dictionary of ``user:password`` lines the daemon checks every client against) and
Zenoh's ``access_control`` with ``default_permission: deny``:

| role | may query | may receive |
|---|---|---|
| operator | ``hpfc/cmd/<any command>/<own name>`` | ``hpfc/status``, ``hpfc/telemetry``, ``hpfc/audit`` |
| observer | ``hpfc/cmd/status/<own name>`` | ``hpfc/status``, ``hpfc/telemetry``, ``hpfc/audit`` |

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
``$HPFC_CREDENTIALS``). ``service.yaml`` ``auth_dir: DIR`` switches it on; every
endpoint but the daemon's Unix socket needs it
(:func:`hpfc_hil.service.endpoints.exposure_problem`).
"""

from __future__ import annotations

import json
import os
import re
import secrets
from dataclasses import dataclass
from pathlib import Path

CMD_PREFIX = "hpfc/cmd"
READ_KEYS = ("hpfc/status", "hpfc/telemetry", "hpfc/audit")
_NAME = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")


class AccessError(ValueError):
    """An auth directory or credentials file that cannot be used; the text says why."""


DAEMON_CN = "hpfc-daemon"  #: the daemon certificate's common name (lab profile)


@dataclass(frozen=True)
class Roles:
    operators: tuple[str, ...]
    observers: tuple[str, ...]
    lab: bool = False  #: mTLS: identities are certificate common names, not usrpwd users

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


def init(
    directory: Path,
    operators: list[str],
    observers: list[str],
    lab: bool = False,
    hosts: tuple[str, ...] = (),
) -> list[Path]:
    """Write the dictionary, the roles and one credentials file per user (new passwords).
    ``lab``: also a private CA, the daemon's certificate (names localhost, 127.0.0.1 and
    ``hosts``) and one client certificate per user (common name = the user's name), and
    the credentials name the certificate instead of a password."""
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
    _write_private(made[1], json.dumps({"operators": ops, "observers": obs, "lab": lab}, indent=1) + "\n")
    if lab:
        from hpfc_hil.service.lab_certs import issue, make_ca  # noqa: PLC0415 - the lab profile only

        made += make_ca(directory)
        made += issue(directory, DAEMON_CN, server=True, hosts=hosts)
    for n, pw in passwords.items():
        path = directory / f"{n}.cred"
        cred: dict = {"user": n, "password": pw}
        if lab:
            cert, key = issue(directory, n, server=False)
            made += [cert, key]
            cred = {
                "user": n,
                "ca": str((directory / "ca.pem").resolve()),
                "cert": str(cert.resolve()),
                "key": str(key.resolve()),
            }
        _write_private(path, json.dumps(cred) + "\n")
        made.append(path)
    return made


def load_roles(directory: Path) -> Roles:
    path = directory / "roles.json"
    try:
        d = json.loads(path.read_text())
        roles = Roles(
            tuple(map(_check_name, d["operators"])),
            tuple(map(_check_name, d["observers"])),
            bool(d.get("lab")),
        )
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise AccessError(f"{path}: {e}; accepted: what `hpfc auth init` writes") from None
    if not (directory / "users.txt").is_file():
        raise AccessError(f"{directory / 'users.txt'} is missing; accepted: what `hpfc auth init` writes")
    return roles


def read_credentials(path: Path) -> tuple[str, str | dict]:
    """(user, password) — or (user, {"ca", "cert", "key"}) for the lab profile."""
    try:
        st = path.stat()
        d = json.loads(path.read_text())
        user = _check_name(d["user"])
        password = {k: str(d[k]) for k in ("ca", "cert", "key")} if "cert" in d else str(d["password"])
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
    """usrpwd (the dictionary) — or, for the lab profile, mTLS with the daemon's
    certificate — and the ACL of the table above (``default_permission: deny``) into the
    daemon's config: what :func:`hpfc_hil.service.endpoints.exposure_problem` accepts for
    loopback endpoints (usrpwd: any protocol; mTLS: tls/ and quic/) and, with mTLS, off
    loopback."""
    if roles.lab:
        tls = {
            "root_ca_certificate": str(directory / "ca.pem"),
            "listen_certificate": str(directory / f"{DAEMON_CN}.pem"),
            "listen_private_key": str(directory / f"{DAEMON_CN}.key"),
            "enable_mtls": True,
        }
        cfg.insert_json5("transport/link/tls", json.dumps(tls))
    else:
        usrpwd = {
            "user": DAEMON_CN,
            "password": secrets.token_urlsafe(24),
            "dictionary_file": str(directory / "users.txt"),
        }
        cfg.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    rules, policies = [], []
    read = ["put", "declare_subscriber"]
    ask = ["query", "reply", "declare_queryable"]
    rules.append(_rule("read", read, list(READ_KEYS)))
    subjects = []
    for user in (*roles.operators, *roles.observers):
        keys = [f"{CMD_PREFIX}/*/{user}"] if user in roles.operators else [f"{CMD_PREFIX}/status/{user}"]
        rules.append(_rule(f"cmd-{user}", ask, keys))
        subjects.append({"id": f"user-{user}", ("cert_common_names" if roles.lab else "usernames"): [user]})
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


def apply_client(cfg, user: str, password: str | dict) -> None:
    """usrpwd, or (lab) mTLS with the user's certificate, verifying the daemon's against
    the lab CA: a daemon with a certificate from another CA gets no connection."""
    if isinstance(password, dict):
        tls = {
            "root_ca_certificate": password["ca"],
            "connect_certificate": password["cert"],
            "connect_private_key": password["key"],
            "enable_mtls": True,
            "verify_name_on_connect": True,
        }
        cfg.insert_json5("transport/link/tls", json.dumps(tls))
    else:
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
