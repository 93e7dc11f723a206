"""Editing EDS text for the tests' device variants: a value changed, an object removed.
Plain text edits, so that the file stays as a vendor's would be (comments, order, case)."""

from __future__ import annotations

from pathlib import Path

#: the sections of an EDS that list objects (CiA 306)
OBJECT_LISTS = ("MandatoryObjects", "OptionalObjects", "ManufacturerObjects")


def _section(line: str) -> str | None:
    s = line.strip()
    return s[1:-1] if s.startswith("[") and s.endswith("]") else None


def eds_with(src: Path, changes: dict[tuple[str, str], str]) -> str:
    """The text of EDS ``src`` with ``changes[(section, key)] = value``; each must exist."""
    out, section, done = [], "", set()
    for line in src.read_text().splitlines():
        section = _section(line) or section
        key = line.strip().split("=", 1)[0]
        if (section, key) in changes:
            done.add((section, key))
            out.append(f"{key}={changes[section, key]}")
        else:
            out.append(line)
    assert done == set(changes), set(changes) - done
    return "\n".join(out) + "\n"


def eds_without(text: str, index: int) -> str:
    """``text`` without object ``index``: its sections and its entry in the object lists."""
    name = f"{index:04X}"
    sections: list[tuple[str, list[str]]] = []
    for line in text.splitlines():
        section = _section(line)
        if section is not None or not sections:
            sections.append((section or "", [line]))
        else:
            sections[-1][1].append(line)
    out: list[str] = []
    for section, lines in sections:
        if section.upper() == name or section.upper().startswith(name + "SUB"):
            continue
        if section not in OBJECT_LISTS:
            out += lines
            continue
        kept = [x.split("=", 1)[1].strip() for x in lines[1:] if x.split("=")[0].strip().isdigit()]
        kept = [x for x in kept if x.upper() != f"0X{name}"]
        out += [lines[0], f"SupportedObjects={len(kept)}", *(f"{k + 1}={x}" for k, x in enumerate(kept)), ""]
    return "\n".join(out) + "\n"
