"""Where the config files are."""

from __future__ import annotations

import os
import sys
from pathlib import Path

#: ``config/`` at the top of the source checkout (an editable install reads it there)
_REPO_CONFIG = Path(__file__).resolve().parents[1] / "config"
#: where a wheel install puts the embedded default (pyproject.toml's data-files)
INSTALLED_CONFIG = Path(sys.prefix) / "share" / "hpfc-hil" / "config"


def default_config_dir() -> Path:
    """``$HPFC_CONFIG_DIR`` if set, else the checkout's ``config/``, else the installed
    copy of it (a ``pip install .`` that is not editable)."""
    env = os.environ.get("HPFC_CONFIG_DIR")
    if env:
        return Path(env)
    if _REPO_CONFIG.is_dir() or not INSTALLED_CONFIG.is_dir():
        return _REPO_CONFIG
    return INSTALLED_CONFIG
