"""Study 1 (issues 12 and 22): imitation-learned networks vs the neurosymbolic planner on
the Dubins reach-avoid workspace (specs/dubins.toml, "F[0,40] goal & G[0,40] !obs").

1. Expert data: ``nsverify expert``'s controller (DP on the state grid refined 2 x 2 x 1,
   ties broken by least energy), 400 runs from uniform points of X0 on the true kernel;
   the satisfying runs are the demonstrations.
2. Imitation: networks of 2x10, 2x64 and 3x128 hidden ReLU neurons (300 epochs, Adam).
3. Falsification (nominal model, so each counterexample is concrete): random restarts
   plus a (1+1)-ES local search over X0 for states whose run enters an obstacle or
   leaves X, at most ``--budget`` seconds per network (up to 8 X0 cells with one).
4. The neurosymbolic planner: ``train --pairs used`` (Alg. 4 over the full Σ̂) and
   ``plan``; and for each I of ``--nearest`` (default 25, the paper's):
   ``train --pairs used --imitation NET(2x64) --nearest I`` (Alg. 4 over the Alg. 6
   rows), ``abstract --imitation --nearest I``, ``plan --model``.  All plan over the
   verified networks and run with the runtime of Alg. 5 (``ComposedPlanner`` with
   runtime transfer for any pair the plan selects that the library lacks).
5. From the falsifying states: 100 noisy runs each (true kernel, the same states and
   seed for every controller) for the planner, the network and the expert, empirical
   satisfaction with 95% Clopper-Pearson intervals, V̂_0 of the plan at those cells, and
   a figure (planner above, imitation network below, per architecture).
6. Issue 22 (why Alg. 6 does worse from those states): for I in ``--nearest`` (rows
   selected by the 2x64 network, and by the 3x128 one) and I = M = 240 (the full Σ̂),
   the DP over the rows alone (no library): V̂_0 at the falsifying cells, 100 runs of
   its policy with each partition's centre controller u = ct(P) [x; 1] (what Σ̂ assumes;
   no training), and at how many of those cells the full Σ̂'s first choice Γ̂_0 is among
   the I partitions kept.

Writes benchmarks/results/study1.md/.json/.png and study1_nearest.md/.json.

Run:  python benchmarks/study1.py [--budget 60] [--workers 2] [--nearest 25,50,100]
      [--quick]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from harness import RESULTS, emit

from nsverify.abstraction import build_mdp
from nsverify.abstraction.datadriven import nearest_partitions
from nsverify.artifacts import load_public_key
from nsverify.cli import main as cli
from nsverify.geometry import StateGrid, kappa
from nsverify.nn import ReluNetwork, load_library
from nsverify.nn.onnx_io import export_onnx
from nsverify.planning import dp_plan, label_successors, task_dfa
from nsverify.planning.dp import DPResult
from nsverify.planning.falsify import (
    FalsifyOptions,
    NetworkController,
    Runs,
    falsify,
    rollouts,
    x0_sampler,
)
from nsverify.planning.plan import read_envelope, verify_plan
from nsverify.planning.runtime import ComposedPlanner
from nsverify.planning.simulate import clopper_pearson
from nsverify.report.study import Panel, plot_panels
from nsverify.spec import load_task
from nsverify.spec.model import Task
from nsverify.training.expert import Expert, ExpertRuns, expert_policy, expert_runs
from nsverify.training.imitation import ImitationOptions, imitate
from nsverify.training.trajectories import save_trajectories
from nsverify.training.transfer import RuntimeTransfer

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "dubins.toml"
ARCHS = ((10, 10), (64, 64), (128, 128, 128))
SAFETY = "G[0,40] !obs"
REPEATS = 100
SEED = 11  # the noise of every controller's runs from the falsifying states
PAPER = "2x64"  # the imitation network of the Alg. 6 planners (the paper's configuration)


@dataclass(frozen=True, eq=False)
class ExpertController:
    """The expert (:mod:`nsverify.training.expert`) as a closed-loop controller."""

    expert: Expert

    def _cells(self, x: np.ndarray) -> np.ndarray:
        return self.expert.task.state_grid.abs(x)  # type: ignore[no-any-return]

    def start(self, x: np.ndarray) -> np.ndarray:
        return self.expert.succ[self.expert.initial, self._cells(x)]  # type: ignore[no-any-return]

    def control(self, x: np.ndarray, s: np.ndarray, k: int) -> np.ndarray:
        return self.expert.inputs(x, self._cells(x), s, k)

    def advance(self, s: np.ndarray, x_next: np.ndarray) -> np.ndarray:
        return self.expert.succ[s, self._cells(x_next)]  # type: ignore[no-any-return]

    def accepting(self, s: np.ndarray) -> np.ndarray:
        return self.expert.accepting[s]  # type: ignore[no-any-return]


@dataclass(frozen=True, eq=False)
class CentrePlanner:
    """Γ̂ of a DP over Σ̂'s rows alone, applying each selected partition's centre
    controller u = ct(P) [x; 1] (what Σ̂ assumes) instead of a trained network: no
    library, no certificate, nothing proved -- it separates the abstraction from Alg. 4."""

    grid: StateGrid
    centres: np.ndarray  # [M, m, n+1]
    policy: np.ndarray  # [H, N, Z]
    succ: np.ndarray  # [Z, N]
    initial: int
    final: np.ndarray  # [Z] bool

    def start(self, x: np.ndarray) -> np.ndarray:
        return self.succ[self.initial, self.grid.abs(x)]  # type: ignore[no-any-return]

    def control(self, x: np.ndarray, s: np.ndarray, k: int) -> np.ndarray:
        return kappa(x, self.centres[self.policy[k, self.grid.abs(x), s]])

    def advance(self, s: np.ndarray, x_next: np.ndarray) -> np.ndarray:
        return self.succ[s, self.grid.abs(x_next)]  # type: ignore[no-any-return]

    def accepting(self, s: np.ndarray) -> np.ndarray:
        return self.final[s]  # type: ignore[no-any-return]


@dataclass(frozen=True)
class Model:
    """The DP over Σ̂'s rows for one I (I = M: every row) of one Alg. 6 network."""

    reference: str  # the imitation network that selects the rows ("-": every row)
    count: int
    parts: dict[int, list[int]] | None  # None: every partition
    result: DPResult
    controller: CentrePlanner


def _rate(success: np.ndarray | None) -> str:
    if success is None or not len(success):
        return "-"
    wins, total = int(success.sum()), len(success)
    low, high = clopper_pearson(wins, total)
    return f"{wins}/{total} = {wins / total:.3f} [{low:.3f}, {high:.3f}]"


def _causes(task: Task, runs: Runs | None) -> str:
    """The failed runs as 'obstacle / left X / timed out': a run that entered a region the
    formula avoids (true labels), else one that stopped before step H (it left X), else
    one that did not reach the goal within H steps."""
    if runs is None:
        return "-"
    traj = runs.trajectories[~runs.success]
    regions = task.regions()
    hit = np.zeros(traj.shape[:2], dtype=bool)
    for name, kind in task.labelling.polarity:
        for box in regions[name] if kind == "negative" else ():
            hit |= box.contains_points(traj.reshape(-1, task.n)).reshape(hit.shape)
    collided = hit.any(axis=1)
    early = np.isfinite(traj[:, :, 0]).sum(axis=1) - 1 < task.horizon
    return f"{int(collided.sum())} / {int((early & ~collided).sum())} / " \
           f"{int((~early & ~collided).sum())}"


def _span(values: np.ndarray) -> str:
    return f"{values.min():.4f} / {values.mean():.4f}" if len(values) else "-"


def _arch(hidden: tuple[int, ...]) -> str:
    return f"{len(hidden)}x{hidden[0]}"


def _expert(task: Task, args: argparse.Namespace,
            timings: dict[str, float]) -> tuple[Expert, ExpertRuns]:
    start = time.perf_counter()
    ex = expert_policy(task, (1, 1, 1) if args.quick else (2, 2, 1))
    runs = expert_runs(task, ex, 100 if args.quick else 400, seed=0)
    timings["expert (DP on the refined grid + runs)"] = time.perf_counter() - start
    return ex, runs


def _networks(task, data, work, args, timings):  # type: ignore[no-untyped-def]
    sample, _ = x0_sampler(task)
    random_x0 = sample(np.random.default_rng(7), 500)
    out = []
    for hidden in ARCHS:
        start = time.perf_counter()
        result = imitate(data, ImitationOptions(hidden=hidden, epochs=100 if args.quick else 300))
        timings[f"imitation {_arch(hidden)}"] = time.perf_counter() - start
        path = work / f"imitation_{_arch(hidden)}.onnx"
        export_onnx(result.network, path)
        baseline = rollouts(task, NetworkController(result.network), random_x0, 1, seed=3)
        found = falsify(task, result.network, SAFETY,
                        FalsifyOptions(budget=args.budget, wanted=8, seed=0))
        out.append((hidden, result, path, baseline, found))
    return out


def _planner(task: Task, work: Path, net_path: Path, args: argparse.Namespace,
             timings: dict[str, float],
             nearest: int | None) -> tuple[ComposedPlanner, RuntimeTransfer]:
    """train --pairs used (Alg. 4, over the Alg. 6 rows of I = ``nearest`` if given),
    plan, runtime."""
    tag = "full" if nearest is None else f"alg6-{nearest}"
    lib, key, plan = work / f"lib-{tag}", work / "key", work / f"study1-{tag}.plan"
    model = work / f"{tag}.npz"
    rows = [] if nearest is None else ["--imitation", str(net_path), "--nearest", str(nearest)]
    steps = [(f"train --pairs used ({tag})",
              ["train", str(SPEC), "--pairs", "used", *rows, "--workers", str(args.workers),
               "-o", str(lib)] + (["--episodes", "100"] if args.quick else []))]
    if nearest is not None:
        steps.append((f"abstract (Alg. 6, I = {nearest})",
                      ["abstract", str(SPEC), *rows, "-o", str(model)]))
    if not key.exists():
        steps.append(("keygen", ["keygen", "-o", str(key)]))
    steps.append((f"plan ({tag}, DP over verified pairs)",
                  ["plan", str(SPEC), "--library", str(lib), "--certificate",
                   str(lib / "certificate.json"), "--key", str(key), "-o", str(plan),
                   "--workers", str(args.workers),
                   *([] if nearest is None else ["--model", str(model)])]))
    for name, argv in steps:
        start = time.perf_counter()
        code = cli(argv)
        timings[name] = time.perf_counter() - start
        if code not in (0, 1) or (name.startswith("plan") and code):
            raise SystemExit(f"{name} failed with exit status {code}")
    verified = verify_plan(read_envelope(plan), load_public_key(f"{key}.pub"), str(SPEC),
                           str(lib))
    library = load_library(lib, task.state_grid, task.controller_grid)
    transfer = RuntimeTransfer(library, task)
    return ComposedPlanner(verified, library, task.state_grid, transfer), transfer


def _models(task: Task, nets: dict[str, ReluNetwork], counts: list[int],
            timings: dict[str, float]) -> list[Model]:
    """The DP over Σ̂'s rows for each I of ``counts`` (Alg. 6 with each of ``nets``) and
    over all rows (last)."""
    start = time.perf_counter()
    grid, ctrl = task.state_grid, task.controller_grid
    full, dfa = build_mdp(task), task_dfa(task)
    labels = task.labelling.cell_letter
    succ = label_successors(dfa, labels)
    final = np.isin(np.arange(dfa.n_states), list(dfa.accepting))
    cases = [(name, net, count) for count in counts for name, net in nets.items()]
    out = []
    for name, net, count in [*cases, ("-", None, ctrl.n_partitions)]:
        parts = None if net is None else nearest_partitions(net, grid, ctrl, count)
        mdp = full if parts is None else full.restricted(parts)
        result = dp_plan(mdp, dfa, labels, task.horizon)
        out.append(Model(name, count, parts, result, CentrePlanner(
            grid, ctrl.all_centers(), result.policy, succ, dfa.initial, final)))
    timings["Σ̂ and the DP for each I (diagnosis)"] = time.perf_counter() - start
    return out


def _runs(task: Task, controller: Any, states: np.ndarray) -> Runs | None:
    return rollouts(task, controller, states, REPEATS, seed=SEED) if len(states) else None


def _success(runs: Runs | None) -> np.ndarray | None:
    return None if runs is None else runs.success


def _diagnosis(task: Task, arch: str, states: np.ndarray, models: list[Model],
               planners: dict[int, tuple[ComposedPlanner, RuntimeTransfer]]) -> list[list[str]]:
    """Rows of the I sweep from one network's falsifying states."""
    cells = task.state_grid.abs(states)
    full = models[-1]
    s0 = full.controller.start(states)
    best = full.result.policy[0, cells, s0]
    rows = []
    for model in models:
        kept = len(cells) if model.parts is None else \
            sum(int(b in model.parts[q]) for q, b in zip(cells.tolist(), best.tolist(),
                                                         strict=True))
        runtime = planners.get(model.count) if model.reference in (PAPER, "-") else None
        planned = runtime[0].plan.start_values(cells) if runtime else np.zeros(0)
        centre = _runs(task, model.controller, states)
        verified = _runs(task, runtime[0], states) if runtime else None
        rows.append([arch, model.reference, f"{model.count}", f"{kept}/{len(cells)}",
                     _span(model.result.values[cells, s0]), _rate(_success(centre)),
                     _causes(task, centre), _span(planned), _rate(_success(verified)),
                     _causes(task, verified)])
    return rows


def _markdown(columns: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---:|" * len(columns)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


def _main_facts(rows: list[list[str]], expert: str) -> dict[str, str]:
    """README's figures from the main table, by network (its falsifying states)."""
    facts = {"expert": expert}
    for row in rows:
        facts |= {f"expert_{row[0]}": row[7], f"imitation_{row[0]}": row[8],
                  f"planner_full_{row[0]}": row[10], f"planner_alg6_{row[0]}": row[12]}
    return facts


def _sweep_facts(rows: list[list[str]]) -> dict[str, str]:
    """README's figures from the I sweep: each cell by (states, network, I), and the range
    over the three sets of falsifying states of each rate."""
    facts: dict[str, str] = {}
    spread: dict[str, list[float]] = {}
    for arch, ref, count, kept, v0, centre, _, _, verified, _ in rows:
        tag = f"{'all' if ref == '-' else ref}_{count}"
        facts |= {f"kept_{arch}_{tag}": kept, f"v0_{arch}_{tag}": v0,
                  f"centre_{arch}_{tag}": centre, f"verified_{arch}_{tag}": verified}
        for name, rate in (("centre", centre), ("verified", verified)):
            if rate != "-":
                spread.setdefault(f"{name}_range_{tag}", []).append(
                    float(rate.split("= ")[1].split()[0]))
    facts |= {k: f"{min(v):.3f}-{max(v):.3f}" for k, v in spread.items()}
    return facts


def _nearest(text: str) -> list[int]:
    return sorted({int(v) for v in text.split(",") if v.strip()})


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=60.0,
                        help="falsification seconds per network")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--nearest", type=_nearest, default=[25], metavar="I,I,...",
                        help="Alg. 6 planners to train and plan, by I (default: 25)")
    parser.add_argument("--quick", action="store_true",
                        help="expert on the spec's grid, fewer runs and episodes (a smoke run)")
    args = parser.parse_args()
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    task = load_task(SPEC)
    parts = task.controller_grid.n_partitions
    if not all(1 <= i < parts for i in args.nearest):
        parser.error(f"--nearest: each I must lie in [1, {parts - 1}] (I = {parts} is the "
                     "full Σ̂, always run)")
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        expert, runs = _expert(task, args, timings)
        save_trajectories(runs.data, work / "expert.npz")
        nets = _networks(task, runs.data, work, args, timings)
        planners = {parts: _planner(task, work, nets[1][2], args, timings, None)}
        for i in args.nearest:
            planners[i] = _planner(task, work, nets[1][2], args, timings, i)
        models = _models(task, {_arch(h): r.network for h, r, *_ in nets[1:]}, args.nearest,
                         timings)
        first = args.nearest[0]
        rows, sweep, top, bottom = [], [], [], []
        for hidden, result, _, baseline, found in nets:
            states = found.states
            cells = task.state_grid.abs(states)
            demos = int(np.isin(task.state_grid.abs(runs.data.states), cells).sum())
            full = _runs(task, planners[parts][0], states)
            sub = _runs(task, planners[first][0], states)
            noisy = _runs(task, NetworkController(result.network), states)
            nominal = rollouts(task, NetworkController(result.network), states, 1, seed=0,
                               noise=False) if len(states) else None
            when = "none found" if found.first_seconds is None else \
                f"{found.first_seconds:.2f}"
            rows.append([_arch(hidden), f"{result.validation_mse:.3f}", _rate(baseline.success),
                         when, f"{len(states)} ({found.evaluations:,} runs, "
                               f"{found.seconds:.0f} s)", f"{found.lowest:.3f}",
                         f"{demos:,}", _rate(_success(_runs(task, ExpertController(expert),
                                                               states))),
                         _rate(_success(noisy)), _causes(task, noisy), _rate(_success(full)),
                         _span(planners[parts][0].plan.start_values(cells)),
                         _rate(_success(sub)),
                         _span(planners[first][0].plan.start_values(cells))])
            sweep += _diagnosis(task, _arch(hidden), states, models, planners)
            if full is not None and nominal is not None:
                shown = (np.arange(len(states))[:, None] * REPEATS + np.arange(5)).ravel()
                top.append(Panel(f"from the {_arch(hidden)} network's states (5 runs each)",
                                 full.trajectories[shown], full.success[shown], states))
                bottom.append(Panel(f"{_arch(hidden)} network, noise-free",
                                    nominal.trajectories, nominal.success, states))
    if top:
        plot_panels(task, [top, bottom], RESULTS / "study1.png",
                    "Study 1: neurosymbolic planner (top, full model, true kernel) vs imitation "
                    "networks (bottom, nominal model) from the falsifying initial states",
                    ["neurosymbolic", "imitation"])
    transfers = [f"runtime transfer (Alg. 5, {'full Σ̂' if i == parts else f'Alg. 6, I = {i}'}) "
                 f"trained {len(t.added)} networks during the planner's runs "
                 f"({len(t.failed)} failed)" for i, (_, t) in planners.items()]
    notes = [f"expert: {int(runs.success.sum())}/{len(runs.success)} runs from uniform points "
             f"of X0 satisfied the task ({len(runs.data):,} state-action rows kept)",
             *transfers,
             "planner (full Σ̂): train --pairs used (Alg. 4) and plan over the verified "
             "networks; planner (Alg. 6): the same over the rows the 2x64 network selects "
             f"(I = {first} of {parts}), plan --model; both with the spec's [training] "
             "defaults",
             "falsification: nominal model (no noise), robustness of "
             f"{SAFETY!r} and of staying in X; a state is a counterexample when it is < 0",
             f"expert, imitation and planner rates: {REPEATS} runs per falsifying state on the "
             f"true kernel, the same states and noise seed ({SEED}) for each; "
             "'random X0' = one run from each of 500 uniform points of X0",
             "demo rows in their cells: expert state-action rows in the falsifying states' "
             "cells (data coverage there)",
             "V̂_0: each plan's value at the falsifying states' cells (min / mean)",
             *[f"time: {k}: {v:.1f} s" for k, v in timings.items()]]
    columns = ["network", "val MSE", "imitation, random X0", "first collision s",
               "falsifying states", "lowest robustness", "demo rows in their cells",
               "expert from them", "imitation from them",
               "imitation failures: obstacle / left X / timed out", "planner (full Σ̂) from them",
               "V̂_0 (full) min / mean", f"planner (Alg. 6, I = {first}) from them",
               f"V̂_0 (Alg. 6, I = {first}) min / mean"]
    emit("study1", "Study 1: imitation networks vs the neurosymbolic planner (Dubins)",
         columns, rows, notes, started,
         facts={"table": _markdown(columns, rows),
                **_main_facts(rows, f"{int(runs.success.sum())}/{len(runs.success)}")},
         repeats=f"{REPEATS} runs per falsifying state, one study run",
         threads=f"train / plan --workers {args.workers}; torch and BLAS defaults")
    sweep_columns = ["falsifying states of", "Alg. 6 network", "Σ̂ rows per cell (I)",
                     "cells where full Σ̂'s Γ̂_0 is among the I", "V̂_0 of the rows min / mean",
                     "centre controllers from them", "their failures", "V̂_0 of the plan "
                     "min / mean", "verified planner from them", "its failures"]
    emit("study1_nearest", "Study 1, issue 22: the planner from the falsifying states by "
         "Alg. 6's I (I = 240: the full Σ̂)", sweep_columns, sweep,
         ["Σ̂ rows: the DP over the Alg. 6 rows (the I partitions per cell nearest the "
          "action of the Alg. 6 network, 2x64 as in the paper, or 3x128; '-': all 240) "
          "alone, before any library; its V̂_0 at the falsifying cells",
          "verified planner: only for the 2x64 network's rows and the full Σ̂ (the 3x128 "
          "rows are a diagnosis of the DP alone)",
          "centre controllers: that DP's policy applying u = ct(P) [x; 1] of the partition "
          "it selects (what Σ̂ assumes; no network, nothing certified)",
          "plan / verified planner: train --pairs used, plan over the verified networks, the "
          "runtime of Alg. 5 (as in study1.md)",
          f"{REPEATS} runs per falsifying state on the true kernel, noise seed {SEED}, "
          "95% Clopper-Pearson intervals",
          "Γ̂_0 among the I: at how many falsifying cells the full Σ̂'s step-0 choice is one "
          "of the I partitions Alg. 6 keeps",
          "failures: obstacle / left X / timed out -- runs that entered an obstacle (true "
          "labels), else stopped before step H (left X), else missed the goal within H"],
         started, facts={"table": _markdown(sweep_columns, sweep), **_sweep_facts(sweep)},
         repeats=f"{REPEATS} runs per falsifying state, one study run",
         threads=f"train / plan --workers {args.workers}; torch and BLAS defaults")
    return 0


if __name__ == "__main__":
    sys.exit(main())
