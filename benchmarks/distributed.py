"""Distributed execution (issue 13): the local process pool against a running Dask cluster.

The benchmark starts its own cluster as a user would -- ``dask scheduler`` and ``dask
worker --nworkers 2 --nthreads 1 --preload nsverify.distributed`` as subprocesses --
waits for both workers, measures, and stops them.  Rows, each measured in this run on
this machine (commands alternated run by run, min / median of --repeats runs):

* ``check-certificate`` of a 500-entry certificate: ``--workers 2`` against
  ``--scheduler ADDRESS``;
* ``check-library --project`` of 658 random 3-6-1 Dubins networks: ``--workers 2``
  against ``--scheduler ADDRESS --workers 2`` (the networks are certified on the
  cluster; the trusted checker's confirmation of the certificate always runs here, on
  ``--workers`` local processes);
* ``abstract`` of the Table I Dubins grid (4096 cells x 900 partitions), the same two ways;
* what shipping costs: check-certificate's jobs through a ``dask_map`` whose function
  does nothing (the client pickles them, Dask moves them, the workers unpickle them --
  all of which the local pool's forked workers, inheriting the jobs, never do), and the
  client's pickling alone in ms per entry;
* the scheduler's own overhead: no-op tasks of one item through ``dask_map`` (ms per
  task), against the local pool's;
* ``--scheduler local:2`` pays the start of a LocalCluster on top: measured on its own
  (start and stop of the cluster), and one check-certificate run with it.

Outputs are compared byte for byte between the two ways.  The ratio is Dask's wall time
over the local one.

Run:  python benchmarks/distributed.py [--quick] [--repeats 3]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# This file's name would shadow Dask's `distributed` package: drop its folder from the path,
# and load the harness by file.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "benchmarks"]
sys.path.insert(0, str(ROOT))
import distributed  # noqa: E402, F401  (Dask's, before benchmarks/abstraction.py adds its folder)

SPEC = ROOT / "specs" / "dubins.toml"


def _module(name: str, path: Path):  # type: ignore[no-untyped-def]
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


harness = _module("harness", ROOT / "benchmarks" / "harness.py")
Timing = harness.Timing


def _env(cache: Path) -> dict[str, str]:
    """This checkout's nsverify first on the path (harness.child) and the run's cache."""
    return {**harness.child()["env"], "NSVERIFY_CACHE_DIR": str(cache)}


@contextmanager
def cluster(folder: Path, workers: int) -> Iterator[tuple[str, float]]:
    """A ``dask scheduler`` and ``dask worker --nworkers N`` started here, their address
    once every worker is registered, and the seconds that took; stopped on exit."""
    from distributed import Client

    env, file = _env(folder / "cache"), folder / "scheduler.json"
    logs = [open(folder / name, "w") for name in ("scheduler.log", "worker.log")]  # noqa: SIM115
    start = time.perf_counter()
    procs = [subprocess.Popen(["dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(file)],
                              env=env, stdout=logs[0], stderr=subprocess.STDOUT)]
    try:
        while not file.exists():
            if procs[0].poll() is not None or time.perf_counter() - start > 60:
                log = _tail(folder / "scheduler.log")
                raise SystemExit(f"dask scheduler did not start:\n{log}")
            time.sleep(0.1)
        procs.append(subprocess.Popen(["dask", "worker", "--scheduler-file", str(file),
                                       "--nworkers", str(workers), "--nthreads", "1",
                                       "--no-dashboard", "--preload", "nsverify.distributed"],
                                      env=env, stdout=logs[1], stderr=subprocess.STDOUT))
        with Client(scheduler_file=str(file), timeout="30s") as client:
            client.wait_for_workers(workers, timeout=120)
            address = client.scheduler.address
        yield address, time.perf_counter() - start
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for log in logs:
            log.close()


def _tail(path: Path) -> str:
    return "\n".join(path.read_text().splitlines()[-20:]) if path.exists() else ""


def _run(argv: list[str], cache: Path) -> float:
    """Seconds of ``nsverify ARGV`` in a fresh process of this checkout's code; a failure,
    or a certificate the check rejects (exit 1), stops the benchmark."""
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "nsverify", *argv], capture_output=True,
                          text=True, check=False, env=_env(cache), cwd=ROOT)
    seconds = time.perf_counter() - start
    if proc.returncode not in ((0,) if argv[0] == "check-certificate" else (0, 1)):
        raise SystemExit(f"nsverify {' '.join(argv)} failed:\n{proc.stderr}")
    return seconds


def _files(folder: Path) -> dict[str, bytes]:
    if folder.is_dir():
        return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}
    return {folder.name: folder.read_bytes()}


def _same_npz(a: Path, b: Path) -> bool:
    import numpy as np

    with np.load(a) as x, np.load(b) as y:
        return sorted(x.files) == sorted(y.files) and \
            all(np.array_equal(x[k], y[k]) for k in x.files)



def _compare(ways: dict[str, tuple[list[str], Path | None]], repeats: int,
             cache: Path) -> dict[str, Timing]:
    """Each way's command, alternated run by run (outputs removed before each run)."""
    times: dict[str, list[float]] = {name: [] for name in ways}
    for _ in range(max(repeats, 1)):
        for name, (argv, out) in ways.items():
            if out is not None:
                shutil.rmtree(out, ignore_errors=True) if out.is_dir() else \
                    out.unlink(missing_ok=True)
                Path(f"{out}.checkpoint").unlink(missing_ok=True)
            times[name].append(_run(argv, cache))
    return {name: Timing.of(values) for name, values in times.items()}


def _noop(x: int) -> int:
    return x


def _task_overheads(address: str, tasks: int) -> tuple[float, float]:
    """ms per task of ``dask_map`` with chunks of one no-op item on the cluster at
    ``address`` (the scheduler's and the workers' own cost per task), and of the local
    pool with chunks of one item."""
    from nsverify.distributed import connect, dask_map
    from nsverify.parallel import ordered_map

    with connect(address) as client:
        list(dask_map(client, address, _noop, list(range(20)), chunk=1))  # warm up
        begin = time.perf_counter()
        list(dask_map(client, address, _noop, list(range(tasks)), chunk=1))
        dask_ms = (time.perf_counter() - begin) / tasks * 1e3
    begin = time.perf_counter()
    list(ordered_map(_noop, list(range(tasks)), workers=2, chunksize=1))
    local_ms = (time.perf_counter() - begin) / tasks * 1e3
    return dask_ms, local_ms


class _Captured(Exception):
    """Raised by :func:`_check_jobs`'s mapper once it holds the checker's jobs."""


def _check_jobs(certificate: Path, library: Path) -> tuple[object, list[object]]:
    """The trusted checker's per-entry function and jobs for ``certificate``, as its
    parallel map receives them (nothing checked)."""
    from nsverify.checker import check_certificate

    held: list[tuple[object, list[object]]] = []

    def mapper(function: object, jobs: list[object]) -> list[object]:
        held.append((function, jobs))
        raise _Captured

    with suppress(_Captured):
        check_certificate(str(certificate), str(library), None, False, mapper)
    return held[0]


def _skip(job: object) -> None:
    return None


def _transport(address: str, certificate: Path, library: Path,
               repeats: int) -> tuple[float, Timing]:
    """What shipping the check's jobs costs on their own: ms per entry for the client to
    pickle them (as ``dask_map`` does, chunk by chunk; the median of ``repeats``), and the
    seconds of a ``dask_map`` over them whose function does nothing (pickling, the
    scheduler, the workers' unpickling)."""

    from nsverify.distributed import _chunks, _packed, connect, dask_map

    _, jobs = _check_jobs(certificate, library)
    size = max(1, len(jobs) // 16)  # dask_map's chunks on 2 workers
    packing = harness.timed(lambda: [_packed(part) for part in _chunks(jobs, size)], repeats)[0]
    pickle_ms = packing.median / len(jobs) * 1e3
    with connect(address) as client:
        list(dask_map(client, address, _skip, jobs))  # warm up
        return pickle_ms, harness.timed(lambda: list(dask_map(client, address, _skip, jobs)),
                                        repeats)[0]


_CLIENT = """
import time
start = time.perf_counter()
from nsverify.distributed import connect
with connect({address!r}):
    print(time.perf_counter() - start)
"""


def _client_start(address: str, repeats: int, cache: Path) -> Timing:
    """Seconds a fresh process needs to import Dask's client and connect to the running
    cluster (the fixed cost of every --scheduler run, before any task)."""
    times = []
    for _ in range(max(repeats, 1)):
        proc = subprocess.run([sys.executable, "-c", _CLIENT.format(address=address)],
                              capture_output=True, text=True, check=True, env=_env(cache),
                              cwd=ROOT)
        times.append(float(proc.stdout.split()[-1]))
    return Timing.of(times)


def _local_startup(repeats: int) -> Timing:
    """Seconds to start and stop a ``local:2`` cluster (what --scheduler local:2 adds)."""
    from nsverify.distributed import connect

    times = []
    for _ in range(max(repeats, 1)):
        start = time.perf_counter()
        with connect("local:2"):
            pass
        times.append(time.perf_counter() - start)
    return Timing.of(times)


def _dubins_spec(side: int, partitions: int) -> str:
    """The Table I Dubins spec of benchmarks/abstraction.py."""
    module = _module("bench_abstraction", ROOT / "benchmarks" / "abstraction.py")
    return str(module.dubins_spec(side, partitions))


def _scaling(per_network_s: float, task_ms: float, startup_s: float) -> str:
    networks, workers = 4096 * 900, 64
    chunk = max(1, networks // (8 * workers))
    compute = networks * per_network_s / workers
    overhead = networks / chunk * task_ms / 1e3 / workers
    total = compute + overhead + startup_s
    return (f"scaling model, check-library of {networks:,} networks on {workers} workers: "
            f"per-network cost {per_network_s * 1e3:.1f} ms (measured above, 2 workers), "
            f"chunks of {chunk:,} networks (8 per worker), per-task overhead {task_ms:.1f} ms, "
            f"cluster start {startup_s:.1f} s; predicted compute {compute / 3600:.2f} h + task "
            f"overhead {overhead:.1f} s + start {startup_s:.0f} s = {total / 3600:.2f} h "
            "(workers as fast as these cores, perfect balance, a client that keeps up)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller cases")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    threads = harness.limit_threads(1)
    count, entries, side, parts = (120, 100, 10, 100) if args.quick else (658, 500, 16, 900)
    quick = "--quick: smaller cases" if args.quick else None
    rows: list[list[str]] = []
    facts: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        cache = folder / "cache"
        lib, small = folder / "lib", folder / "small"
        _run(["random-library", str(SPEC), "-o", str(lib), "--entries", str(count), "--seed",
              "3"], cache)
        _run(["random-library", str(SPEC), "-o", str(small), "--entries", str(entries),
              "--seed", "4"], cache)
        certified = folder / "certified"
        _run(["check-library", str(small), "--spec", str(SPEC), "--project", "-o",
              str(certified), "--workers", "2"], cache)
        cert = certified / "certificate.json"
        spec = folder / "big.toml"
        spec.write_text(_dubins_spec(side, parts))
        before = harness.load()
        with cluster(folder, 2) as (address, started):
            local_out, dask_out = folder / "local", folder / "dask"
            checks = _compare({
                "--workers 2": (["check-certificate", str(cert), "--library", str(certified),
                                 "--workers", "2"], None),
                "--scheduler": (["check-certificate", str(cert), "--library", str(certified),
                                 "--scheduler", address], None)}, args.repeats, cache)
            libs = _compare({
                "--workers 2": (["check-library", str(lib), "--spec", str(SPEC), "--project",
                                 "-o", str(local_out), "--workers", "2"], local_out),
                "--scheduler": (["check-library", str(lib), "--spec", str(SPEC), "--project",
                                 "-o", str(dask_out), "--scheduler", address, "--workers",
                                 "2"], dask_out)}, args.repeats, cache)
            same_lib = _files(local_out) == _files(dask_out)
            local_npz, dask_npz = folder / "a.npz", folder / "b.npz"
            models = _compare({
                "--workers 2": (["abstract", str(spec), "-o", str(local_npz), "--workers",
                                 "2"], local_npz),
                "--scheduler": (["abstract", str(spec), "-o", str(dask_npz), "--scheduler",
                                 address], dask_npz)}, args.repeats, cache)
            same_npz = _same_npz(local_npz, dask_npz)
            dask_ms, local_ms = _task_overheads(address, 100 if args.quick else 400)
            pickle_ms, shipped = _transport(address, cert, certified, args.repeats)
            client = _client_start(address, args.repeats, cache)
        startup = _local_startup(args.repeats)
        local2 = _compare({"local:2": (["check-certificate", str(cert), "--library",
                                        str(certified), "--scheduler", "local:2"], None)},
                          1, cache)["local:2"]
        after = harness.load()
    cases = ((f"check-certificate, {entries} entries", checks, "verdicts: VERIFIED both ways"),
             (f"check-library --project, {count} networks", libs,
              "identical" if same_lib else "DIFFERENT"),
             (f"abstract, {side ** 3} cells x {parts} partitions", models,
              "identical" if same_npz else "DIFFERENT"))
    for job, timing, outputs in cases:
        local, dask = timing["--workers 2"], timing["--scheduler"]
        rows.append([job, "--workers 2", local.text(), "", outputs])
        rows.append([job, "--scheduler (running cluster)", dask.text(),
                     harness.ratio(dask.min, local.min), outputs])
    rows.append([f"check-certificate, {entries} entries", "--scheduler local:2 (starts a "
                 "cluster)", local2.text(), harness.ratio(local2.min,
                                                          checks["--workers 2"].min), ""])
    rows.append(["scheduler overhead, no-op tasks", "Dask dask_map, chunks of 1",
                 f"{dask_ms:.2f} ms per task", "", ""])
    rows.append(["scheduler overhead, no-op tasks", "local pool, chunks of 1",
                 f"{local_ms:.3f} ms per task", "", ""])
    rows.append([f"check-certificate's {entries} jobs shipped, nothing checked",
                 "Dask dask_map of a no-op over them", shipped.text(), "", ""])
    rows.append([f"check-certificate's {entries} jobs pickled by the client",
                 "dask_map's chunks, median",
                 f"{pickle_ms:.3f} ms per entry", "", ""])
    rows.append(["Dask client start (import, connect)", "--scheduler (running cluster)",
                 client.text(), "", ""])
    rows.append(["local:2 cluster start and stop", "connect('local:2')", startup.text(), "", ""])
    ratios = {key: harness.ratio(t["--scheduler"].min, t["--workers 2"].min)
              for key, t in (("check_certificate", checks), ("check_library", libs),
                             ("abstract", models))}
    def ratio_fact(key: str, timing: dict[str, Timing], what: str) -> str:
        dask, local = timing["--scheduler"].min, timing["--workers 2"].min
        return f"{ratios[key]} ({dask:.2f} s on Dask, {local:.2f} s with --workers 2; {what})"

    facts = {"check_certificate_ratio": ratio_fact("check_certificate", checks,
                                                   f"{entries} entries"),
             "check_library_ratio": ratio_fact("check_library", libs, f"{count} networks"),
             "abstract_ratio": f"{ratios['abstract']} ({models['--scheduler'].min:.2f} s on Dask, "
                               f"{models['--workers 2'].min:.2f} s locally)",
             "per_task_ms": f"{dask_ms:.2f} ms per no-op task on the running cluster "
                            f"(local pool {local_ms:.3f} ms)",
             "shipping_s": f"{shipped.min:.2f} s to ship the {entries} entries' jobs to the "
                           f"workers through a no-op (client pickling {pickle_ms:.2f} ms per "
                           "entry)",
             "client_start_s": f"{client.min:.2f} s to import Dask's client and connect "
                               f"(median {client.median:.2f} s), in every --scheduler run",
             "check_certificate_ratio_without_client_start": harness.ratio(
                 checks["--scheduler"].min - client.min, checks["--workers 2"].min),
             "local_startup_s": f"{startup.min:.2f} s to start and stop a local:2 cluster "
                                f"(median {startup.median:.2f} s)",
             "cluster_start_s": f"{started:.1f} s for `dask scheduler` + `dask worker` "
                                "(--preload nsverify.distributed) to register 2 workers",
             "goal_check_certificate": harness.goal(
                 f"check-certificate --scheduler, {entries} entries, over --workers 2",
                 checks["--scheduler"].median / checks["--workers 2"].median, 1.15, "x",
                 "ratio of medians", runs=args.repeats, void=quick),
             "goal_check_library": harness.goal(
                 f"check-library --project --scheduler, {count} networks, over --workers 2",
                 libs["--scheduler"].median / libs["--workers 2"].median, 1.15, "x",
                 "ratio of medians", runs=args.repeats,
                 void=quick or (None if same_lib else "outputs differ")),
             "outputs": "identical" if same_lib and same_npz else "DIFFERENT",
             "load": f"{before} at the start, {after} at the end"}
    per_network = libs["--workers 2"].min * 2 / count
    notes = [f"commands alternated run by run; {before} at the start, {after} at the end",
             "ratio: Dask's min wall time over the local one's; the Dask client imports "
             "`distributed` and connects (part of every --scheduler run)",
             f"cluster: dask scheduler + dask worker --nworkers 2 --nthreads 1 --preload "
             f"nsverify.distributed, started in {started:.1f} s",
             _scaling(per_network, dask_ms, startup.min)]
    harness.emit("distributed", "Distributed execution: the local pool against a running Dask "
                                "cluster (2 workers)",
                 ["job", "how", "wall s (min / median)", "Dask / local", "outputs"], rows, notes,
                 facts=facts, threads=threads, repeats=args.repeats)
    return 0 if same_lib and same_npz else 1


if __name__ == "__main__":
    sys.exit(main())
