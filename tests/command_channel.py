"""The command channel a test gives a daemon (hpfc_hil/service/endpoints.py): its Unix
socket in a runtime directory of the test's own, or loopback TCP with the credentials
``hpfc auth init`` writes — the two kinds of endpoint the daemon accepts on a machine
with other users.

* :func:`socket_endpoint` / :func:`runtime_env`: ``unixsock-stream/<tmp>/rt/zenoh.sock``,
  for ``--listen`` / ``--connect``, or ``HPFC_RUNTIME_DIR=<tmp>/rt`` for the default
  ``local``; each test its own directory, so tests (and engineers) never share a socket;
* :func:`auth_init`: ``hpfc auth init`` in ``<tmp>/auth`` (the real CLI), a service.yaml
  with ``auth_dir`` pointing there and the shipped zenoh.json5 beside it;
* :func:`session`: a raw Zenoh client session, with a user's credentials or none.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import yaml
import zenoh

from hpfc_base.paths import default_config_dir
from hpfc_hil.service import access
from hpfc_hil.service.endpoints import SOCKET_NAME, UNIX_PREFIX
from hpfc_hil.service.zenoh_io import session_config


def runtime_dir(tmp_path: Path) -> Path:
    """The daemon's runtime directory in ``tmp_path`` (the daemon makes it, 0700)."""
    return tmp_path / "rt"


def socket_endpoint(tmp_path: Path) -> str:
    """The endpoint of the daemon's socket in :func:`runtime_dir`."""
    return f"{UNIX_PREFIX}{runtime_dir(tmp_path) / SOCKET_NAME}"


def runtime_dir_env(runtime: Path) -> dict[str, str]:
    """This process's environment with ``HPFC_RUNTIME_DIR`` at ``runtime``."""
    return {**os.environ, "HPFC_RUNTIME_DIR": str(runtime)}


def runtime_env(tmp_path: Path, env: dict[str, str] | None = None) -> dict[str, str]:
    """``env`` (default: this process's) with ``HPFC_RUNTIME_DIR`` at :func:`runtime_dir`."""
    return {**(os.environ if env is None else env), "HPFC_RUNTIME_DIR": str(runtime_dir(tmp_path))}


@dataclass(frozen=True)
class Auth:
    """What :func:`auth_init` made."""

    directory: Path  #: the auth directory (users.txt, roles.json, NAME.cred)
    service_file: Path  #: service.yaml with ``auth_dir`` set, zenoh.json5 beside it

    def cred(self, user: str) -> Path:
        return self.directory / f"{user}.cred"


def service_file(tmp_path: Path, **values) -> Path:
    """The shipped service.yaml with top-level ``values`` replaced, written to
    ``tmp_path/service.yaml``, the shipped zenoh.json5 beside it (unless ``zenoh_config``
    is among the values)."""
    d = yaml.safe_load((default_config_dir() / "service.yaml").read_text())
    d.update(values)
    path = tmp_path / "service.yaml"
    path.write_text(yaml.safe_dump(d))
    if "zenoh_config" not in values:
        (tmp_path / "zenoh.json5").write_text((default_config_dir() / "zenoh.json5").read_text())
    return path


def auth_init(
    tmp_path: Path, operators: tuple[str, ...] = ("alice",), observers: tuple[str, ...] = (), **values
) -> Auth:
    """``hpfc auth init tmp_path/auth`` for these users, and a service file using it
    (:func:`service_file` with ``auth_dir`` and ``values``)."""
    directory = tmp_path / "auth"
    argv = [sys.executable, "-m", "hpfc_hil.cli", "auth", "init", str(directory)]
    argv += ["--operator", *operators] if operators else []
    argv += ["--observer", *observers] if observers else []
    r = subprocess.run(argv, capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 0, r.stderr
    return Auth(directory, service_file(tmp_path, auth_dir=str(directory), **values))


def session(endpoint: str, credentials: Path | None = None) -> tuple[zenoh.Session, str | None]:
    """A Zenoh client session to ``endpoint`` with the user of ``credentials`` (or none),
    and that user's name."""
    cfg = session_config(connect=[endpoint])
    user = None
    if credentials is not None:
        user, password = access.read_credentials(credentials)
        access.apply_client(cfg, user, password)
    return zenoh.open(cfg), user
