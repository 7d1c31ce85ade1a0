"""Study 4 (the paper's Study#4): generalisation to unseen workspaces -- the neurosymbolic
planner against a meta-RL baseline.

THE BASELINE IS NOT PEARL.  The paper compares with PEARL (Rakelly et al. 2019: a
probabilistic context encoder, 3 x 20, that infers z in R^5 from trajectories collected in
the workspace, and a controller NN(x, z), 3 x 30).  This script uses a stand-in: a
*workspace-conditioned* PPO policy (stable-baselines3 PPO, MLP), i.e. a policy that is told
the workspace instead of inferring it from trajectories -- if anything an easier setting
than PEARL's, since no context needs to be collected or inferred at test time.

* Workspaces: the shipped Dubins specs (dubins, dubins_c0 ... dubins_c6), each with its
  own dynamics mean (nsverify.abstraction.mean_function) and noise, x' = wrap(mean(x, u) +
  sigma * eps), its obstacles and goal (closed boxes), X0 and horizon H = 40.
* PPO training: dubins, dubins_c0, dubins_c1, dubins_c2, one drawn uniformly per episode.
  Unseen: the workspaces whose obstacles differ from all four (dubins_c3 has exactly the
  obstacles of dubins, so it is reported as seen).  The planner's library was trained
  (Alg. 4) on dubins, dubins_c0, dubins_c1 only, so dubins_c2 is unseen for it.
* Observation (106 numbers): (x, y) scaled to [0, 1], cos and sin of the heading, k / H, a
  "goal already visited" flag, and the workspace as the 10 x 10 x-y cells of the state
  grid, 1 where the cell centre lies in an obstacle box.
* Action bounds -- the same as the planner's: a in [-1, 1] is mapped linearly onto the
  turn rates the planner's networks can reach, [min, max] of u = K'x + b' over x in X and
  the spec's controller space (K' in [-0.1, 0.1]^3, b' in [-1.5, 1.5] rad/s), computed
  exactly at the corners of X (_study4_env.reachable_inputs): +-(1.5 + 0.1 (5 + 5 + 2 pi))
  = +-3.128 rad/s.
* Reward per step: 10 x the geodesic progress d(x) - d(x') (d = shortest 8-connected path
  length to the goal on a 0.1 m raster of the free space; shaping only) until the goal is
  visited; +10 at the first visit; +1 per step after it; -20 and the end of the episode on
  entering an obstacle or leaving X; +10 at step H when the run satisfied the task.
* Budget: at most ``--timesteps`` environment steps; every ``--every`` steps the
  deterministic policy runs ``--curve-runs`` times on each training workspace (the same
  start points and noise every time) -> results/study4_learning.png.  Plateau criterion:
  the mean success (pooled over the training workspaces) of the last 3 checkpoints differs
  from that of the 3 before by < 0.02, and the mean training-episode return by < 2.5;
  training stops at the first checkpoint meeting it (``--no-stop``: the whole budget).
  PPO settings: _study4_ppo.py (256 batched envs x 32 steps per rollout, batch 2048, 10
  epochs; the initial action noise is that of the earlier +-1.5 rad/s version in rad/s).
* Evaluation: ``--runs`` runs per workspace from uniform points of X0, deterministic
  policy, true noise.  A run collides if a point of it (steps 0 .. H) lies in an obstacle
  or outside X; it succeeds if the DFA of the formula accepts on the true labels.  95%
  Clopper-Pearson intervals.
* Neurosymbolic planner, run here on every workspace but its own training ones (those too
  with ``--planner-all``): the shipped library (certified by
  ``check-library``), ``plan --all-pairs`` and ``simulate --transfer`` (runtime transfer,
  Alg. 5), ``--runs`` runs; collision = a recorded point in an obstacle, or a run that
  stopped early without satisfying (with --transfer no run is stranded: it left X).

Writes results/study4.md, .json, study4.png (runs) and study4_learning.png (curve).

Run:  python benchmarks/study4.py [--timesteps N] [--every N] [--runs 500] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's nsverify
sys.path.insert(0, str(Path(__file__).resolve().parent))  # harness
import torch  # noqa: F401  (imported before limit_threads so that it is limited too)
from _study4_env import (
    Runs,
    Workspace,
    boxes_key,
    evaluate,
    inside,
    load_workspaces,
    reachable_inputs,
)
from _study4_plot import learning_curve, trajectories
from _study4_ppo import PLATEAU_TOL, PLATEAU_WINDOW, RETURN_TOL, Curve, config_text, train
from harness import emit, limit_threads
from study2 import SPECS, certified_library, run, simulate

from nsverify.planning.simulate import clopper_pearson

PPO_TRAIN = ("dubins", "dubins_c0", "dubins_c1", "dubins_c2")
PLANNER_TRAIN = ("dubins", "dubins_c0", "dubins_c1")
OTHERS = ("dubins_c3", "dubins_c4", "dubins_c5", "dubins_c6")
FIGURE = ("dubins_c5", "dubins_c6")
PAPER_PEARL = ["paper (PEARL, Fig. compare_meta)", "1 training + 3 unseen", "-",
               "(a figure: one trajectory per workspace)", "training workspace: the "
               "trajectory shown is safe; 3 unseen: the trajectories shown are unsafe; "
               "no rates", "-", "-", "all trajectories shown satisfy (4 workspaces); no rates"]


def arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=3_000_000,
                        help="the most PPO environment steps (all training workspaces "
                             "together); training stops at the plateau before")
    parser.add_argument("--no-stop", action="store_true",
                        help="train the whole --timesteps budget (no stop at the plateau)")
    parser.add_argument("--every", type=int, default=100_000,
                        help="environment steps between learning-curve checkpoints")
    parser.add_argument("--curve-runs", type=int, default=300,
                        help="runs per training workspace at each checkpoint")
    parser.add_argument("--runs", type=int, default=500, help="evaluation runs per workspace "
                                                              "(both methods)")
    parser.add_argument("--no-planner", action="store_true", help="PPO stand-in only")
    parser.add_argument("--planner-all", action="store_true",
                        help="run the planner on its own training workspaces too")
    parser.add_argument("--threads", type=int, default=1, help="torch / BLAS threads")
    parser.add_argument("--workers", type=int, default=2, help="check-library / plan")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true",
                        help="60k PPO steps (a checkpoint every 20k), 100 runs, the planner "
                             "on the figure's workspaces only (a smoke run)")
    args = parser.parse_args()
    if args.quick:
        args.timesteps, args.every, args.curve_runs, args.runs = 60_000, 20_000, 50, 100
    return args


def rate(hits: int, total: int) -> str:
    if not total:
        return "-"
    low, high = clopper_pearson(hits, total)
    return f"{hits}/{total} = {hits / total:.3f} [{low:.3f}, {high:.3f}]"


def planner_outcome(ws: Workspace, sim: Any) -> Runs:
    """The planner's runs with collisions: a recorded point in an obstacle, or a run that
    stopped early without satisfying (it left X)."""
    traj = sim.trajectories
    valid = ~np.isnan(traj[:, :, 0])
    in_obs = np.zeros(valid.shape, dtype=bool)
    in_obs[valid] = inside(ws.obs, traj[valid])
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    collided = in_obs.any(axis=1) | ((last < ws.task.horizon) & ~sim.success)
    return Runs(traj, sim.success, collided)


def run_planner(workspaces: Sequence[Workspace], runs: int, workers: int,
                timings: dict[str, float]) -> dict[str, Runs | None]:
    """Per workspace ``plan --all-pairs`` and ``simulate --transfer`` with the certified
    shipped library (None where a command failed)."""
    out: dict[str, Runs | None] = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        lib = certified_library(work, workers, timings)
        for ws in workspaces:
            spec, plan = SPECS / f"{ws.name}.toml", work / f"{ws.name}.plan"
            code = run(["plan", str(spec), "--library", str(lib), "--certificate",
                        str(lib / "certificate.json"), "--key", str(work / "key"), "-o",
                        str(plan), "--all-pairs", "--workers", str(workers)],
                       f"planner plan {ws.name}", timings, ok=lambda _: True)
            kept = simulate(plan, lib, spec, work, runs, f"planner simulate {ws.name}",
                            timings, transfer_out=work / f"library-{ws.name}") \
                if code == 0 else {"code": code}
            out[ws.name] = planner_outcome(ws, kept["sim"]) if kept["code"] == 0 else None
    return out


def _count(runs: Runs | None, what: str) -> str:
    if runs is None:
        return "plan or simulate failed"
    flags = getattr(runs, what)
    return rate(int(flags.sum()), len(flags))


def _obstacles(ws: Workspace, static: list[tuple[float, ...]]) -> str:
    own = [b for b in boxes_key(ws.obs) if b not in static]
    return ", ".join(f"[{a:g}, {c:g}]x[{b:g}, {d:g}]" for a, b, c, d in
                     (tuple(round(v, 6) for v in box) for box in own)) or "(walls only)"


def _seen(ws: Workspace, trained: Sequence[str]) -> str:
    if ws.name in trained:
        return "trained"
    return f"= {ws.same_as}'s obstacles" if ws.same_as else "unseen"


def table(workspaces: Sequence[Workspace], ppo: dict[str, Runs],
          planner: dict[str, Runs | None]) -> list[list[str]]:
    static = [b for b in boxes_key(workspaces[0].obs)
              if all(b in boxes_key(w.obs) for w in workspaces)]
    rows = []
    for w in workspaces:
        ns = [_count(planner[w.name], k) for k in ("collided", "success")] \
            if w.name in planner else ["not run (--planner-all)"] * 2
        rows.append([w.name, _seen(w, PPO_TRAIN), _seen(w, PLANNER_TRAIN),
                     _obstacles(w, static), _count(ppo[w.name], "collided"),
                     _count(ppo[w.name], "success"), *ns])
    return [*rows, PAPER_PEARL]


def _span(values: Sequence[float]) -> str:
    return f"{min(values):.3f}-{max(values):.3f}" if values else "-"


def _pooled(runs: Sequence[Runs], what: str) -> str:
    flags = np.concatenate([getattr(r, what) for r in runs]) if runs else np.zeros(0)
    return rate(int(flags.sum()), len(flags))


def budget_facts(curve: Curve, info: dict[str, Any], threads: int) -> dict[str, str]:
    first, points = curve.plateau_at(), curve.points
    means = curve.window_means(len(points) - 1)
    criterion = (f"the mean pooled success of the last {PLATEAU_WINDOW} checkpoints "
                 f"({curve.every:,} steps apart) differs from that of the {PLATEAU_WINDOW} "
                 f"before by < {PLATEAU_TOL}, the mean training return by < {RETURN_TOL}")
    where = f"first met at {points[first].timesteps:,} steps" if first is not None else \
        f"not met within {info['max']:,} steps"
    last = (f"; at the end {means[1]:.3f} -> {means[0]:.3f} success, {means[3]:.1f} -> "
            f"{means[2]:.1f} return" if means else "")
    end = f"stopped at the plateau, of at most {info['max']:,}" if info["stopped"] else \
        "the whole budget"
    return {
        "ppo_budget": f"{info['timesteps']:,} environment steps ({end}; "
                      f"{info['episodes']:,} episodes, {info['seconds']:.0f} s with "
                      f"{threads} torch thread{'s' if threads > 1 else ''})",
        "ppo_plateau": f"{'yes' if first is not None else 'no'}: {where}{last}; criterion: "
                       f"{criterion}",
        "ppo_plateau_oscillation": _span([p.pooled for p in points[-2 * PLATEAU_WINDOW:]]) +
        f" pooled success over the last {2 * PLATEAU_WINDOW} checkpoints",
    }


def facts(workspaces: Sequence[Workspace], ppo: dict[str, Runs],
          planner: dict[str, Runs | None], bounds: tuple[float, float]) -> dict[str, str]:
    seen = [w for w in workspaces if w.seen]
    unseen = [w for w in workspaces if not w.seen]
    names, seen_names = (", ".join(w.name for w in ws) for ws in (unseen, seen))
    ns_fail = [1 - float(r.success.mean()) for w in unseen if (r := planner.get(w.name))]
    u = f"[{bounds[0]:.3f}, {bounds[1]:.3f}] rad/s"
    return {
        "ppo_success_seen": f"{_span([ppo[w.name].success.mean() for w in seen])} "
                            f"({seen_names})",
        "ppo_collision_seen": _span([ppo[w.name].collided.mean() for w in seen]),
        "ppo_success_unseen": f"{_span([ppo[w.name].success.mean() for w in unseen])} "
                              f"({names})",
        "ppo_collision_unseen": _span([ppo[w.name].collided.mean() for w in unseen]),
        "ppo_success_unseen_pooled": _pooled([ppo[w.name] for w in unseen], "success"),
        "ppo_collision_unseen_pooled": _pooled([ppo[w.name] for w in unseen], "collided"),
        "planner_failure_unseen": f"{_span(ns_fail)} ({names})" if ns_fail else "not run",
        "planner_collision_unseen": _span([float(r.collided.mean()) for w in unseen
                                           if (r := planner.get(w.name))]),
        "action_bounds_ppo": f"{u}: a in [-1, 1] mapped linearly onto the planner's range",
        "action_bounds_planner": f"{u}: u = K'x + b', K' in [-0.1, 0.1]^3, b' in "
                                 "[-1.5, 1.5], over X",
    }


def notes(args: argparse.Namespace, info: dict[str, Any], curve: Curve,
          timings: dict[str, float]) -> list[str]:
    return [
        "THE BASELINE IS NOT PEARL: a workspace-conditioned PPO policy (" + config_text() +
        ") that is *given* the workspace as a 10 x 10 occupancy grid, with (x, y), cos θ, "
        "sin θ, k/H and a goal-visited flag; PEARL infers a context z from trajectories",
        f"PPO training: {info['timesteps']:,} steps, {info['episodes']:,} episodes on "
        f"{', '.join(PPO_TRAIN)}, {info['seconds']:.0f} s (of which {curve.seconds:.0f} s "
        f"for the {len(curve.points)} learning-curve checkpoints, {curve.runs} runs per "
        "workspace each); curve: study4_learning.png",
        "reward: 10 x geodesic progress (m) until the goal, +10 at the first goal visit, +1 "
        "per step after it, -20 and the end on a collision or leaving X, +10 at step H on "
        "success",
        f"evaluation: {args.runs} runs per workspace from uniform points of X0 on the true "
        "kernel (σ = 0.05 per axis); PPO deterministic; success = the DFA of the formula "
        "accepts on the true labels; collision = a point in an obstacle or outside X; 95% "
        "Clopper-Pearson intervals",
        "seen / unseen: dubins_c3 has exactly the obstacles of dubins, so it is seen for "
        "both methods; dubins_c2 is a PPO training workspace but unseen for the planner",
        "planner: the shipped library specs/pretrained/dubins (Alg. 4 on dubins, dubins_c0, "
        "dubins_c1), certified by check-library; per workspace plan --all-pairs and "
        "simulate --transfer (Alg. 5)",
        "paper (Study#4, Fig. compare_meta): PEARL's trajectories are unsafe in the three "
        "unseen workspaces; the planner's satisfy in all four; no rates reported",
        *[f"time: {k}: {v:.1f} s" for k, v in timings.items()]]


def figure(workspaces: Sequence[Workspace], ppo: dict[str, Runs],
           planner: dict[str, Runs | None]) -> None:
    shown = [w for w in workspaces if w.name in FIGURE]
    rows = [[(w, ppo[w.name], f"PPO stand-in, {w.name} (unseen): "
              f"{int(ppo[w.name].success.sum())}/{len(ppo[w.name].success)} satisfy, "
              f"{int(ppo[w.name].collided.sum())} collide") for w in shown]]
    ns = [(w, r, f"neurosymbolic, {w.name} (unseen): {int(r.success.sum())}/"
           f"{len(r.success)} satisfy, {int(r.collided.sum())} collide")
          for w in shown if (r := planner.get(w.name)) is not None]
    trajectories([*rows, ns] if ns else rows, "study4.png",
                 "Study 4: workspace-conditioned PPO (a stand-in for PEARL, NOT PEARL; "
                 f"trained on {', '.join(PPO_TRAIN)}) vs the neurosymbolic planner\n"
                 "unseen workspaces, true kernel, runs from uniform points of X0 (first 40 "
                 "drawn)")


def main() -> int:
    args = arguments()
    threads = limit_threads(args.threads)
    wall, timings = time.perf_counter(), {}
    workspaces = load_workspaces(SPECS, PPO_TRAIN, OTHERS)
    bounds = reachable_inputs(workspaces[0].task)
    if any(reachable_inputs(w.task) != bounds for w in workspaces):
        raise SystemExit("the workspaces' controller spaces differ")
    training = [w for w in workspaces if w.trained]
    print(f"=== PPO stand-in: {args.timesteps:,} steps, u in [{bounds[0]:.3f}, "
          f"{bounds[1]:.3f}] rad/s", flush=True)
    curve = Curve(args.every, args.curve_runs)
    model, info = train(training, args.timesteps, args.seed, bounds, curve,
                        stop=not args.no_stop)
    timings["PPO training (with the curve)"] = info["seconds"]
    first = curve.plateau_at()
    status = f"plateau criterion first met at {curve.points[first].timesteps:,} steps" \
        if first is not None else f"plateau criterion not met within {info['max']:,} steps"
    learning_curve(curve, "study4_learning.png",
                   f"Study 4: PPO stand-in learning curve on its training workspaces "
                   f"(u in [{bounds[0]:.2f}, {bounds[1]:.2f}] rad/s); {status}")
    ppo = {w.name: evaluate(model, w, args.runs, 1000 + i, bounds)
           for i, w in enumerate(workspaces)}
    on = [w for w in workspaces if (args.planner_all or w.name not in PLANNER_TRAIN) and
          (not args.quick or w.name in FIGURE)]
    planner = {} if args.no_planner else run_planner(on, args.runs, args.workers, timings)
    figure(workspaces, ppo, planner)
    timings["total"] = time.perf_counter() - wall
    emit("study4", "Study 4: unseen workspaces -- workspace-conditioned PPO (a stand-in, "
         "NOT PEARL) vs the neurosymbolic planner",
         ["workspace", "PPO", "planner library", "obstacles besides the walls (x-y, m)",
          "PPO collision [95% CP]", "PPO success [95% CP]", "planner collision [95% CP]",
          "planner success [95% CP]"], table(workspaces, ppo, planner),
         notes(args, info, curve, timings),
         facts={**facts(workspaces, ppo, planner, bounds),
                **budget_facts(curve, info, args.threads),
                "runtime": f"{timings['total']:.0f} s"},
         threads=threads, repeats=f"{args.runs} runs per workspace (one training run)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
