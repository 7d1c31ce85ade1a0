"""Study 1 (issue 12): imitation-learned networks vs the neurosymbolic planner on the
Dubins reach-avoid workspace (specs/dubins.toml, "F[0,40] goal & G[0,40] !obs").

1. Expert data: ``nsverify expert``'s controller (DP on the state grid refined 2 x 2 x 1,
   ties broken by least energy), 400 runs from uniform points of X0 on the true kernel;
   the satisfying runs are the demonstrations.
2. Imitation: networks of 2x10, 2x64 and 3x128 hidden ReLU neurons (300 epochs, Adam).
3. Falsification (nominal model, so each counterexample is concrete): random restarts
   plus a (1+1)-ES local search over X0 for states whose run enters an obstacle or
   leaves X, at most ``--budget`` seconds per network (up to 8 X0 cells with one).
4. The neurosymbolic planner, twice: ``train --pairs used`` (Alg. 4 over the full Σ̂) and
   ``plan``; and ``train --pairs used --imitation NET(2x64) --nearest 25`` (Alg. 4 over
   the Alg. 6 rows), ``abstract --imitation --nearest 25``, ``plan --model``.  Both plan
   over the verified networks and run with the runtime of Alg. 5 (``ComposedPlanner``
   with runtime transfer for any pair the plan selects that the library lacks).
5. From the falsifying states: 100 noisy runs each for the planner and for the network,
   empirical satisfaction with 95% Clopper-Pearson intervals, V̂_0 of the plan at those
   cells, and a figure (planner above, imitation network below, per architecture).

Writes benchmarks/results/study1.md and benchmarks/results/study1.png.

Run:  python benchmarks/study1.py [--budget 60] [--workers 2] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from harness import RESULTS, emit

from nsverify.artifacts import load_public_key
from nsverify.cli import main as cli
from nsverify.nn import load_library
from nsverify.nn.onnx_io import export_onnx
from nsverify.planning.falsify import (
    FalsifyOptions,
    NetworkController,
    falsify,
    rollouts,
    x0_sampler,
)
from nsverify.planning.plan import read_envelope, verify_plan
from nsverify.planning.runtime import ComposedPlanner
from nsverify.planning.simulate import clopper_pearson
from nsverify.report.study import Panel, plot_panels
from nsverify.spec import load_task
from nsverify.training.expert import expert_policy, expert_runs
from nsverify.training.imitation import ImitationOptions, imitate
from nsverify.training.trajectories import save_trajectories
from nsverify.training.transfer import RuntimeTransfer

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "dubins.toml"
ARCHS = ((10, 10), (64, 64), (128, 128, 128))
SAFETY = "G[0,40] !obs"
REPEATS = 100


def _rate(success: np.ndarray) -> str:
    wins, total = int(success.sum()), len(success)
    if not total:
        return "-"
    low, high = clopper_pearson(wins, total)
    return f"{wins}/{total} = {wins / total:.3f} [{low:.3f}, {high:.3f}]"


def _arch(hidden: tuple[int, ...]) -> str:
    return f"{len(hidden)}x{hidden[0]}"


def _expert(task, args, timings):  # type: ignore[no-untyped-def]
    start = time.perf_counter()
    ex = expert_policy(task, (1, 1, 1) if args.quick else (2, 2, 1))
    runs = expert_runs(task, ex, 100 if args.quick else 400, seed=0)
    timings["expert (DP on the refined grid + runs)"] = time.perf_counter() - start
    return runs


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


def _planner(task, work, net_path, args, timings, alg6):  # type: ignore[no-untyped-def]
    """train --pairs used (Alg. 4, over the Alg. 6 rows if ``alg6``), plan, runtime."""
    tag = "alg6" if alg6 else "full"
    lib, key, plan = work / f"lib-{tag}", work / "key", work / f"study1-{tag}.plan"
    model = work / "alg6.npz"
    rows = ["--imitation", str(net_path), "--nearest", "25"] if alg6 else []
    steps = [(f"train --pairs used ({tag})",
              ["train", str(SPEC), "--pairs", "used", *rows, "--workers", str(args.workers),
               "-o", str(lib)] + (["--episodes", "100"] if args.quick else []))]
    if alg6:
        steps.append(("abstract (Alg. 6, I = 25)", ["abstract", str(SPEC), *rows, "-o",
                                                    str(model)]))
    if not key.exists():
        steps.append(("keygen", ["keygen", "-o", str(key)]))
    steps.append((f"plan ({tag}, DP over verified pairs)",
                  ["plan", str(SPEC), "--library", str(lib), "--certificate",
                   str(lib / "certificate.json"), "--key", str(key), "-o", str(plan),
                   "--workers", str(args.workers), *(["--model", str(model)] if alg6 else [])]))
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


def _planned(task, runtime, states):  # type: ignore[no-untyped-def]
    """(runs from the states, 'min / mean' of V̂_0 at their cells)."""
    if not len(states):
        return None, "-"
    values = runtime.plan.start_values(task.state_grid.abs(states))
    runs = rollouts(task, runtime, states, REPEATS, seed=11)
    return runs, f"{values.min():.4f} / {values.mean():.4f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=60.0,
                        help="falsification seconds per network")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true",
                        help="expert on the spec's grid, fewer runs and episodes (a smoke run)")
    args = parser.parse_args()
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    task = load_task(SPEC)
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        runs = _expert(task, args, timings)
        save_trajectories(runs.data, work / "expert.npz")
        nets = _networks(task, runs.data, work, args, timings)
        planners = [_planner(task, work, nets[1][2], args, timings, alg6)
                    for alg6 in (False, True)]
        rows, top, bottom = [], [], []
        for hidden, result, _, baseline, found in nets:
            states = found.states
            (full, full_v), (sub, sub_v) = [_planned(task, runtime, states)
                                            for runtime, _ in planners]
            noisy = rollouts(task, NetworkController(result.network), states, REPEATS,
                             seed=11) if len(states) else None
            nominal = rollouts(task, NetworkController(result.network), states, 1, seed=0,
                               noise=False) if len(states) else None
            first = "none found" if found.first_seconds is None else \
                f"{found.first_seconds:.2f}"
            rows.append([_arch(hidden), f"{result.validation_mse:.3f}", _rate(baseline.success),
                         first, f"{len(states)} ({found.evaluations:,} runs, "
                                f"{found.seconds:.0f} s)", f"{found.lowest:.3f}",
                         _rate(noisy.success) if noisy else "-",
                         _rate(full.success) if full else "-", full_v,
                         _rate(sub.success) if sub else "-", sub_v])
            if full is not None and nominal is not None:
                shown = (np.arange(len(states))[:, None] * REPEATS + np.arange(5)).ravel()
                top.append(Panel(f"from the {_arch(hidden)} network's states (5 runs each)",
                                 full.trajectories[shown], full.success[shown], states))
                bottom.append(Panel(f"{_arch(hidden)} network, noise-free",
                                    nominal.trajectories, nominal.success, states))
    if top:
        plot_panels(task, [top, bottom], RESULTS / "study1.png",
                    "Study 1: neurosymbolic planner (top, full Σ̂, true kernel) vs imitation "
                    "networks (bottom, nominal model) from the falsifying initial states",
                    ["neurosymbolic", "imitation"])
    notes = [f"expert: {int(runs.success.sum())}/{len(runs.success)} runs satisfied the task "
             f"({len(runs.data):,} state-action rows kept)",
             *[f"runtime transfer (Alg. 5, {tag}) trained {len(t.added)} networks during the "
               f"planner's runs ({len(t.failed)} failed)"
               for tag, (_, t) in zip(("full Σ̂", "Alg. 6"), planners, strict=True)],
             "planner (full Σ̂): train --pairs used (Alg. 4) and plan over the verified "
             "networks; planner (Alg. 6): the same over the rows the 2x64 network selects "
             "(I = 25 of 240), plan --model; both with the spec's [training] defaults",
             "falsification: nominal model (no noise), robustness of "
             f"{SAFETY!r} and of staying in X; a state is a counterexample when it is < 0",
             "imitation and planner rates: 100 runs per falsifying state on the true kernel; "
             "'random X0' = one run from each of 500 uniform points of X0",
             "V̂_0: each plan's value at the falsifying states' cells (min / mean)",
             *[f"time: {k}: {v:.1f} s" for k, v in timings.items()]]
    emit("study1", "Study 1: imitation networks vs the neurosymbolic planner (Dubins)",
         ["network", "val MSE", "imitation, random X0", "first collision s",
          "falsifying states", "lowest robustness", "imitation from them",
          "planner (full Σ̂) from them", "V̂_0 (full) min / mean",
          "planner (Alg. 6) from them", "V̂_0 (Alg. 6) min / mean"], rows, notes, started)
    return 0


if __name__ == "__main__":
    sys.exit(main())
