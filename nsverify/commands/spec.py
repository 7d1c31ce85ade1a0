"""``nsverify spec check`` and ``nsverify abstract``."""

from __future__ import annotations

import resource
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from nsverify.abstraction import FiniteMDP, KernelOptions, build_mdp, save_mdp
from nsverify.commands.checker import remote
from nsverify.commands.models import record_built_model
from nsverify.commands.paths import check_outputs, file_input, file_output, spec_inputs
from nsverify.errors import UsageError
from nsverify.parallel import executor
from nsverify.report.console import make_console, warn
from nsverify.report.progress import Reporter
from nsverify.report.tables import quantity_table
from nsverify.spec import Task, load_task

__all__ = ["run_abstract", "run_spec_check", "spec_summary"]


def spec_summary(task: Task) -> Table:
    grid, ctrl = task.state_grid, task.controller_grid
    table = Table(title=f"spec {task.name}  ({task.path})", show_header=False)
    table.add_column("item")
    table.add_column("value")
    table.add_row("state space", f"n = {grid.n}, cells {list(grid.cells)} = {grid.n_cells}, "
                                 f"periodic {list(grid.periodic)}")
    table.add_row("controller space", f"m = {ctrl.m}, partitions {ctrl.n_partitions} "
                                      f"(cells {[list(r) for r in ctrl.cells]})")
    table.add_row("dynamics", f"{task.dynamics.model} {dict(task.dynamics.params)}, "
                              f"sigma {list(task.dynamics.noise_std)}"
                              + (", GP model error" if task.dynamics.gp else ""))
    table.add_row("formula", task.formula)
    table.add_row("horizon, p", f"H = {task.horizon}, p = {task.probability}")
    polarity = dict(task.labelling.polarity)
    for name, count in task.labelling.counts:
        table.add_row(f"proposition {name}", f"labels {count} cells ({polarity[name]} polarity)")
    table.add_row("letters in the labelling", str(len(task.labelling.letters)))
    table.add_row("X0", f"{len(task.x0)} cells")
    table.add_row("spec sha256", task.sha256)
    return table


def _print_warnings(console: Console, task: Task) -> None:
    for warning in task.warnings:
        warn(console, warning)


def initial_warnings(task: Task) -> list[str]:
    """Initial cells from which the task cannot be satisfied at all: the formula's DFA,
    reading the cell's sound label at step 0, is in a state from which no word is
    accepted (e.g. the cell meets an obstacle of ``G[0,H] !obs``; not of ``G[1,H] !obs``).
    The planner gives such cells V̂_0 = 0.

    >>> from nsverify.spec import load_task
    >>> from nsverify.commands.demo import default_specs_dir
    >>> initial_warnings(load_task(default_specs_dir() / "dubins.toml"))
    []
    """
    from nsverify.planning.dp import coreachable
    from nsverify.planning.product import task_dfa

    dfa = task_dfa(task)
    delta = np.asarray(dfa.delta, dtype=np.int64)
    live = coreachable(delta, dfa.accepting)
    starts = delta[dfa.initial, task.labelling.cell_letter[task.x0]]
    hit = [int(q) for q, s in zip(task.x0.tolist(), starts.tolist(), strict=True)
           if not live[s]]
    if not hit:
        return []
    share = f"all {len(hit)}" if len(hit) == len(task.x0) else f"{len(hit)} of the {len(task.x0)}"
    letter = ", ".join(sorted(task.labelling.letter(hit[0]))) or "no proposition"
    return [f"{task.path or '<spec>'}: the task cannot be satisfied from {share} initial "
            f"cells (V̂_0 = 0): the formula fails as soon as a run starts there (first such "
            f"cell {hit[0]}, box {_cell_box(task, hit[0])}, labelled {letter}); move "
            "[task].initial"]


def _cell_box(task: Task, q: int) -> str:
    lo, hi = (np.ravel(v) for v in task.state_grid.cell_bounds(q))
    return " x ".join(f"[{a:g}, {b:g}]" for a, b in zip(lo.tolist(), hi.tolist(), strict=True))


def run_spec_check(path: str) -> int:
    console = make_console()
    task = load_task(path)
    _print_warnings(console, task)
    for warning in initial_warnings(task):
        warn(console, warning)
    console.print(spec_summary(task))
    return 0


def _mdp_summary(task: Task, mdp: FiniteMDP, seconds: float, output: str | None) -> Table:
    rows = mdp.available
    lost = mdp.lost[rows]
    table = quantity_table(f"symbolic model of {task.name}")
    table.add_row("rows (cells x partitions)", f"{mdp.n_cells} x {mdp.n_partitions} = {len(rows)}")
    table.add_row("stored nonzeros", f"{mdp.nnz:,}")
    table.add_row("nonzeros per row", f"{mdp.nnz / max(int(rows.sum()), 1):.2f}")
    table.add_row("lost mass: mean / max", f"{lost.mean():.3e} / {lost.max():.3e}")
    table.add_row("  of which truncated: max", f"{(lost - mdp.outside[rows]).max():.3e}")
    table.add_row("build time (s)", f"{seconds:.3f}")
    table.add_row("time per nonzero (µs)", f"{seconds / max(mdp.nnz, 1) * 1e6:.3f}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    table.add_row("peak RSS (MiB)", f"{peak:.0f}")
    table.add_row("output", output or "(not written; pass -o model.npz)")
    return table


def run_abstract(path: str, output: str | None, truncation: float,
                 scheduler: str | None = None, workers: int = 1,
                 imitation: str | None = None, nearest: int | None = None,
                 force: bool = False) -> int:
    from nsverify.commands.imitate import alg6_partitions

    check_outputs([*spec_inputs(path), *file_input("the imitation network", imitation)],
                  file_output("-o", output), force)
    console = make_console()
    task = load_task(path)
    _print_warnings(console, task)
    options = KernelOptions(truncation=truncation)
    start = time.perf_counter()
    partitions = alg6_partitions(task, imitation, nearest, console)  # Alg. 6, else None
    total = task.state_grid.n_cells * (nearest or task.controller_grid.n_partitions)
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")
    with Reporter(console, "building Σ̂ rows", total) as bar, \
            executor(workers, scheduler) as run:
        mdp = build_mdp(task, partitions=partitions, options=options, progress=bar.advance,
                        mapper=run if scheduler or workers > 1 else None)
    seconds = time.perf_counter() - start
    if output:
        content = save_mdp(mdp, Path(output), task)
        if not remote(scheduler):  # rows computed on Dask workers are never recorded
            record_built_model(task, content, truncation, console)
    console.print(_mdp_summary(task, mdp, seconds, output))
    return 0 if np.all(np.isfinite(mdp.lost)) else 1
