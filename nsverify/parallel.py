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

import contextlib
import multiprocessing
import signal
from collections.abc import Callable, Generator, Iterator, Sequence
from typing import Any, TypeVar

__all__ = ["executor", "ordered_map"]

T = TypeVar("T")
R = TypeVar("R")


def _ignore_sigint() -> None:
    """Pool initializer: Ctrl-C is the main process's business."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _chunksize(count: int, workers: int) -> int:
    return max(1, count // (8 * workers))


# Maps whose function and items forked workers inherit: tasks are then (token, index) and
# nothing but the results is pickled (the items of a certificate check are megabytes).
_INHERITED: dict[int, tuple[Callable[[Any], Any], Sequence[Any]]] = {}


def _inherited(task: tuple[int, int]) -> Any:
    function, items = _INHERITED[task[0]]
    return function(items[task[1]])


def ordered_map(function: Callable[[T], R], items: Sequence[T], workers: int = 1,
                chunksize: int | None = None) -> Generator[R, None, None]:
    """``function(item)`` for each of ``items`` in order, on ``workers`` processes.

    ``function`` and the items must be picklable when ``workers > 1``.  With the ``fork``
    start method (Linux) the workers inherit them instead: only indices go to the
    workers and only the results come back.
    """
    if workers <= 1 or len(items) <= 1:
        for item in items:
            yield function(item)
        return
    # SIGINT stays blocked while the workers are forked (they ignore it from then on) and
    # until the pool is guarded by the try below; a Ctrl-C meanwhile waits for the unblock.
    context = multiprocessing.get_context()
    token = id(items)
    inherit = context.get_start_method() == "fork" and token not in _INHERITED
    if inherit:  # set before the workers fork: they see it (and a replacement worker too)
        _INHERITED[token] = (function, items)
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        pool = context.Pool(min(workers, len(items)), initializer=_ignore_sigint)
    except BaseException:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
        if inherit:
            del _INHERITED[token]
        raise
    finished = False
    try:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
        size = chunksize or _chunksize(len(items), workers)
        if inherit:
            yield from pool.imap(_inherited, [(token, i) for i in range(len(items))], size)
        else:
            yield from pool.imap(function, items, size)
        finished = True
    finally:
        if finished:
            pool.close()
        else:
            pool.terminate()
        pool.join()
        if inherit:
            del _INHERITED[token]


Mapper = Callable[..., Iterator[R]]


def _counted(results: Iterator[R], progress: Callable[[int], None] | None) -> Iterator[R]:
    for result in results:
        if progress is not None:
            progress(1)
        yield result


@contextlib.contextmanager
def executor(workers: int = 1, scheduler: str | None = None) -> Iterator[Mapper[Any]]:
    """The parallel map a command runs its per-item work through:
    ``run(function, items, progress=None)`` yields ``function(item)`` in item order, on
    ``workers`` local processes, or on the Dask cluster at ``scheduler``
    (:mod:`nsverify.distributed`); ``progress(k)`` is called as k more items finish.

    >>> with executor() as run:
    ...     list(run(abs, [-1, 2]))
    [1, 2]
    """
    if scheduler is None:
        def local(function: Callable[[T], R], items: Sequence[T],
                  progress: Callable[[int], None] | None = None) -> Iterator[R]:
            with contextlib.closing(ordered_map(function, items, workers)) as results:
                yield from _counted(results, progress)
        yield local
        return
    from nsverify.distributed import connect, dask_map

    with connect(scheduler) as client:
        def remote(function: Callable[[T], R], items: Sequence[T],
                   progress: Callable[[int], None] | None = None) -> Iterator[R]:
            yield from dask_map(client, scheduler, function, items, progress=progress)
        yield remote
