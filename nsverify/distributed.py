"""The Dask back end of the ordered parallel map (``--scheduler ADDRESS``).

``ADDRESS`` is ``tcp://host:port`` (an existing ``dask scheduler``) or ``local:N`` (a
:class:`distributed.LocalCluster` of N single-threaded worker processes, for the length
of the command).  Dask's scheduler does the scheduling; nothing here schedules.

* **Data movement.**  The items are cut into chunks (about 8 per worker) and each chunk
  is pickled once, by the standard C pickler, into the bytes its task carries: Dask moves
  opaque bytes instead of serialising (and the scheduler deserialising) every object of
  every job.  Nothing is shared between chunks, so nothing is scattered; a task carries
  its data, so when a worker dies Dask can run it again anywhere (Dask's warning about
  large graphs, which this design provokes on purpose, is not shown).  Workers read and
  write no file, and the client writes every output, atomically, as on the local path.
  The cost: every item is pickled by the client and unpickled by a worker, which the
  local pool (whose forked workers inherit the items) never pays.
* **Warm workers.**  ``dask worker ADDRESS --preload nsverify.distributed`` imports the
  modules the jobs run (:data:`PRELOAD`) when a worker starts; without it, a map first
  asks every worker to import its function's module (:func:`warm_up`, not waiting for
  the answer), so they do while the client pickles the chunks.
* **Identical results.**  The per-item functions are the local path's, the items are cut
  into chunks in a fixed order, and the results are yielded in item order whatever the
  order in which chunks finish or the number of workers.
* **Faults.**  Tasks are pure, so when a worker dies Dask runs its tasks again elsewhere
  and the result does not change.  If no worker is left for :data:`NO_WORKER_GRACE`
  seconds, if a task keeps killing its workers (Dask's ``KilledWorker``), or if the
  scheduler cannot be reached, a :class:`~nsverify.errors.ResourceError` says so (exit
  status 2); what the caller already wrote to its checkpoint stays, so the run resumes.
* **Trust.**  A verdict computed on Dask workers is only as trustworthy as those
  workers; it is reported as such and never enters the trust cache, and the trusted
  verdict is a local ``nsverify check-certificate``.  A ``local:N`` cluster speaks
  mutual TLS with one-time credentials, so no other process can join it or run code in
  its workers.
"""

from __future__ import annotations

import contextlib
import gc
import importlib
import logging
import pickle
import time
import uuid
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from nsverify.errors import ResourceError, UsageError

__all__ = ["NO_WORKER_GRACE", "PRELOAD", "connect", "dask_map", "dask_setup", "parse_address",
           "warm_up"]

T = TypeVar("T")
R = TypeVar("R")
NO_WORKER_GRACE = 30.0  # seconds without any worker before a run is given up
Progress = Callable[[int], None]

#: What the per-item functions of the commands import (checker, certifier, kernel, the
#: solvers behind them): a worker that has them loaded starts on its first task at once.
PRELOAD = ("numpy", "scipy.optimize", "z3", "flint", "nsverify.checker.report",
           "nsverify.checker.proof", "nsverify.commands.library", "nsverify.verify.certify",
           "nsverify.verify.highs", "nsverify.abstraction.mdp")


def warm_up(modules: Sequence[str] = PRELOAD) -> int:
    """Import ``modules`` here (those that cannot be imported are skipped); how many are
    loaded.  Run on every worker by :func:`dask_setup` or by the client."""
    loaded = 0
    for name in modules:
        with contextlib.suppress(ImportError):
            importlib.import_module(name)
            loaded += 1
    return loaded


def dask_setup(worker: Any) -> None:
    """``dask worker --preload nsverify.distributed``: load :data:`PRELOAD` at start-up."""
    warm_up()


async def _warm_up_soon(modules: Sequence[str]) -> int:
    """:func:`warm_up` in the form ``Client.run(..., wait=False)`` takes (a coroutine)."""
    return warm_up(modules)


def parse_address(address: str) -> tuple[str, int | None]:
    """``("local", N)`` or ``("remote", None)``; anything else is a UsageError.

    >>> parse_address("local:2"), parse_address("tcp://10.0.0.5:8786")
    (('local', 2), ('remote', None))
    """
    if address.startswith("local:"):
        try:
            count = int(address.split(":", 1)[1])
        except ValueError:
            count = 0
        if count < 1:
            raise UsageError(f"--scheduler {address}: local:N needs a positive N")
        return "local", count
    if address.startswith(("tcp://", "tls://", "inproc://")):
        return "remote", None
    raise UsageError(f"--scheduler {address!r} is neither tcp://HOST:PORT nor local:N",
                     hint="start one with `dask scheduler`, or use local:2 for a local cluster.")


@contextlib.contextmanager
def connect(address: str) -> Iterator[Any]:
    """A ``distributed.Client`` for ``address`` (see :func:`parse_address`), closed after."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise UsageError("--scheduler needs Dask: pip install 'dask[distributed]'") from None
    kind, count = parse_address(address)
    cluster = None
    try:
        if kind == "local":
            cluster, security = _local_cluster(LocalCluster, count or 1)
            client = Client(cluster, security=security)
        else:
            client = Client(address, timeout="5s")
    except (OSError, TimeoutError, RuntimeError) as exc:  # RuntimeError: a worker failed
        if cluster is not None:
            cluster.close()
        raise ResourceError(f"cannot reach the Dask scheduler at {address}: {exc}",
                            hint="check the address, and that `dask scheduler` runs there "
                                 "and its port is open.") from None
    try:
        yield client
    finally:
        with contextlib.suppress(Exception):
            client.close()
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close()


def _local_cluster(factory: Any, count: int) -> tuple[Any, Any]:
    """N single-threaded worker processes, started by a fork server where the platform
    has one, and the cluster's one-time TLS credentials.

    Not plain ``fork``: the client process already runs threads (Dask's event loop,
    torch and BLAS pools), and forking it can deadlock a new worker -- it did, in the
    second cluster of a test session.  A fork server is a clean single-threaded process,
    so its children are safe and still start faster than spawned ones.

    Mutual TLS with a certificate made for this cluster alone
    (``Security.temporary()``): a plain-TCP local cluster accepts any client that finds
    its port, and a client may run any code in the workers -- as this user, with this
    user's files.  Even so, verdicts and model rows computed on any Dask cluster never
    enter the trust cache (:mod:`nsverify.cache`)."""
    import multiprocessing

    import dask
    from distributed.security import Security

    security = Security.temporary()
    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    with dask.config.set({"distributed.worker.multiprocessing-method": method}):
        return factory(n_workers=count, threads_per_worker=1, processes=True,
                       dashboard_address=None, silence_logs=logging.ERROR,
                       security=security, protocol="tls://"), security


def _apply(function: Callable[[T], R], chunk: Sequence[T] | bytes) -> list[R]:
    """One task: the local path's function over a chunk of items (pickled by the client)."""
    if isinstance(chunk, bytes):
        # Unpickling a chunk makes ~10^5 objects, all alive: with the collector on, each
        # quarter more of them triggers a full collection of the worker's heap (3-4x
        # the unpickling itself).  Nothing is garbage yet, so nothing is lost by pausing.
        enabled = gc.isenabled()
        gc.disable()
        try:
            chunk = pickle.loads(chunk)
        finally:
            if enabled:
                gc.enable()
    return [function(item) for item in chunk]


def _packed(part: Sequence[T]) -> Sequence[T] | bytes:
    """A chunk pickled once by the C pickler: Dask then moves opaque bytes, instead of
    walking (and the scheduler unpickling) every object of every job; items the standard
    pickler cannot take (a lambda, a local class) are left to Dask's own serialisation."""
    try:
        return pickle.dumps(list(part), protocol=5)
    except (pickle.PicklingError, AttributeError, TypeError):
        return part


def _chunks(items: Sequence[T], size: int) -> list[Sequence[T]]:
    return [items[i:i + size] for i in range(0, len(items), size)]


def _workers(client: Any) -> int:
    try:
        return len(client.scheduler_info().get("workers", {}))
    except Exception:
        return 0


def _results(client: Any, futures: list[Any], address: str) -> list[Any]:
    """The results of finished futures, in one request, each straight from the worker
    that holds it (not relayed by the scheduler)."""
    from distributed import KilledWorker

    try:
        return list(client.gather(futures, direct=True))
    except KilledWorker as exc:
        raise ResourceError(f"a task killed every Dask worker that ran it ({address}): {exc}",
                            hint="the workers may be short of memory; see their logs.") from None


def _wait_some(client: Any, pending: set[Any], address: str, idle_since: list[float]) -> set[Any]:
    """The futures that finished within a second; gives up when no worker is left."""
    from distributed import wait

    try:
        done = set(wait(list(pending), timeout=1.0, return_when="FIRST_COMPLETED").done)
    except TimeoutError:
        done = set()
    except OSError as exc:
        raise ResourceError(f"lost the Dask scheduler at {address}: {exc}") from None
    if done or _workers(client):
        idle_since[0] = time.monotonic()
    elif time.monotonic() - idle_since[0] > NO_WORKER_GRACE:
        raise ResourceError(f"no Dask worker is left at {address} (none for "
                            f"{NO_WORKER_GRACE:.0f} s); the work done so far is kept",
                            hint="start workers with `dask worker ADDRESS` and re-run; the "
                                 "command resumes from its checkpoint.")
    return done


def dask_map(client: Any, address: str, function: Callable[[T], R], items: Sequence[T],
             chunk: int | None = None, progress: Progress | None = None) -> Iterator[R]:
    """``function(item)`` for every item, in order, computed on the cluster in chunks of
    ``chunk`` items (default: about 8 chunks per worker); ``progress(k)`` as chunks of k
    items complete, in any order."""
    if not items:
        return
    workers = max(_workers(client), 1)
    size = chunk or max(1, len(items) // (8 * workers))
    parts = _chunks(items, size)
    tag = uuid.uuid4().hex[:12]
    with contextlib.suppress(Exception):  # the workers import it while the client packs
        client.run(_warm_up_soon, [function.__module__], wait=False)
    futures: list[Any] = []
    for start, stop in ((0, 2 * workers), (2 * workers, len(parts))):  # the first chunks
        batch = range(start, min(stop, len(parts)))  # go out before the rest are pickled
        if batch:
            with warnings.catch_warnings():  # the data travels with its tasks on purpose
                warnings.filterwarnings("ignore", "Sending large graph", UserWarning)
                futures += client.map(_apply, [function] * len(batch),
                                      [_packed(parts[i]) for i in batch],
                                      key=[f"nsverify-{tag}-{i}" for i in batch], pure=False)
    index = {f.key: i for i, f in enumerate(futures)}
    ready: dict[int, list[R]] = {}
    pending, idle, position = set(futures), [time.monotonic()], 0
    try:
        while position < len(parts):
            done = sorted(_wait_some(client, pending, address, idle) if pending else (),
                          key=lambda f: index[f.key])
            pending.difference_update(done)
            results = _results(client, done, address) if done else []
            for future, result in zip(done, results, strict=True):
                ready[index[future.key]] = result
                if progress is not None:
                    progress(len(parts[index[future.key]]))
            while position in ready:
                yield from ready.pop(position)
                position += 1
    finally:
        for future in pending:
            future.cancel()
