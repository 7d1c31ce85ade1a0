"""``nsverify bound``: the proved interval and the Theorem 1/2 guarantee margins of a
certified library on a task -- for the DP's policy, a signed plan's (``--plan``), or the
robust policy over every pair (``--all-pairs``; without a library, the interval of that
policy run with any networks later certified into the pairs it runs, and its lower end
for the robust plan over any library holding them)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from nsverify.abstraction import require_rows_fit
from nsverify.bounds import (
    Constants,
    plan_lipschitz,
    plan_pairs,
    refinement_factor,
    round_down,
    round_up,
    theorem_constants,
)
from nsverify.checker.bounds import recompute_bound
from nsverify.checker.inputs import read_spec
from nsverify.commands.checker import verified_report
from nsverify.commands.paths import (
    check_outputs,
    file_input,
    file_output,
    library_input,
    spec_inputs,
)
from nsverify.commands.proved import add_proved, print_proved_notes, proved_table
from nsverify.errors import CertificateError, PlanError, SpecError, UsageError
from nsverify.nn import load_library
from nsverify.planning import dp_plan, initial_values, task_dfa
from nsverify.planning.dp import coreachable
from nsverify.report.console import make_console
from nsverify.report.tables import ceil_text, floor_text, quantity_table
from nsverify.spec import Task, load_task

__all__ = ["PROBABILITY_SLACK", "Runnable", "bound_block", "bound_document",
           "check_probabilities", "initial_rows", "run_bound", "runnable_networks",
           "same_grids"]

PROBABILITY_SLACK = 1e-9  # float rounding a computed probability may carry above 1

KEYS = ("eta_q", "eta_P", "L_X", "L_X_paper", "L_P", "Lambda", "B", "L", "delta_nn",
        "delta_star")




@dataclass(frozen=True)
class Runnable:
    """The networks a plan can run, as the bound needs them: per cell a Lipschitz bound
    of every one of them (``lipschitz``), the verified bounds among them (``verified``:
    cells where the plan runs a library network) and the pairs the plan selects that the
    library lacks (``missing``: ``plan --all-pairs``, trained at runtime), whose bound is
    the one every network certified into P satisfies (:func:`nsverify.bounds.box_lipschitz`)."""

    lipschitz: dict[int, Fraction]
    verified: dict[int, Fraction]
    missing: dict[int, list[int]]

    @property
    def missing_count(self) -> int:
        return sum(len(v) for v in self.missing.values())


def runnable_networks(task: Task, verified: dict[int, Fraction], policy: np.ndarray,
                      delta: np.ndarray, accepting: Iterable[int],
                      library: Iterable[tuple[int, int]], all_pairs: bool) -> Runnable:
    """What a plan with ``policy`` [H, N, Z] can run (see :class:`Runnable`): under a plan
    over the library's pairs a pair without a network is never run (the run has failed
    there); under ``all_pairs`` it is trained and run."""
    accept = list(accepting)
    live = coreachable(delta, accept)
    live[accept] = False
    have = set(library)
    pairs = {q: [p for p in parts if all_pairs or (q, p) in have]
             for q, parts in plan_pairs(policy, live).items()}
    pairs = {q: parts for q, parts in pairs.items() if parts}
    missing = {q: [p for p in parts if (q, p) not in have] for q, parts in pairs.items()}
    used = {q: verified[q] for q, parts in pairs.items()
            if q in verified and any((q, p) in have for p in parts)}
    return Runnable(plan_lipschitz(task, pairs, verified, have), used,
                    {q: parts for q, parts in missing.items() if parts})


def bound_block(task: Task, runnable: Runnable, z: int) -> dict[str, Any]:
    """The Theorem 1 summary a plan's payload records."""
    c = theorem_constants(task, runnable.lipschitz, z) if runnable.lipschitz else None
    if c is None:
        reason = "no Lipschitz bounds for the dynamics" if runnable.lipschitz else \
            "the plan runs no network"
        return {"certified": False, "reason": reason}
    return {"certified": True, "delta_nn": round_up(c.delta_nn),
            "bound_theorem1": round_up(c.bound_theorem1),
            "bound_z_free": round_up(c.bound_z_free), "vacuous": bool(c.bound_theorem1 >= 1),
            "pairs_without_network": runnable.missing_count}


def same_grids(report: Any, task: Task) -> None:
    """The library and the spec the checker read are the ones this command works with:
    the library uses the task's grids, and the spec's bytes are the task's (a file may
    have been replaced since the command's own read: only the checker's read counts)."""
    from nsverify.abstraction.mdp import grids_sha256

    if report.grids_sha256 and report.grids_sha256 != grids_sha256(task):
        raise CertificateError("the library the checker read does not use the spec's grids "
                               f"({report.grids_sha256} against {grids_sha256(task)}): was it "
                               "replaced during the run?", hint="run the command again.")
    if report.spec_sha256 and task.source_sha256 and report.spec_sha256 != task.source_sha256:
        raise CertificateError("the spec the checker read is not the one this command "
                               "loaded: was it replaced during the run?",
                               hint="run the command again.")


def check_probabilities(values: np.ndarray, what: str) -> None:
    """A probability outside [0, 1] (beyond float rounding, PROBABILITY_SLACK) in anything
    printed as a bound is a defect of nsverify: refuse to print it."""
    bad = ~np.isfinite(values) | (values < 0) | (values > 1 + PROBABILITY_SLACK)
    if np.any(bad):
        raise AssertionError(f"{what} holds {float(values[bad][0])!r}, not a probability: "
                             "a defect; no bound is printed")


def initial_rows(task: Task, values: np.ndarray, bound: Fraction) -> list[dict[str, Any]]:
    """Per initial cell: V̂_0, the guaranteed lower bound V̂_0 - bound, and its margin to p."""
    check_probabilities(values, "V̂_0")
    out = []
    for q, v in zip(task.x0.tolist(), values.tolist(), strict=True):
        low = Fraction(v) - bound
        out.append({"q": int(q), "value": float(v), "lower_bound": round_down(low),
                    "margin": round_down(low - Fraction(task.probability))})
    return out


def bound_document(task: Task, c: Constants, initial: list[dict[str, Any]] | None,
                   checked: Any, runnable: Runnable | None = None) -> dict[str, Any]:
    doc: dict[str, Any] = {k: round_up(getattr(c, k)) for k in KEYS}
    doc.update(H=c.H, Z=c.Z, n=c.n, m=c.m, worst_cell=c.worst_cell,
               cells_without_networks=c.cells_without_networks,
               pairs_without_network=0 if runnable is None else runnable.missing_count,
               bound_theorem1=round_up(c.bound_theorem1), bound_theorem2=round_up(c.bound_theorem2),
               bound_z_free=round_up(c.bound_z_free), vacuous=c.bound_theorem1 >= 1,
               vacuous_z_free=c.bound_z_free >= 1, probability=task.probability,
               checker={"certified": checked.certified, "reason": checked.reason,
                        "bound_z_free": round_up(checked.bound_z_free),
                        "agrees": checked.certified and checked.bound_z_free <= c.bound_z_free})
    if initial is not None:
        doc["initial"] = initial
    return doc


def _table(doc: dict[str, Any], target: float | None) -> Table:
    table = quantity_table("Theorem 1 / 2 guarantee (constants at the worst cell, upper bounds)")
    for key in KEYS:
        table.add_row(key, ceil_text(doc[key], 6))
    table.add_row("H", str(doc["H"]))
    table.add_row("Z", str(doc["Z"]))
    table.add_row("Theorem 1: H·Z·Δ^NN", ceil_text(doc["bound_theorem1"], 6))
    table.add_row("Theorem 2: H·Z·(Δ^NN + Δ*)", ceil_text(doc["bound_theorem2"], 6))
    table.add_row("Z-free (see nsverify.bounds): H·Δ^NN", ceil_text(doc["bound_z_free"], 6))
    table.add_row("checker's Z-free recomputation", ceil_text(doc["checker"]["bound_z_free"], 6)
                  if doc["checker"]["certified"] else doc["checker"]["reason"])
    if target is not None:
        table.add_row(f"grid refinement for bound < {target}",
                      f"divide η_q and η_P by {doc['refinement']:.3g}")
    return table


def _initial_table(doc: dict[str, Any]) -> Table:
    table = Table(title=f"guaranteed satisfaction per initial cell (p = {doc['probability']}; "
                        "DP over the pairs with verified networks)")
    for col in ("cell", "V̂_0", "V̂_0 - Theorem 1 bound", "margin to p"):
        table.add_column(col, justify="right")
    for row in doc["initial"]:
        table.add_row(str(row["q"]), f"{row['value']:.6f}", floor_text(row["lower_bound"], 6),
                      floor_text(row["margin"], 6))
    return table


@dataclass(frozen=True, eq=False)
class Planned:
    """What the bound is of: V̂_0 per initial cell, the policy, the runtime automaton
    (its table and accepting states; ``runtime``: the verified plan, None for the task's
    own automaton), whether the plan runs pairs the library lacks, and the values a
    robust plan carries (checked, not believed)."""

    values: np.ndarray
    policy: np.ndarray
    delta: np.ndarray
    accepting: list[int]
    all_pairs: bool
    runtime: Any = None
    carried: tuple[np.ndarray, np.ndarray] | None = None
    proved: Any = None  # the robust policy's proof (bound --all-pairs), made with it


def _planned(task: Task, spec: str, library: str, certificate: str, plan: str | None,
             public_key: str | None, report: Any, model: str | None,
             console: Console) -> Planned:
    """Read from a verified plan (all hashes must match), else the DP over the pairs with
    verified networks."""
    if plan is None:
        from nsverify.commands.models import symbolic_model

        mdp = symbolic_model(task, report.verified_pairs(), model, console)
        dfa = task_dfa(task)
        labels = task.labelling.cell_letter
        result = dp_plan(mdp, dfa, labels, task.horizon)
        return Planned(initial_values(result, dfa, labels, task.x0), result.policy,
                       np.asarray(dfa.delta), sorted(dfa.accepting), False)
    from nsverify.artifacts import load_public_key
    from nsverify.planning.plan import read_envelope, verify_plan

    if public_key is None:
        raise UsageError("--plan needs --public-key to verify the plan's signature")
    verified = verify_plan(read_envelope(plan), load_public_key(public_key), spec).plan
    if (verified.spec_sha256, verified.library_sha256, verified.certificate_sha256) != \
            (task.sha256, report.library_sha256, report.certificate_sha256):
        raise PlanError(f"plan check failed: {plan} was not made for the spec, library and "
                        "certificate this run checked (each is compared by the hash of what "
                        "was read and verified here)")
    return Planned(verified.start_values(task.x0), verified.policy, verified.delta,
                   sorted(verified.accepting), bool(verified.options.get("all_pairs")),
                   verified, getattr(verified, "robust", None))


def _checked(spec: str, task: Task, runnable: Runnable) -> Any:
    data = read_spec(Path(spec))
    if task.source_sha256 and data.sha256 != task.source_sha256:
        raise CertificateError(f"{spec} changed while it was read", hint="run the command again.")
    return recompute_bound(data, runnable.verified, runnable.missing)


def _check_options(library: str | None, certificate: str | None, plan: str | None,
                   target: float | None, model: str | None, all_pairs: bool,
                   pairs_out: str | None) -> None:
    """The option combinations ``bound`` accepts (a UsageError names the others)."""
    if target is not None and not target > 0:
        raise UsageError(f"--target-epsilon must be positive, got {target}")
    if (library is None) != (certificate is None):
        raise UsageError("--library and --certificate go together (the library and the "
                         "certificate the trusted checker verifies)")
    if library is None and not all_pairs:
        raise UsageError("bound needs --library and --certificate, unless --all-pairs "
                         "(the bound for any library later certified into the partitions "
                         "the robust policy uses)")
    if all_pairs and plan is not None:
        raise UsageError("--all-pairs bounds the robust policy, --plan a signed plan's "
                         "policy: pass one of them")
    if library is None and (model is not None or target is not None):
        raise UsageError("--model and --target-epsilon concern V̂_0 and Theorem 1, which "
                         "bound --all-pairs without a library does not compute")
    if pairs_out is not None and not all_pairs:
        raise UsageError("--pairs-out writes the pairs of the robust policy: add --all-pairs")


def run_bound(spec: str, library: str | None, certificate: str | None, plan: str | None,
              target: float | None, as_json: bool, workers: int = 1,
              public_key: str | None = None, model: str | None = None,
              no_cache: bool = False, all_pairs: bool = False, pairs_out: str | None = None,
              force: bool = False, scheduler: str | None = None,
              interval: bool = True) -> int:
    _check_options(library, certificate, plan, target, model, all_pairs, pairs_out)
    if not interval and (all_pairs or library is None):
        raise UsageError("--no-interval leaves nothing to report with --all-pairs or "
                         "without --library", hint="drop --no-interval")
    if pairs_out is not None:
        check_outputs([*spec_inputs(spec), *library_input(library),
                       *file_input("the certificate", certificate),
                       *file_input("the model", model)],
                      file_output("--pairs-out", pairs_out), force)
    task = load_task(spec)
    console = make_console(stderr=as_json)  # --json keeps stdout for the JSON alone
    if library is None:
        return _bound_without_library(task, spec, as_json, pairs_out, console)
    assert certificate is not None  # _check_options
    if model is None and plan is None:
        require_rows_fit(task)
    report = _library_report(task, spec, library, certificate, workers, no_cache, console,
                             scheduler)
    if report is None:
        return 1
    on = (workers, scheduler)  # where the IMDP's rows are built (identical either way)
    planned = _robust_planned(task, spec, certificate, report, model, console, on) if \
        all_pairs else _planned(task, spec, library, certificate, plan, public_key, report,
                                model, console)
    runnable = runnable_networks(task, report.lipschitz, planned.policy, planned.delta,
                                 planned.accepting, report.pairs(), planned.all_pairs)
    constants = theorem_constants(task, runnable.lipschitz, task_dfa(task).n_states) \
        if runnable.lipschitz else None
    if constants is None:
        console.print("the dynamics has no declared Lipschitz bounds (user model without "
                      "lipschitz()), or the plan runs no network, so the bound cannot be "
                      "certified")
        return 1
    doc = bound_document(task, constants,
                         initial_rows(task, planned.values, constants.bound_theorem1),
                         _checked(spec, task, runnable), runnable)
    doc["policy"] = "robust" if all_pairs else "plan" if plan is not None else "dp"
    if target is not None:
        doc["refinement"] = refinement_factor(constants, target)
    if not interval:
        return _theorem_only(console, doc, target, constants, runnable, as_json)
    proved = planned.proved or _proved(task, spec, certificate, report, planned, console, on)
    add_proved(doc, proved)
    if all_pairs:
        _pairs_used(task, doc, proved, pairs_out)
    if as_json:
        print(json.dumps(doc, sort_keys=True))
        return 1 if proved.failed else 0
    _print(console, doc, target, constants, runnable)
    console.print(proved_table(doc))
    print_proved_notes(console, proved)
    if all_pairs:
        _print_pairs(console, doc, pairs_out)
    return 1 if proved.failed else 0


def _theorem_only(console: Console, doc: dict[str, Any], target: float | None,
                  constants: Constants, runnable: Runnable, as_json: bool) -> int:
    """``--no-interval``: the Theorem 1/2 report alone (in JSON ``imdp`` is null and every
    initial cell's ``sound_lower`` / ``sound_upper`` too: nothing is proved about them)."""
    doc["imdp"] = None
    for row in doc.get("initial", []):
        row["sound_lower"] = row["sound_upper"] = None
    if not doc["checker"]["agrees"]:  # Theorem 1 is then the only guarantee: it must check
        console.print(f"the trusted checker does not confirm the Theorem 1 bound "
                      f"({doc['checker']['reason'] or 'its Z-free bound is larger'}); no "
                      "guaranteed bound is claimed")
        return 1
    if as_json:
        print(json.dumps(doc, sort_keys=True))
    else:
        _print(console, doc, target, constants, runnable)
        console.print("the proved interval was not computed (--no-interval)")
    return 0


def _library_report(task: Task, spec: str, library: str, certificate: str, workers: int,
                    no_cache: bool, console: Console, scheduler: str | None = None) -> Any:
    """The checker's report on the library's certificate (None, with the reasons
    printed, when it does not verify)."""
    load_library(library, task.state_grid, task.controller_grid)  # a clear error first
    report = verified_report(certificate, library, spec, workers,
                             mode="refresh" if no_cache else "use", console=console,
                             scheduler=scheduler)
    same_grids(report, task)
    if report.verified:
        return report
    for line in report.failures()[:10]:
        console.print(f"rejected: {line}")
    console.print("the certificate does not verify, so no bound is certified")
    return None


def _prove_robust(task: Task, spec: str, certificate: str | None, report: Any,
                  console: Console, on: tuple[int, str | None] = (1, None)) -> Any:
    """The robust policy over every pair and its proof (a pair without a network: any
    network certified into P); a model without mean boxes cannot have one."""
    from nsverify.commands.proved import prove

    with console.status("robust plan on the IMDP over every pair, then the checker"):
        proved = prove(task, spec, certificate, report, all_pairs=True, workers=on[0],
                       scheduler=on[1])
    if not proved.certifiable:
        raise SpecError(f"no bound over all pairs: {proved.problems[0]}",
                        hint="bound without --all-pairs reports Theorem 1 for this model.")
    return proved


def _robust_planned(task: Task, spec: str, certificate: str, report: Any, model: str | None,
                    console: Console, on: tuple[int, str | None]) -> Planned:
    """The robust policy over every pair, with V̂_0 of it on the point model over every
    pair (centre controllers where the library has no network, as plan --all-pairs)."""
    from nsverify.commands.models import symbolic_model
    from nsverify.planning.dp import policy_values

    proved = _prove_robust(task, spec, certificate, report, console, on)
    dfa, labels = task_dfa(task), task.labelling.cell_letter
    policy = proved.producer.policy
    values = policy_values(symbolic_model(task, None, model, console), dfa, labels, policy,
                           task.horizon)
    start = np.asarray(dfa.delta)[dfa.initial, labels[task.x0]]
    return Planned(values[task.x0, start], policy, np.asarray(dfa.delta),
                   sorted(dfa.accepting), True, proved=proved)


def _bound_without_library(task: Task, spec: str, as_json: bool, pairs_out: str | None,
                           console: Console) -> int:
    """``bound --all-pairs`` alone: the proved interval of the robust policy when every
    pair is any network certified into P (no certificate: Theorem 1 is not computed)."""
    proved = _prove_robust(task, spec, None, None, console)
    doc: dict[str, Any] = {
        "policy": "robust", "all_pairs": True, "library": None, "H": task.horizon,
        "Z": task_dfa(task).n_states, "n": task.n, "m": task.m,
        "probability": task.probability, "bound_theorem1": None, "vacuous": None,
        "initial": [{"q": int(q), "value": None} for q in task.x0.tolist()]}
    add_proved(doc, proved)
    _pairs_used(task, doc, proved, pairs_out)
    if as_json:
        print(json.dumps(doc, sort_keys=True))
        return 1 if proved.failed else 0
    console.print(proved_table(doc))
    print_proved_notes(console, proved)
    console.print("no library: V̂_0 and Theorem 1 are not computed (they need the "
                  "certified networks); the interval holds for this policy run with any "
                  "networks certified into the pairs it runs, and its lower end for the "
                  "robust plan over any library holding a verified network for each")
    _print_pairs(console, doc, pairs_out)
    return 1 if proved.failed else 0


def _pairs_used(task: Task, doc: dict[str, Any], proved: Any, pairs_out: str | None) -> None:
    """``pairs_used`` in the document, and the pairs written to ``pairs_out``."""
    from nsverify.artifacts import canonical_json, write_atomic
    from nsverify.commands.proved import policy_pairs

    pairs = policy_pairs(task, proved.producer.policy)
    doc["pairs_used"] = len(pairs)
    if pairs_out is not None and proved.verified:
        write_atomic(pairs_out, canonical_json([list(p) for p in pairs]))
        doc["pairs_out"] = pairs_out


def _print_pairs(console: Console, doc: dict[str, Any], pairs_out: str | None) -> None:
    where = f", written to {pairs_out}" if doc.get("pairs_out") else \
        " (not written: nothing is proved)" if pairs_out else ""
    console.print(f"the robust policy runs {doc['pairs_used']:,} (q, P) pairs{where}")


def _proved(task: Task, spec: str, certificate: str, report: Any, planned: Planned,
            console: Console, on: tuple[int, str | None]) -> Any:
    """The proved interval of the plan's own policy (nsverify.commands.proved)."""
    from nsverify.commands.proved import prove

    with console.status("proving the interval bound (IMDP: producer, then the checker)"):
        return prove(task, spec, certificate, report, policy=planned.policy,
                     runtime=planned.runtime, all_pairs=planned.all_pairs,
                     claimed=planned.carried, workers=on[0], scheduler=on[1])


def _print(console: Console, doc: dict[str, Any], target: float | None, constants: Constants,
           runnable: Runnable) -> None:
    console.print(_table(doc, target))
    console.print(_initial_table(doc))
    if doc["vacuous"]:
        console.print(f"The Theorem 1 bound {doc['bound_theorem1']:.3g} is vacuous (>= 1): it "
                      "certifies nothing about the true satisfaction probability.")
    if runnable.missing:
        console.print(f"{runnable.missing_count} pairs the plan selects have no network yet "
                      "(plan --all-pairs): their Lipschitz bound is sup ||K'||_F over P, which "
                      "every network certified into P later satisfies.")
    if constants.cells_without_networks:
        console.print(f"{constants.cells_without_networks} cells have no network the plan can "
                      "run; the bound covers runs that stay in cells with networks (a run "
                      "that enters another fails, as V̂ = 0 there says).")
