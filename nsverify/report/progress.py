"""Progress for long commands: a rich bar with an ETA on a terminal, plain lines elsewhere
(both with the same ETA rule).

Off a terminal (output redirected to a file or a pipe) a bar would print nothing useful,
so :class:`Reporter` prints one plain line at most every :data:`PLAIN_EVERY` seconds and
one at the end, each with the count, the elapsed time and the ETA.

The ETA is the rate measured *since the first unit finished* (start-up -- worker
processes, imports, the first chunk -- is not work done at the steady rate) and is shown
only once that rate rests on at least :data:`ETA_UNITS` units and :data:`ETA_SECONDS`
seconds; before that the line says "ETA pending".  So the first ETA is not the absurd
figure a rate over the start-up would give.

>>> eta_seconds(total=100, done=1, first=(0.0, 1), now=30.0) is None   # one unit: unknown
True
>>> eta_seconds(total=100, done=11, first=(10.0, 1), now=30.0)          # 2 s a unit since
178.0

>>> from rich.console import Console
>>> import io
>>> out = io.StringIO()
>>> with Reporter(Console(file=out, markup=False), "checking entries", 3) as bar:
...     bar.advance(3)
>>> "checking entries: 3/3" in out.getvalue()
True
"""

from __future__ import annotations

import time

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
)

__all__ = ["PLAIN_EVERY", "Reporter"]

PLAIN_EVERY = 10.0  # seconds between plain progress lines
ETA_UNITS = 3  # units finished after the first before an ETA is shown
ETA_SECONDS = 2.0  # ... and seconds since the first unit


def eta_seconds(total: int, done: int, first: tuple[float, int] | None,
                now: float) -> float | None:
    """Seconds left at the rate since the first unit finished (``first``: its time and
    count), or None while that rate is not yet known."""
    if first is None:
        return None
    units, seconds = done - first[1], now - first[0]
    if units < ETA_UNITS or seconds < ETA_SECONDS:
        return None
    return (total - done) * seconds / units


class Reporter:
    """Count ``total`` units of work done, shown as a bar (terminal) or plain lines."""

    def __init__(self, console: Console, description: str, total: int, done: int = 0) -> None:
        self.console, self.description = console, description
        self.total, self.done, self.start_done = total, done, done
        self.start = self.last = time.perf_counter()
        self.first: tuple[float, int] | None = None  # when the first unit finished
        self.bar: Progress | None = None
        if console.is_terminal:
            self.bar = Progress(TextColumn("{task.description}", markup=False), BarColumn(),
                                MofNCompleteColumn(), TimeElapsedColumn(),
                                TextColumn("{task.fields[eta]}"), console=console,
                                transient=True)
            self.job = self.bar.add_task(description, total=total, completed=done,
                                         eta="ETA pending")

    def __enter__(self) -> Reporter:
        if self.bar is not None:
            self.bar.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
        elif self.done > self.start_done and self.done < self.total:
            self._line(time.perf_counter())

    def advance(self, count: int = 1) -> None:
        self.done += count
        if self.first is None:
            self.first = (time.perf_counter(), self.done)
        now = time.perf_counter()
        if self.bar is not None:
            self.bar.update(self.job, advance=count, eta=self._eta_text(now))
            return
        if now - self.last >= PLAIN_EVERY or self.done >= self.total:
            self._line(now)

    def _line(self, now: float) -> None:
        self.last = now
        elapsed = now - self.start
        self.console.print(f"{self.description}: {self.done}/{self.total}, {elapsed:.1f} s "
                           f"elapsed, {self._eta_text(now)}", markup=False, highlight=False)

    def _eta_text(self, now: float) -> str:
        """The bar's and the plain lines' ETA (the same rule for both)."""
        eta = eta_seconds(self.total, self.done, self.first, now)
        return "ETA 0 s" if self.done >= self.total else \
            "ETA pending" if eta is None else f"ETA {eta:.0f} s"
