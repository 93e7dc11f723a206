"""Where the config files are."""

from __future__ import annotations

import os
from pathlib import Path

#: ``config/`` at the top of the source checkout (the project installs editable).
_REPO_CONFIG = Path(__file__).resolve().parents[1] / "config"


def default_config_dir() -> Path:
    """``$HPFC_CONFIG_DIR`` if set, else the checkout's ``config/``."""
    env = os.environ.get("HPFC_CONFIG_DIR")
    return Path(env) if env else _REPO_CONFIG
