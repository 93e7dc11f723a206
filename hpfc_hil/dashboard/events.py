"""The dashboard's event lines, the same for every sink (Rerun's text log, MCAP's
/hpfc/events): mode changes found in a batch of decoded rows."""

from __future__ import annotations

import numpy as np

from hpfc_hil.service.telemetry import MODES


def level_of(mode: str) -> str:
    """The log level of entering ``mode``."""
    return "ERROR" if mode == "fault" else "WARN" if mode == "stopped" else "INFO"


def mode_changes(rows: np.ndarray, last_mode: int | None) -> tuple[list[tuple[int, str, str]], int | None]:
    """(row index, text, level) of each mode change in ``rows``, given the mode of the row
    before them (None: these are the first rows), and the mode of the last row. The same
    lines as the Rerun text log."""
    if rows.size == 0:
        return [], last_mode
    modes = rows["mode"].astype(int)
    prev = np.concatenate([[modes[0] if last_mode is None else last_mode], modes[:-1]])
    idx = np.flatnonzero(modes != prev)
    if last_mode is None:
        idx = np.concatenate([[0], idx])
    out = []
    for i in idx:
        before = "" if (i == 0 and last_mode is None) else f"{MODES[prev[i]]} → "
        text = f"cycle {int(rows['cycle'][i])}: mode {before}{MODES[modes[i]]}"
        out.append((int(i), text, level_of(MODES[modes[i]])))
    return out, int(modes[-1])
