"""A wheel install (not editable) carries the embedded default config: pyproject's
data-files cover every file of config/, and hpfc_base.paths finds the installed copy when
no checkout lies beside the code. (Building the wheel needs the package index for its
build backend, which the suite's network namespace does not have: docs/testing.md gives
the manual build and a run from the installed wheel.)"""

from __future__ import annotations

import tomllib
from pathlib import Path

from hpfc_base import paths

ROOT = Path(__file__).resolve().parents[2]


def test_the_data_files_cover_every_config_file():
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["data-files"]
    shipped = {p.relative_to(ROOT).as_posix() for p in (ROOT / "config").rglob("*") if p.is_file()}
    covered: dict[str, str] = {}
    for target, patterns in data.items():
        for pattern in patterns:
            for p in ROOT.glob(pattern):
                rel = p.relative_to(ROOT).as_posix()
                covered[rel] = f"{target}/{p.name}"
    assert shipped - set(covered) == set(), "config files a wheel would leave out"
    # each lands at the same place under share/hpfc-hil/ as under the checkout
    assert all(dest == "share/hpfc-hil/" + rel for rel, dest in covered.items())


def test_the_installed_copy_is_used_without_a_checkout(monkeypatch, tmp_path):
    installed = tmp_path / "share" / "hpfc-hil" / "config"
    installed.mkdir(parents=True)
    monkeypatch.delenv("HPFC_CONFIG_DIR", raising=False)
    monkeypatch.setattr(paths, "INSTALLED_CONFIG", installed)
    assert paths.default_config_dir() == paths._REPO_CONFIG  # a checkout wins
    monkeypatch.setattr(paths, "_REPO_CONFIG", tmp_path / "no-checkout" / "config")
    assert paths.default_config_dir() == installed
    monkeypatch.setenv("HPFC_CONFIG_DIR", str(tmp_path))
    assert paths.default_config_dir() == tmp_path  # the environment wins over both
