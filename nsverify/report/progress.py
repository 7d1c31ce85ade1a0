"""Progress for long commands: a rich bar with an ETA on a terminal, plain lines elsewhere.

Off a terminal (output redirected to a file or a pipe) a bar would print nothing useful,
so :class:`Reporter` prints one plain line at most every :data:`PLAIN_EVERY` seconds and
one at the end, each with the count, the elapsed time and the ETA.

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
    TimeRemainingColumn,
)

__all__ = ["PLAIN_EVERY", "Reporter"]

PLAIN_EVERY = 10.0  # seconds between plain progress lines


class Reporter:
    """Count ``total`` units of work done, shown as a bar (terminal) or plain lines."""

    def __init__(self, console: Console, description: str, total: int, done: int = 0) -> None:
        self.console, self.description = console, description
        self.total, self.done, self.start_done = total, done, done
        self.start = self.last = time.perf_counter()
        self.bar: Progress | None = None
        if console.is_terminal:
            self.bar = Progress(TextColumn("{task.description}", markup=False), BarColumn(),
                                MofNCompleteColumn(), TimeElapsedColumn(), TextColumn("ETA"),
                                TimeRemainingColumn(), console=console, transient=True)
            self.job = self.bar.add_task(description, total=total, completed=done)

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
        if self.bar is not None:
            self.bar.advance(self.job, count)
            return
        now = time.perf_counter()
        if now - self.last >= PLAIN_EVERY or self.done >= self.total:
            self._line(now)

    def _line(self, now: float) -> None:
        self.last = now
        elapsed = now - self.start
        rate = (self.done - self.start_done) / max(elapsed, 1e-9)
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        self.console.print(f"{self.description}: {self.done}/{self.total}, {elapsed:.1f} s "
                           f"elapsed, ETA {eta:.0f} s", markup=False, highlight=False)
