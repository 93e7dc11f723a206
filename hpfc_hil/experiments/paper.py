"""The paper's own numbers (Section IV; DESIGN.md's table), keyed by run label."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PaperFigures:
    max_force_N: float
    contact_ms: float
    mean_force_error_N: float | None


PAPER: dict[str, PaperFigures] = {
    "IV-B 2N proposed": PaperFigures(5.0152, 522, 0.0032),
    "IV-B 2N hpfc": PaperFigures(5.6958, 1070, 0.0008),
    "IV-B 2N drac": PaperFigures(10.2835, 517, -0.0007),
    "IV-B 5N proposed": PaperFigures(8.9371, 520, 0.0010),
    "IV-B 5N hpfc": PaperFigures(9.3942, 899, 0.0809),
    "IV-B 5N drac": PaperFigures(15.2608, 434, 0.1835),
    "IV-D 2N proposed": PaperFigures(4.3555, 544, -0.0004),
    "IV-D 5N proposed": PaperFigures(7.1967, 482, None),
}
