"""The top-level packages depend one way only (hpfc_base/__init__.py): every import in
each package's source, including those inside functions, read with ``ast``."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: what each package may import of the project's packages
ALLOWED = {
    "hpfc_base": set(),
    "drivers": {"hpfc_base"},
    "sim_bus": {"hpfc_base", "drivers"},
    "hpfc_hil": {"hpfc_base", "drivers", "sim_bus"},
}


def _imports(path: Path) -> set[tuple[str, int]]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {(a.name.split(".")[0], node.lineno) for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add((node.module.split(".")[0], node.lineno))
    return out


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_a_package_imports_only_the_layers_below_it(package):
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for top, line in _imports(path):
            if top in ALLOWED and top != package and top not in ALLOWED[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {top}")
    assert not bad, "\n".join(bad)


def test_the_check_sees_an_upward_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from hpfc_hil.config import load_robot\n")
    assert ("hpfc_hil", 2) in _imports(f)
