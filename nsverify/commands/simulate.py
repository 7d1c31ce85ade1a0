"""``nsverify simulate``: closed-loop Monte Carlo of a verified plan, with runtime transfer.

With ``--transfer`` (Alg. 5), a pair the plan selects but the library lacks (a plan made
with ``plan --all-pairs``) is trained on the fly from its nearest trained network,
projected and certified, and verified again by the trusted checker before it runs; at
the end the new networks are written, with the old ones unchanged, into a new library
version with its certificate (``--transfer-out``; the input library is never modified),
built beside its place and swapped in (:func:`~nsverify.artifacts.files.replace_folder`).
An existing output is refused unless ``--force``.

With ``--certificate`` (the plan's certificate), the trusted checker derives the proved
interval of the plan's own policy (:func:`nsverify.commands.proved.prove`; a robust
plan's carried values are the claims it checks) before the runs, and the table prints
it beside the Clopper-Pearson interval: the smallest lower and the largest upper bound
over the runs' start cells.  A simulated rate whose 99% Clopper-Pearson interval lies
outside that interval is reported as a DEFECT of the model or the code (exit status 1),
never as a normal outcome.  Without ``--certificate`` no proved number is printed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np
from rich.console import Console

from nsverify.artifacts import load_public_key, replace_folder, write_atomic
from nsverify.commands.paths import (
    LIBRARY_FILES,
    check_outputs,
    file_input,
    file_output,
    folder_output,
    library_input,
    spec_inputs,
)
from nsverify.commands.proved import print_proved_notes
from nsverify.errors import CertificateError, PlanError, UsageError
from nsverify.nn import Library, load_library
from nsverify.planning.plan import Plan, read_envelope, verify_plan
from nsverify.planning.runtime import ComposedPlanner, ControlRefused
from nsverify.planning.simulate import Simulation, clopper_pearson, failure_causes, simulate
from nsverify.report.console import make_console, styled, warn
from nsverify.report.progress import Reporter
from nsverify.report.tables import REMINDER, ceil_text, floor_text, quantity_table, warn_below_p
from nsverify.spec import Task, load_task

__all__ = ["run_simulate"]


@dataclass(frozen=True)
class Comparison:
    """The proved interval of the runs' start cells (the trusted checker's: the smallest
    lower and the largest upper bound over them) beside the simulated rate's 99%
    Clopper-Pearson interval; ``defect``: the rate lies outside the proved interval
    beyond that interval -- a defect of the model or the code, never a normal outcome."""

    lower: float
    upper: float
    low99: float
    high99: float

    @property
    def defect(self) -> bool:
        return self.high99 < self.lower or self.low99 > self.upper


def _compare(proved: Any, sim: Simulation) -> Comparison | None:
    """None when nothing is proved (no --certificate, or a model without mean boxes)."""
    if proved is None or not proved.verified:
        return None
    found = [proved.of(int(q)) for q in np.unique(sim.start_cells)]
    if any(b is None for b in found):
        return None
    low, high = clopper_pearson(int(sim.success.sum()), len(sim.success), 0.99)
    return Comparison(min(b.lower for b in found), max(b.upper for b in found), low, high)


def _summary(task: Task, plan: Plan, sim: Simulation, seed: int,
             compared: Comparison | None = None) -> tuple[Any, float, float]:
    episodes = len(sim.success)
    wins = int(sim.success.sum())
    low, high = clopper_pearson(wins, episodes)
    planned = plan.start_values(sim.start_cells)
    bound = plan.bound.get("bound_theorem1") if plan.bound.get("certified") else None
    table = quantity_table(f"closed-loop simulation of {task.name} ({episodes} runs, seed "
                           f"{seed}, true kernel)")
    table.add_row("empirical satisfaction", f"{wins / episodes:.4f}")
    table.add_row("Clopper-Pearson 95% interval", f"[{low:.4f}, {high:.4f}]")
    if compared is not None:
        table.add_row("proved interval over the runs' start cells (trusted checker)",
                      f"[{floor_text(compared.lower, 6)}, {ceil_text(compared.upper, 6)}]")
        table.add_row("Clopper-Pearson 99% interval",
                      f"[{compared.low99:.4f}, {compared.high99:.4f}]")
    table.add_row("V̂_0 averaged over the runs' start cells", f"{planned.mean():.4f}")
    table.add_row("smallest V̂_0 over the initial cells", f"{plan.start_values(task.x0).min():.4f}")
    table.add_row("Theorem 1 bound H·Z·Δ^NN (as the signed plan records it)",
                  "not certified" if bound is None else
                  ceil_text(bound) + (" (vacuous)" if bound >= 1 else ""))
    table.add_row("guaranteed lower bound min V̂_0 - bound", "-" if bound is None or bound >= 1
                  else floor_text(Fraction(float(plan.start_values(task.x0).min()))
                                  - Fraction(bound)))
    return table, float(planned.mean()), high


def _plots(task: Task, plan: Plan, sim: Simulation, plot: str | None, value_plot: str | None,
           console: Console) -> None:
    if plot:
        from nsverify.report.plots import plot_trajectories

        wins = int(sim.success.sum())
        plot_trajectories(task, sim.trajectories, sim.success, plot,
                          f"{task.name}: {wins}/{len(sim.success)} runs satisfy the task")
        console.print(f"trajectories plotted to {plot}")
    if value_plot:
        from nsverify.report.plots import plot_values

        plot_values(task, plan.start_values(np.arange(len(plan.labels))), value_plot)
        console.print(f"values plotted to {value_plot}")


def _transfer(library: Library, task: Task, episodes: int) -> Any:
    from nsverify.training.transfer import RuntimeTransfer

    return RuntimeTransfer(library, task, episodes)


def _write_transfer(session: Any, output: str, certificate: str | None,
                    console: Console) -> None:
    """Write the new library version once the trusted checker confirmed its whole
    certificate (the reused entries too); else raise Rejected (nothing is written)."""
    from nsverify.commands.confirm import confirm, unconfirmed_table

    for result, reason in session.failed:
        warn(console, f"transfer of NN_(q={result.q}, P={result.p}) failed: {reason}")
    if not session.added:
        console.print("transfer: the plan needed no network the library lacks")
        return
    with replace_folder(output) as stage:
        lib = session.write(stage, certificate)
        records = json.loads((stage / "certificate.json").read_text("utf-8"))["entries"]
        checked = confirm(stage / "certificate.json", stage, records, 1, console)
        if checked.unconfirmed or checked.confirmed != len(records):
            console.print(unconfirmed_table(checked.unconfirmed))
            raise Rejected(f"the trusted checker confirmed {checked.confirmed} of the "
                           f"{len(records)} entries of the new library version's certificate")
    console.print(f"transfer: {len(session.added)} networks trained, certified and verified "
                  f"in {session.seconds:.2f} s; new library version {output} (sha256 "
                  f"{lib.sha256}) with its certificate, confirmed by the trusted checker")


class Rejected(Exception):
    """The new library version did not pass the trusted checker (nothing is written)."""


def _summary_json(task: Task, plan: Plan, sim: Simulation, seed: int,
                  compared: Comparison | None, causes: dict[str, int]) -> bytes:
    from nsverify.artifacts import canonical_json

    wins = int(sim.success.sum())
    low, high = clopper_pearson(wins, len(sim.success))
    bound = plan.bound.get("bound_theorem1") if plan.bound.get("certified") else None
    return canonical_json({
        "task": task.name, "runs": len(sim.success), "seed": seed, "successes": wins,
        "rate": wins / len(sim.success), "clopper_pearson_95": [low, high],
        "value_min": float(plan.start_values(task.x0).min()),
        "value_mean_over_runs": float(plan.start_values(sim.start_cells).mean()),
        "bound_theorem1": bound, "robust": plan.robust is not None,
        "sound_lower": None if compared is None else compared.lower,
        "sound_upper": None if compared is None else compared.upper,
        "clopper_pearson_99": None if compared is None else [compared.low99,
                                                             compared.high99],
        "defect": None if compared is None else compared.defect, "failures": causes})


def run_simulate(plan_path: str, library: str, spec: str, public_key: str, episodes: int,
                 seed: int, plot: str | None, value_plot: str | None, transfer: bool = False,
                 transfer_out: str | None = None, transfer_episodes: int = 80,
                 certificate: str | None = None, summary: str | None = None,
                 force: bool = False) -> int:
    if episodes < 1 or transfer_episodes < 1:
        raise UsageError(f"--episodes and --transfer-episodes must be at least 1, got "
                         f"{episodes} and {transfer_episodes}")
    if transfer and transfer_out is None:
        transfer_out = f"{str(library).rstrip('/')}-transfer"
    check_outputs([*file_input("the plan", plan_path), *library_input(library),
                   *spec_inputs(spec), *file_input("the public key", public_key),
                   *file_input("the certificate", certificate)],
                  [*file_output("--plot", plot), *file_output("--value-plot", value_plot),
                   *file_output("--summary", summary),
                   *folder_output("--transfer-out", transfer_out if transfer else None,
                                  (*LIBRARY_FILES, "certificate.json"))], force)
    console = make_console()
    task = load_task(spec)
    try:
        verified = verify_plan(read_envelope(plan_path), load_public_key(public_key), spec,
                               library)
        if verified.plan.spec_sha256 != task.sha256:
            raise PlanError(f"spec hash check failed: {spec} changed while it was read")
    except PlanError as exc:
        console.print(f"refusing to run an unverified plan: {exc.message}")
        return 1
    lib = load_library(library, task.state_grid, task.controller_grid)
    if transfer and certificate is not None:
        from nsverify.training.transfer import reusable_entries

        reusable_entries(certificate, lib)  # a wrong certificate is refused before the runs
    proved = None if certificate is None else _prove(task, spec, library, certificate,
                                                     verified.plan, console)
    if certificate is not None and (proved is None or proved.failed):
        return 1  # the certificate or the interval's check failed (_prove said why)
    session = _transfer(lib, task, transfer_episodes) if transfer else None
    runtime = ComposedPlanner(verified, lib, task.state_grid, session)
    try:
        with Reporter(console, "simulating steps", verified.plan.horizon) as bar:
            sim = simulate(task, runtime, episodes, seed, progress=bar.advance)
    except ControlRefused as exc:  # a network's float64 output is not provably certified
        console.print(exc.message)
        return 1
    compared = _compare(proved, sim)
    table, mean_value, high = _summary(task, verified.plan, sim, seed, compared)
    causes = failure_causes(task, runtime, sim)
    for cause, count in causes.items():
        table.add_row(f"failed runs: {cause}", str(count))
    console.print(table)
    _print_comparison(console, proved, compared)
    warn_below_p(console, verified.plan.start_values(task.x0).tolist(), task.probability)
    if high < mean_value:
        warn(console, f"the simulated rate is below V̂_0 ({mean_value:.4f}) beyond its "
                      "interval: the abstraction is optimistic here (coarse cells for the "
                      "noise, or networks far from their centre controllers)")
    console.print(REMINDER)
    if session is not None and transfer_out is not None:
        try:
            _write_transfer(session, transfer_out, certificate, console)
        except Rejected as exc:
            console.print(f"{exc}; the new library version is not written")
            return 1
    _plots(task, verified.plan, sim, plot, value_plot, console)
    if summary:
        write_atomic(summary, _summary_json(task, verified.plan, sim, seed, compared, causes))
    return 1 if compared is not None and compared.defect else 0


def _prove(task: Task, spec: str, library: str, certificate: str, plan: Plan,
           console: Console) -> Any:
    """The proved interval of the plan's own policy, by the trusted checker (a robust
    plan's carried values are the claims it checks): the certificate is checked exactly
    (or its verdicts taken from this user's trust cache) and must be the plan's (None,
    with the reasons printed, when it does not verify; a failed check of the interval
    is printed too)."""
    from nsverify.commands.bound import same_grids
    from nsverify.commands.checker import verified_report
    from nsverify.commands.proved import prove

    report = verified_report(certificate, library, spec, 1, mode="use", console=console)
    same_grids(report, task)
    if report.certificate_sha256 != plan.certificate_sha256:
        raise CertificateError(f"{certificate} is not the certificate the plan was made with "
                               f"(sha256 {report.certificate_sha256}, the plan's "
                               f"{plan.certificate_sha256})",
                               hint="pass the plan's certificate (LIB/certificate.json).")
    if not report.verified:
        for line in report.failures()[:10]:
            console.print(f"rejected: {line}")
        console.print("the certificate does not verify, so no interval is proved")
        return None
    with console.status("proving the plan's interval bound (IMDP, then the checker)"):
        proved = prove(task, spec, certificate, report, policy=plan.policy, runtime=plan,
                       all_pairs=bool(plan.options.get("all_pairs")), claimed=plan.robust)
    if proved.failed:
        print_proved_notes(console, proved)
    return proved


def _print_comparison(console: Console, proved: Any, compared: Comparison | None) -> None:
    """The proved interval beside the simulated rate; a rate outside it beyond its 99%
    interval is a DEFECT (red), never a normal outcome."""
    if proved is None:
        console.print("no proved interval printed: pass --certificate (the plan's) to have "
                      "the trusted checker derive it")
        return
    if compared is None:
        print_proved_notes(console, proved)
        return
    if compared.defect:
        console.print(styled("DEFECT", "bold red", (
            f": the simulated rate's 99% Clopper-Pearson interval [{compared.low99:.4f}, "
            f"{compared.high99:.4f}] lies outside the proved interval "
            f"[{floor_text(compared.lower, 6)}, {ceil_text(compared.upper, 6)}] of its start "
            "cells: a defect of the model or the code (the abstraction, the checker, the "
            "runtime or the simulator), not a normal outcome; please report it")))
    else:
        console.print(f"the simulated rate is consistent with the proved interval "
                      f"[{floor_text(compared.lower, 6)}, {ceil_text(compared.upper, 6)}] "
                      "(its 99% Clopper-Pearson interval meets it)")
