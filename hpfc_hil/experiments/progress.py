"""Progress of a long job on stderr, so that a run of a minute is not a silent minute.

On a terminal: a tqdm bar, redrawn in place (console logging goes through
``tqdm.write`` meanwhile, so that log lines do not tear the bar). Elsewhere — a CI log,
a pipe, a file — a plain line each time the job crosses another tenth of its total (one
per step for a job of ten steps or fewer), never a redrawn line, so a log holds ten
lines or so a job. Progress is written to stderr only: what a job prints on stdout and
the files it writes are the same with or without it.

The environment variable ``HPFC_PROGRESS`` chooses: ``auto`` (the default: a bar on a
terminal, lines elsewhere), ``bar``, ``lines`` or ``off``; a caller's ``mode`` argument
(e.g. from a ``--no-progress`` flag) comes before it.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import math
import os
import sys
import time
from typing import TextIO

ENV = "HPFC_PROGRESS"
MODES = ("auto", "bar", "lines", "off")

log = logging.getLogger(__name__)


def resolve_mode(mode: str | None = None, stream: TextIO | None = None) -> str:
    """``bar``, ``lines`` or ``off``: ``mode`` if given, else ``$HPFC_PROGRESS``, else
    ``auto`` — a bar when ``stream`` (default stderr) is a terminal, lines otherwise."""
    if mode is None:
        mode = os.environ.get(ENV, "").strip().lower() or "auto"
        if mode not in MODES:  # a user's setting: said once per job, never a traceback
            log.warning("%s = %r; accepted: %s (auto is used)", ENV, mode, ", ".join(MODES))
            mode = "auto"
    if mode not in MODES:
        raise ValueError(f"progress mode = {mode!r}; accepted: {', '.join(MODES)}")
    s = stream if stream is not None else sys.stderr
    if s is None:  # stderr closed (2>&-): nowhere to write, and never stdout instead
        return "off"
    if mode == "auto":
        try:
            mode = "bar" if s.isatty() else "lines"
        except (AttributeError, ValueError):  # no isatty, or a closed stream
            mode = "lines"
    if mode == "bar" and importlib.util.find_spec("tqdm") is None:
        return "lines"  # tqdm draws the bar; without it, the plain lines
    return mode


def format_interval(seconds: float) -> str:
    """``[h:]mm:ss``, as tqdm writes a time."""
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h:d}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


def _bar_class() -> type:
    """tqdm without its monitor thread: :func:`hpfc_hil.experiments.reproduce.run_many`
    forks workers while a bar is shown, and a fork must not find another thread."""
    from tqdm import tqdm  # noqa: PLC0415

    class _Bar(tqdm):
        monitor_interval = 0

    return _Bar


class Progress:
    """How far a job of ``total`` units (runs, cases, simulated seconds) has come.

    ``advance(n)`` adds ``n`` units done, ``to(x)`` sets the units done; either may carry a
    ``note`` (the step just finished, e.g. a run's label) shown beside the count. Use it
    as a context manager, or call :meth:`close` at the end: in ``lines`` mode that writes
    the last line (100 %) if the last step did not. ``decimals``: digits of the counts
    shown (1 for seconds); ``share``: the fraction of the total between two lines;
    ``delay``: wall seconds before anything is shown (a job done sooner stays silent)."""

    def __init__(
        self,
        total: float,
        desc: str,
        unit: str = "",
        *,
        decimals: int = 0,
        mode: str | None = None,
        stream: TextIO | None = None,
        share: float = 0.1,
        delay: float = 2.0,
    ):
        if not (math.isfinite(total) and total >= 0):
            raise ValueError(f"progress total = {total!r}; accepted: a finite number >= 0")
        if not 0.0 < share <= 1.0:
            raise ValueError(f"progress share = {share!r}; accepted: a number in (0, 1]")
        self.total, self.desc, self.unit, self.decimals = float(total), desc, unit, decimals
        self.stream = stream if stream is not None else sys.stderr
        # a job of nothing (an empty selection, --seconds 0) shows nothing
        self.mode = resolve_mode(mode, self.stream) if total > 0 else "off"
        total = total if total > 0 else 1.0
        self.total = float(total)
        self.done = 0.0
        self.note = ""
        self._step = share * self.total
        self._next_line = self._step
        self._lines = 0
        self._last_done = -1.0  #: the units done at the last line written
        self._closed = False
        self._t0 = time.monotonic()
        self._delay = delay
        self._bar = None
        self._stack = contextlib.ExitStack()
        if self.mode == "bar":
            # imported here: the daemon's and the clients' imports stay free of it
            from tqdm.contrib.logging import logging_redirect_tqdm  # noqa: PLC0415

            tqdm = _bar_class()
            count = f"{{n:.{decimals}f}}/{{total:.{decimals}f}}"
            unit_txt = f" {unit}" if unit else ""
            self._bar = tqdm(
                total=self.total,
                desc=desc,
                file=self.stream,
                leave=True,
                dynamic_ncols=True,
                mininterval=0.25,
                delay=delay,
                bar_format="{l_bar}{bar}| " + count + unit_txt + " [{elapsed}<{remaining}]{postfix}",
            )
            self._stack.enter_context(logging_redirect_tqdm(tqdm_class=tqdm))

    def advance(self, n: float = 1.0, note: str | None = None) -> None:
        """``n`` more units done."""
        self.to(self.done + n, note)

    def to(self, done: float, note: str | None = None) -> None:
        """``done`` units done in all (at most the total)."""
        if self._closed or self.mode == "off":
            return
        done = min(float(done), self.total)
        if note is not None:
            self.note = note
        if self._bar is not None:
            if note is not None:
                self._bar.set_postfix_str(note, refresh=False)
            self._bar.update(done - self.done)
            self.done = done
            return
        self.done = done
        if done >= self._next_line - 1e-9 * self.total:
            if time.monotonic() - self._t0 >= self._delay:
                self._line()
            while self._next_line <= done + 1e-9 * self.total:
                self._next_line += self._step

    def write(self, text: str, file: TextIO | None = None) -> None:
        """Print ``text`` (default to stdout) without tearing a bar."""
        out = file if file is not None else sys.stdout
        if self._bar is not None:
            self._bar.write(text, file=out)
            out.flush()  # a row of a table piped to a file streams as without the bar
        else:
            print(text, file=out, flush=True)

    def close(self) -> None:
        """The end of the job: the bar left as it stands, or the last line written."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
            self._stack.close()
        elif self.mode == "lines" and self._lines and self._last_done < self.done:
            self._line()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def text(self) -> str:
        """The plain line for where the job stands now."""
        d = self.decimals
        elapsed = time.monotonic() - self._t0
        unit = f" {self.unit}" if self.unit else ""
        pct = 100.0 * self.done / self.total
        tail = f"{format_interval(elapsed)} elapsed"
        if 0 < self.done < self.total:
            tail += f", ~{format_interval(elapsed * (self.total - self.done) / self.done)} left"
        note = f": {self.note}" if self.note else ""
        return f"{self.desc}: {self.done:.{d}f}/{self.total:.{d}f}{unit} ({pct:.0f} %){note} [{tail}]"

    def _line(self) -> None:
        print(self.text(), file=self.stream, flush=True)
        self._lines += 1
        self._last_done = self.done
