"""``nsverify check-library``: certify (and optionally repair) every network of a library.

Each finished entry is appended to ``CERT.partial`` (JSON lines, headed by the library
and spec hashes and the options); a run interrupted for any reason resumes from it
when started again with the same inputs, and the file is removed once the certificate
is written.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn
from rich.table import Table

from nsverify.errors import UsageError
from nsverify.nn import Library, load_library, save_library
from nsverify.report.tables import quantity_table
from nsverify.spec import Task, load_task
from nsverify.verify.certify import EntryResult, certify_entry, write_certificate

__all__ = ["run_check_library"]

CERTIFIED = ("certified", "projected-and-certified")


def _job(args: tuple[Any, ...]) -> EntryResult:
    weights, biases, q, p, ql, qu, pl, pu, do_project = args
    from nsverify.nn import ReluNetwork

    net = ReluNetwork(tuple(weights), tuple(biases))
    return certify_entry(net, q, p, ql, qu, pl, pu, do_project)


def _jobs(task: Task, library: Library, do_project: bool) -> list[tuple[Any, ...]]:
    grid, ctrl = task.state_grid, task.controller_grid
    jobs = []
    for i, (q, p) in enumerate(library.entries):
        net = library.network(i)
        ql, qu = grid.cell_bounds(q)
        pl, pu = ctrl.bounds(p)
        jobs.append((net.weights, net.biases, q, p, ql[0], qu[0], pl[0], pu[0], do_project))
    return jobs


CHECKPOINT_FORMAT = "nsverify-check-library-checkpoint/1"


def _checkpoint_header(library: Library, task: Task, do_project: bool) -> dict[str, Any]:
    return {"format": CHECKPOINT_FORMAT, "library_sha256": library.sha256,
            "spec_sha256": task.sha256, "project": do_project}


def _resume(path: Path, header: dict[str, Any], console: Console) -> dict[int, EntryResult]:
    """Finished entries of an interrupted run with the same inputs (else start afresh)."""
    if not path.exists():
        return {}
    lines = path.read_text("utf-8").splitlines()
    try:
        if not lines or json.loads(lines[0]) != header:
            console.print(f"ignoring {path}: it belongs to other inputs")
            return {}
        done = {}
        for line in lines[1:]:
            row = json.loads(line)
            w, b = row["new_weight"], row["new_bias"]
            done[int(row["index"])] = EntryResult(
                row["record"], None if w is None else np.array(w, dtype=np.float64),
                None if b is None else np.array(b, dtype=np.float64), int(row["regions"]))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError):
        console.print(f"ignoring the unreadable tail of {path}")
        return done if "done" in locals() else {}
    console.print(f"resuming: {len(done)} entries already done ({path})")
    return done


def _append(handle: Any, index: int, result: EntryResult) -> None:
    row = {"index": index, "record": result.record, "regions": result.regions,
           "new_weight": None if result.new_weight is None else result.new_weight.tolist(),
           "new_bias": None if result.new_bias is None else result.new_bias.tolist()}
    handle.write(json.dumps(row) + "\n")
    handle.flush()


def _run(jobs: list[tuple[Any, ...]], workers: int, console: Console, checkpoint: Path,
         header: dict[str, Any]) -> list[EntryResult]:
    """Run all jobs, appending each result to ``checkpoint`` so an interrupted run resumes."""
    done = _resume(checkpoint, header, console)
    todo = [i for i in range(len(jobs)) if i not in done]
    with open(checkpoint, "w" if not done else "a", encoding="utf-8") as handle, Progress(
            "[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
            TimeElapsedColumn(), console=console, transient=True) as bar:
        if not done:
            handle.write(json.dumps(header) + "\n")
        job = bar.add_task("networks", total=len(jobs), completed=len(done))
        if workers <= 1:
            outcomes: Any = (_job(jobs[i]) for i in todo)
            pool = None
        else:
            pool = ProcessPoolExecutor(max_workers=workers)
            outcomes = pool.map(_job, [jobs[i] for i in todo],
                                chunksize=max(1, len(todo) // (8 * workers)))
        try:
            for i, result in zip(todo, outcomes, strict=True):
                done[i] = result
                _append(handle, i, result)
                bar.advance(job)
        finally:
            if pool is not None:
                pool.shutdown(cancel_futures=True)
    return [done[i] for i in range(len(jobs))]


def _repaired(library: Library, results: list[EntryResult], task: Task, folder: str) -> Library:
    nets = []
    for i, result in enumerate(results):
        net = library.network(i)
        if result.new_weight is not None and result.new_bias is not None:
            net = net.with_output_layer(result.new_weight, result.new_bias)
        nets.append(net)
    return save_library(folder, task.state_grid, task.controller_grid, library.entries, nets,
                        spec_sha256=task.sha256)


def _summary(results: list[EntryResult], seconds: float, cert: str) -> Table:
    counts = Counter(r.record["status"] for r in results)
    objectives = [r.record["projection_objective"] for r in results
                  if r.record["projection_objective"] is not None]
    regions = sum(r.regions for r in results)
    table = quantity_table("check-library")
    for status in ("certified", "projected-and-certified", "violates", "infeasible", "error"):
        table.add_row(status, str(counts.get(status, 0)))
    table.add_row("regions enumerated", f"{regions:,}")
    table.add_row("worst projection objective", f"{max(objectives):.3e}" if objectives else "-")
    table.add_row("time (s)", f"{seconds:.2f}")
    table.add_row("networks per second", f"{len(results) / max(seconds, 1e-9):.1f}")
    table.add_row("certificate", cert)
    return table


def _failures(results: list[EntryResult]) -> Table:
    table = Table(title="entries not certified (first 20)")
    for col in ("q", "P", "status", "reason"):
        table.add_column(col)
    for r in [r for r in results if r.record["status"] not in CERTIFIED][:20]:
        table.add_row(str(r.record["q"]), str(r.record["P"]), r.record["status"],
                      str(r.record["reason"]))
    return table


def run_check_library(library_path: str, spec_path: str, do_project: bool, output: str | None,
                      certificate: str | None, workers: int) -> int:
    if do_project and not output:
        raise UsageError("--project needs -o FIXED_LIB, the folder for the repaired library",
                         hint="the input library is never modified.")
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")
    console = Console()
    task = load_task(spec_path)
    library = load_library(library_path, task.state_grid, task.controller_grid)
    start = time.perf_counter()
    cert = certificate or str(Path(output or library_path) / "certificate.json")
    if output:
        Path(output).mkdir(parents=True, exist_ok=True)
    checkpoint = Path(f"{cert}.partial")
    results = _run(_jobs(task, library, do_project), workers, console, checkpoint,
                   _checkpoint_header(library, task, do_project))
    final = _repaired(library, results, task, output) if do_project and output else library
    options = {"project": do_project, "workers": workers}
    write_certificate(cert, [r.record for r in results], final.sha256, task.sha256, options)
    checkpoint.unlink(missing_ok=True)
    seconds = time.perf_counter() - start
    console.print(_summary(results, seconds, cert))
    if any(r.record["status"] not in CERTIFIED for r in results):
        console.print(_failures(results))
        return 1
    return 0




def run_random_library(spec_path: str, output: str, hidden: str, entries: int | None,
                       seed: int) -> int:
    import numpy as np

    from nsverify.nn import random_library

    try:
        sizes = tuple(int(v) for v in hidden.split(",") if v.strip())
    except ValueError:
        raise UsageError(f"--hidden {hidden!r} is not a comma-separated list of sizes") from None
    if not sizes or min(sizes) < 1:
        raise UsageError(f"--hidden {hidden!r}: sizes must be positive")
    task = load_task(spec_path)
    grid, ctrl = task.state_grid, task.controller_grid
    pairs = None
    if entries is not None:
        rng = np.random.default_rng(seed)
        total = grid.n_cells * ctrl.n_partitions
        picked = rng.choice(total, size=min(entries, total), replace=False)
        pairs = sorted((int(r // ctrl.n_partitions), int(r % ctrl.n_partitions)) for r in picked)
    pairs_out, nets = random_library(grid, ctrl, sizes, pairs, seed)
    lib = save_library(output, grid, ctrl, pairs_out, nets, spec_sha256=task.sha256)
    Console().print(f"wrote {len(lib)} networks ({task.n}-{'-'.join(map(str, sizes))}-{task.m}) "
                    f"to {output}; library sha256 {lib.sha256}")
    return 0
