"""An ordered parallel map that stops cleanly on Ctrl-C.

:func:`ordered_map` yields ``function(item)`` for every item, in order, computed in a
``multiprocessing`` pool of ``workers`` processes (inline for one worker).  The workers
ignore SIGINT, so a Ctrl-C reaches only the main process: it raises
``KeyboardInterrupt`` there, and the pool is terminated at once -- no worker
tracebacks, no wait for running jobs.  Any other exception, or closing the iterator
early, terminates the pool too.

Consume it with ``contextlib.closing`` when the loop body can raise, so the pool is
terminated when the loop is left, not when the generator is collected::

    with contextlib.closing(ordered_map(check, jobs, workers)) as results:
        for result in results:
            ...

The signature ``ordered_map(function, items, workers)`` is the interface other back
ends (e.g. Dask) are to provide.

>>> list(ordered_map(abs, [-2, 1, -3], workers=1))
[2, 1, 3]
"""

from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Callable, Generator, Sequence
from typing import TypeVar

__all__ = ["ordered_map"]

T = TypeVar("T")
R = TypeVar("R")


def _ignore_sigint() -> None:
    """Pool initializer: Ctrl-C is the main process's business."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _chunksize(count: int, workers: int) -> int:
    return max(1, count // (8 * workers))


def ordered_map(function: Callable[[T], R], items: Sequence[T], workers: int = 1,
                chunksize: int | None = None) -> Generator[R, None, None]:
    """``function(item)`` for each of ``items`` in order, on ``workers`` processes.

    ``function`` and the items must be picklable when ``workers > 1``.
    """
    if workers <= 1 or len(items) <= 1:
        for item in items:
            yield function(item)
        return
    # SIGINT stays blocked while the workers are forked (they ignore it from then on) and
    # until the pool is guarded by the try below; a Ctrl-C meanwhile waits for the unblock.
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        pool = multiprocessing.get_context().Pool(min(workers, len(items)),
                                                  initializer=_ignore_sigint)
    except BaseException:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
        raise
    finished = False
    try:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
        yield from pool.imap(function, items, chunksize or _chunksize(len(items), workers))
        finished = True
    finally:
        if finished:
            pool.close()
        else:
            pool.terminate()
        pool.join()
