"""``nsverify keygen``, ``plan``, ``verify-plan`` and ``simulate``."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from rich.console import Console
from rich.table import Table

from nsverify.abstraction import build_mdp, require_rows_fit
from nsverify.artifacts import keygen, load_public_key, load_signer, sha256_hex
from nsverify.bounds import theorem_constants
from nsverify.commands.checker import verified_report
from nsverify.commands.paths import (
    check_outputs,
    file_input,
    file_output,
    library_input,
    spec_inputs,
)
from nsverify.errors import PlanError, UsageError
from nsverify.nn import load_library
from nsverify.planning import dp_plan, initial_values, task_dfa
from nsverify.planning.plan import Plan, build_payload, read_envelope, verify_plan, write_plan
from nsverify.planning.runtime import ComposedPlanner
from nsverify.planning.simulate import clopper_pearson, simulate
from nsverify.report.tables import quantity_table
from nsverify.spec import Task, load_task

__all__ = ["run_keygen", "run_plan", "run_simulate", "run_verify_plan"]

T = TypeVar("T")


def _stage(console: Console, timings: list[tuple[str, float]], name: str,
           work: Callable[[], T]) -> T:
    start = time.perf_counter()
    with console.status(name):
        result = work()
    timings.append((name, time.perf_counter() - start))
    return result


def run_keygen(output: str, force: bool = False) -> int:
    check_outputs([], [*file_output("-o", output, key=True),
                       *file_output("-o (public key)", f"{output}.pub", key=True)], force)
    private, public = keygen(output, overwrite=force)
    Console().print(f"private key {private} (mode 0600), public key {public}")
    return 0


def _verified_pairs(certificate: str, library: str, spec: str, workers: int,
                    console: Console) -> tuple[dict[int, list[int]], Any] | None:
    report = verified_report(certificate, library, spec, workers)
    if not report.verified:
        for line in report.failures()[:10]:
            console.print(f"rejected: {line}", markup=False, highlight=False)
        return None
    return report.verified_pairs(), report


def _bound_summary(task: Task, report: Any, z: int) -> dict[str, Any]:
    c = theorem_constants(task, report.lipschitz, z)
    if c is None:
        return {"certified": False, "reason": "no Lipschitz bounds for the dynamics"}
    return {"certified": True, "delta_nn": float(c.delta_nn),
            "bound_theorem1": float(c.bound_theorem1), "bound_z_free": float(c.bound_z_free),
            "vacuous": bool(c.bound_theorem1 >= 1)}


def _plan_inputs(task: Task, pairs: dict[int, list[int]], console: Console,
                 timings: list[tuple[str, float]]) -> tuple[Any, Any, Any]:
    mdp = _stage(console, timings, "build Σ̂", lambda: build_mdp(task, partitions=pairs))
    dfa = _stage(console, timings, "compile DFA", lambda: task_dfa(task))
    labels = task.labelling.cell_letter
    result = _stage(console, timings, "dynamic programming",
                    lambda: dp_plan(mdp, dfa, labels, task.horizon))
    return dfa, labels, result


def run_plan(spec: str, library: str, certificate: str, key: str, output: str,
             workers: int) -> int:
    check_outputs([*spec_inputs(spec), *library_input(library),
                   *file_input("the certificate", certificate),
                   *file_input("the private key", key)], file_output("-o", output))
    console = Console()
    timings: list[tuple[str, float]] = []
    task = load_task(spec)
    require_rows_fit(task)
    lib = load_library(library, task.state_grid, task.controller_grid)
    signer = load_signer(key)
    verified = _stage(console, timings, "check certificate (exact)",
                      lambda: _verified_pairs(certificate, library, spec, workers, console))
    if verified is None:
        console.print("refusing to plan: the library's certificate does not verify")
        return 1
    pairs, report = verified
    dfa, labels, result = _plan_inputs(task, pairs, console, timings)
    hashes = {"spec_sha256": task.sha256, "library_sha256": lib.sha256,
              "certificate_sha256": sha256_hex(Path(certificate).read_bytes())}
    bound = _bound_summary(task, report, dfa.n_states)
    payload = build_payload(dfa, labels, task.horizon, result, hashes, bound,
                            {"horizon": task.horizon, "workers": workers})
    _stage(console, timings, "sign and write", lambda: write_plan(output, payload, signer))
    console.print(_value_table(task, initial_values(result, dfa, labels, task.x0)))
    console.print(_timing_table(timings, output))
    return 0


def _value_table(task: Task, values: np.ndarray) -> Table:
    table = Table(title=f"planned satisfaction V̂_0 at the initial cells (p = {task.probability})")
    table.add_column("cell", justify="right")
    table.add_column("V̂_0", justify="right")
    for q, v in zip(task.x0.tolist(), values.tolist(), strict=True):
        table.add_row(str(q), f"{v:.6f}")
    return table


def _timing_table(timings: list[tuple[str, float]], output: str) -> Table:
    table = Table(title=f"plan written to {output}")
    table.add_column("stage")
    table.add_column("seconds", justify="right")
    for name, seconds in timings:
        table.add_row(name, f"{seconds:.3f}")
    return table


def _recheck(plan: Plan, spec: str, library: str, certificate: str, workers: int) -> str:
    console = Console()
    task = load_task(spec)
    verified = _verified_pairs(certificate, library, spec, workers, console)
    if verified is None:
        raise PlanError("recheck failed: the certificate no longer verifies")
    _, _, result = _plan_inputs(task, verified[0], console, [])
    if not np.array_equal(result.policy, plan.policy):
        raise PlanError("recheck failed: the re-run DP gives a different policy Γ")
    if not np.array_equal(result.values.view(np.uint64), plan.values.view(np.uint64)):
        raise PlanError("recheck failed: the re-run DP gives different values V̂_0")
    return "re-run DP matches Γ and V̂_0 bit for bit"


def run_verify_plan(plan_path: str, public_key: str, spec: str | None, library: str | None,
                    certificate: str | None, recheck: bool, workers: int) -> int:
    console = Console()
    key = load_public_key(public_key)
    envelope = read_envelope(plan_path)
    if recheck and not (spec and library and certificate):
        raise UsageError("--recheck needs --spec, --library and --certificate")
    try:
        verified = verify_plan(envelope, key, spec, library, certificate)
        extra = _recheck(verified.plan, spec, library, certificate, workers) if recheck and \
            spec and library and certificate else None
    except PlanError as exc:
        console.print(f"REJECTED: {exc.message}", markup=False, highlight=False)
        return 1
    console.print(f"VERIFIED: {', '.join(verified.checked)}" + (f"; {extra}" if extra else ""),
                  markup=False, highlight=False)
    return 0


def run_simulate(plan_path: str, library: str, spec: str, public_key: str, episodes: int,
                 seed: int, plot: str | None, value_plot: str | None) -> int:
    if episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {episodes}")
    check_outputs([*file_input("the plan", plan_path), *library_input(library),
                   *spec_inputs(spec), *file_input("the public key", public_key)],
                  [*file_output("--plot", plot), *file_output("--value-plot", value_plot)])
    console = Console()
    task = load_task(spec)
    try:
        verified = verify_plan(read_envelope(plan_path), load_public_key(public_key), spec,
                               library)
    except PlanError as exc:
        console.print(f"refusing to run an unverified plan: {exc.message}", markup=False)
        return 1
    runtime = ComposedPlanner(verified, load_library(library, task.state_grid,
                                                     task.controller_grid), task.state_grid)
    plan = verified.plan
    sim = simulate(task, runtime, episodes, seed)
    wins = int(sim.success.sum())
    low, high = clopper_pearson(wins, episodes)
    planned = plan.start_values(task.x0)
    bound = plan.bound.get("bound_theorem1") if plan.bound.get("certified") else None
    table = quantity_table(
        f"closed-loop simulation of {task.name} ({episodes} runs, seed {seed})")
    table.add_row("empirical satisfaction", f"{wins / episodes:.4f}")
    table.add_row("Clopper-Pearson 95%", f"[{low:.4f}, {high:.4f}]")
    table.add_row("min V̂_0 over initial cells", f"{planned.min():.4f}")
    table.add_row("min V̂_0 - Theorem 1 bound",
                  f"{planned.min() - bound:.4g}" if bound is not None else "not certified")
    console.print(table)
    if plot:
        from nsverify.report.plots import plot_trajectories

        plot_trajectories(task, sim.trajectories, sim.success, plot,
                          f"{task.name}: {wins}/{episodes} runs satisfy the task")
        console.print(f"trajectories plotted to {plot}")
    if value_plot:
        from nsverify.report.plots import plot_values

        plot_values(task, plan.start_values(np.arange(len(plan.labels))), value_plot)
        console.print(f"values plotted to {value_plot}")
    return 0
