"""Study 2 (the paper's Study#2): a library trained by Alg. 4 on training workspaces, run
in unseen workspaces with runtime transfer of the networks it lacks (Alg. 5).

* Training workspaces: specs/dubins.toml, dubins_c0.toml and dubins_c1.toml.  Their
  library is the shipped one, specs/pretrained/dubins (Alg. 4, ``train --pairs used
  --tasks``: 5,168 networks of one hidden layer of 6 ReLUs); it ships without a
  certificate, so ``check-library`` certifies a copy of it first.
* Unseen workspaces: dubins_c2 ... dubins_c6 (same grids, dynamics, X0 and formula
  "F[0,40] goal & G[0,40] !obs"; other obstacles).  For each: ``plan --all-pairs``
  (Runtime-Select over every (q, P) pair, the DP of Alg. 3), then ``simulate --transfer``
  with ``--episodes`` runs on the true kernel: a pair the plan selects that the library
  lacks is moved from its nearest library network, fine-tuned by 80 PPO episodes,
  projected, certified and verified by the trusted checker before it runs (Alg. 5), and
  the new networks go into a new library version with its certificate.
* Per run (from the simulate command's own runs: the script wraps
  ``nsverify.commands.simulate.simulate``, the closed-loop function the command calls,
  for the duration of the call): the steps to the first visit of the goal region and the
  distinct networks used until then that the shipped library lacks (the paper's
  "28 of the local NNs used along the 35-step trajectory").  Beside the networks
  transferred during the runs: ``missing_pairs``, the pairs the plan uses on the product
  states Σ̂ can reach from X0 that the library lacks (what Alg. 4 would have trained).

Writes benchmarks/results/study2.md and benchmarks/results/study2.png.

Run:  python benchmarks/study2.py [--episodes 1000] [--workers 2] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's nsverify
sys.path.insert(0, str(Path(__file__).resolve().parent))  # harness
from harness import RESULTS, emit

from nsverify.cli import main as cli
from nsverify.commands.demo import FULL, copy_pretrained
from nsverify.nn import load_library
from nsverify.planning.simulate import Simulation, clopper_pearson, true_letters
from nsverify.report.plots import _figure, _run_legend, _runs, _save, _workspace
from nsverify.spec import Task, load_task
from nsverify.training.transfer import missing_pairs

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs"
PRETRAINED = SPECS / str(FULL.pretrained)  # the demo's shipped networks
TRAINING = ("dubins", "dubins_c0", "dubins_c1")
UNSEEN = ("dubins_c2", "dubins_c3", "dubins_c4", "dubins_c5", "dubins_c6")
TRANSFER_EPISODES = 80  # the paper's (and simulate's default)
DRAWN = 40  # runs drawn per panel


# ----------------------------------------------------------------- shared with study3.py

def say(text: str) -> None:
    print(f"\n=== {text}", flush=True)


def run(argv: Sequence[str], name: str, timings: dict[str, float],
        ok: Callable[[int], bool] = lambda code: code == 0) -> int:
    """``nsverify ARGV`` in this process, timed into ``timings[name]``."""
    say(f"{name}: nsverify {' '.join(argv)}")
    start = time.perf_counter()
    code = cli(list(argv))
    timings[name] = time.perf_counter() - start
    if not ok(code):
        raise SystemExit(f"{name} failed with exit status {code}")
    return code


def certified_library(work: Path, workers: int, timings: dict[str, float]) -> Path:
    """A copy of the shipped networks, certified by ``check-library``, and a signing key
    ``work/key``; the verification cache lives in the temporary folder too."""
    os.environ["NSVERIFY_CACHE_DIR"] = str(work / "cache")
    lib = work / "library"
    copy_pretrained(PRETRAINED, lib)
    run(["check-library", str(lib), "--spec", str(SPECS / "dubins.toml"), "--workers",
         str(workers)], "check-library (certify the shipped library)", timings)
    run(["keygen", "-o", str(work / "key")], "keygen", timings)
    return lib


@contextmanager
def kept_simulation() -> Iterator[dict[str, Any]]:
    """While open, the simulate command's task, runtime (``ComposedPlanner``, with its
    ``RuntimeTransfer`` session as ``.transfer``) and ``Simulation`` are kept."""
    import nsverify.commands.simulate as command

    kept: dict[str, Any] = {}
    inner = command.simulate

    def keep(task: Task, runtime: Any, *args: Any, **kwargs: Any) -> Simulation:
        kept.update(task=task, runtime=runtime)
        kept["sim"] = inner(task, runtime, *args, **kwargs)
        return kept["sim"]  # type: ignore[no-any-return]

    command.simulate = keep  # type: ignore[assignment]
    try:
        yield kept
    finally:
        command.simulate = inner


def simulate(plan: Path, lib: Path, spec: Path, work: Path, episodes: int, name: str,
             timings: dict[str, float], transfer_out: Path | None = None) -> dict[str, Any]:
    """``nsverify simulate`` (with ``--transfer`` when ``transfer_out`` is given); returns
    the kept task, runtime and runs, and its summary JSON as ``summary`` (``sim`` is missing if the
    command failed, e.g. when a transfer could not be certified)."""
    summary = work / f"{name}.summary.json"
    argv = ["simulate", str(plan), "--library", str(lib), "--spec", str(spec),
            "--public-key", str(work / "key.pub"), "--episodes", str(episodes),
            "--summary", str(summary)]
    if transfer_out is not None:
        argv += ["--transfer", "--transfer-out", str(transfer_out), "--certificate",
                 str(lib / "certificate.json"), "--transfer-episodes", str(TRANSFER_EPISODES)]
    with kept_simulation() as kept:
        code = run(argv, name, timings, ok=lambda _: True)
    kept["code"] = code
    if code == 0:
        kept["summary"] = json.loads(summary.read_text())
        assert kept["summary"]["successes"] == int(kept["sim"].success.sum())
    return kept


def replay(kept: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The runtime's cells q [E, H+1] and plan DFA states s [E, H+1] along the kept runs
    (q = abs(x_k); s from δ(s0, L̂(q0)), then s ← δ(s, L̂(q')), as ComposedPlanner does),
    and the mask of the recorded points; the pair applied at step k is
    (q_k, Γ̂_k(q_k, s_k))."""
    task, plan, traj = kept["task"], kept["runtime"].plan, kept["sim"].trajectories
    valid = ~np.isnan(traj[:, :, 0])
    q = np.zeros(valid.shape, dtype=np.int64)
    q[valid] = task.state_grid.abs(traj[valid])
    s = np.zeros_like(q)
    s[:, 0] = plan.start_states(q[:, 0])
    for k in range(q.shape[1] - 1):
        s[:, k + 1] = np.where(valid[:, k + 1], plan.delta[s[:, k], plan.labels[q[:, k + 1]]],
                               s[:, k])
    return q, s, valid


def rate(wins: int, total: int) -> str:
    low, high = clopper_pearson(wins, total)
    return f"{wins}/{total} = {wins / total:.3f} [{low:.3f}, {high:.3f}]"


def first_goal_visit(task: Task, sim: Simulation) -> np.ndarray:
    """[E]: the step of each run's first point in the goal region (true labels), -1 if
    it never gets there."""
    traj = sim.trajectories
    valid = ~np.isnan(traj[:, :, 0])
    goal = np.zeros(valid.shape, dtype=bool)
    goal[valid] = true_letters(task, traj[valid], ("goal",)) == 1
    return np.where(goal.any(axis=1), goal.argmax(axis=1), -1)


def path_lengths(sim: Simulation, first: np.ndarray) -> np.ndarray:
    """[E]: metres driven in x-y (sum of Euclidean step lengths) until the first goal
    visit; NaN for runs that never reach the goal."""
    steps = np.linalg.norm(np.diff(sim.trajectories[:, :, :2], axis=1), axis=2)
    before = np.arange(steps.shape[1])[None, :] < first[:, None]
    out = np.where(before, np.nan_to_num(steps), 0.0).sum(axis=1)
    return np.where(first >= 0, out, np.nan)


def box_text(box: Any) -> str:
    """[x0, x1] x [y0, y1] in metres, the 1e-9 offsets of the specs rounded away."""
    def r(v: float) -> str:
        return f"{round(v, 6):g}"
    return (f"[{r(box.lower[0])}, {r(box.upper[0])}]x[{r(box.lower[1])}, "
            f"{r(box.upper[1])}]")


def draw(panels: Sequence[tuple[Task, Simulation, str]], path: Path, title: str,
         decorate: Callable[[Any, int], None] | None = None) -> None:
    """One row of workspace panels (each its own task's obstacles), runs coloured by
    outcome, one legend; drawn with the helpers of nsverify.report.plots that ``simulate
    --plot`` uses."""
    plt = _figure()
    n, width, left, right, gap = len(panels), 3.9 * len(panels) + 2.3, 0.06, 0.86, 0.18
    side = width * (right - left) / (n + gap * (n - 1))  # square panels (equal aspect)
    lines = max(heading.count("\n") for *_, heading in panels) + title.count("\n") + 2
    above = 0.3 + 0.19 * lines  # inches for the titles above the panels
    height = side + above + 0.6  # and for the x label below
    fig, axes = plt.subplots(1, n, figsize=(width, height), squeeze=False)
    fig.subplots_adjust(left=left, right=right, wspace=gap, top=1 - above / height,
                        bottom=0.6 / height)
    for i, (ax, (task, sim, heading)) in enumerate(zip(axes[0], panels, strict=True)):
        _workspace(ax, task)
        _runs(ax, task, sim.trajectories, sim.success, DRAWN)
        if decorate is not None:
            decorate(ax, i)
        ax.set_title(heading, fontsize=8)
        if i:
            ax.set_ylabel("")
    _run_legend(axes[0, -1])
    fig.suptitle(title, fontsize=10)
    _save(fig, path)


# ---------------------------------------------------------------------------- study 2

def _missing_before_goal(kept: dict[str, Any], first: np.ndarray) -> np.ndarray:
    """[E]: distinct (q, P) the runtime applied before each run's first goal visit that
    the shipped library lacks (-1 for runs that never reach the goal)."""
    q, s, _ = replay(kept)
    policy = kept["runtime"].plan.policy
    known = set(kept["runtime"].library.entries)
    out = np.full(len(first), -1)
    for e in np.flatnonzero(first >= 0):
        ks = np.arange(first[e])
        pairs = set(zip(q[e, ks].tolist(), policy[ks, q[e, ks], s[e, ks]].tolist(),
                        strict=True))
        out[e] = len(pairs - known)
    return out


def _same_as(task: Task, training: dict[str, Task]) -> str | None:
    """The training workspace with exactly ``task``'s obstacles, if any."""
    mine = sorted(box_text(b) for b in task.regions()["obs"])
    return next((name for name, t in training.items()
                 if mine == sorted(box_text(b) for b in t.regions()["obs"])), None)


def _obstacles(task: Task, training: dict[str, Task]) -> str:
    static = {box_text(b) for b in training["dubins"].regions()["obs"][:2]}
    text = ", ".join(b for b in (box_text(b) for b in task.regions()["obs"])
                     if b not in static)
    same = _same_as(task, training)
    return text + (f" (= training workspace {same})" if same else "")


def _median(values: np.ndarray) -> str:
    return f"{np.median(values):.0f}" if len(values) else "-"


def _row(name: str, task: Task, training: dict[str, Task], kept: dict[str, Any],
         reachable: int, timings: dict[str, float]) -> list[str]:
    session = kept["runtime"].transfer if "runtime" in kept else None
    added = len(session.added) if session is not None else 0
    failed = len(session.failed) if session is not None else 0
    transfer_s = f"{session.seconds:.1f}" if session is not None else "-"
    common = [name, _obstacles(task, training), f"{timings[f'plan {name}']:.1f}",
              str(reachable), str(added), transfer_s, f"{timings[f'simulate {name}']:.1f}",
              str(failed)]
    if kept["code"] != 0:
        return [*common, f"simulate exited {kept['code']}", "-", "-"]
    first = first_goal_visit(task, kept["sim"])
    missing = _missing_before_goal(kept, first)
    reached = first >= 0
    summary = kept["summary"]
    return [*common, rate(summary["successes"], summary["runs"]),
            f"{summary['value_min']:.4f}",
            f"{_median(first[reached])} / {_median(missing[reached])}"]


def study_arguments(description: str) -> argparse.Namespace:
    """The options Studies 2 and 3 share."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--episodes", type=int, default=1000, help="closed-loop runs per "
                                                                   "workspace")
    parser.add_argument("--workers", type=int, default=2,
                        help="processes for check-library and plan")
    parser.add_argument("--quick", action="store_true",
                        help="100 runs per workspace (a smoke run)")
    return parser.parse_args()


def main() -> int:
    args = study_arguments(__doc__.splitlines()[0])
    episodes = 100 if args.quick else args.episodes
    training = {name: load_task(SPECS / f"{name}.toml") for name in TRAINING}
    timings: dict[str, float] = {}
    rows, panels = [], []
    counts: dict[str, tuple[int, str]] = {}  # name: (missing (reachable), transferred)
    optimistic: list[str] = []  # the rate's interval lies below V̂_0
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        lib = certified_library(work, args.workers, timings)
        size = len(json.loads((lib / "manifest.json").read_text())["entries"])
        for name in UNSEEN:
            spec = SPECS / f"{name}.toml"
            plan = work / f"{name}.plan"
            run(["plan", str(spec), "--library", str(lib), "--certificate",
                 str(lib / "certificate.json"), "--key", str(work / "key"), "-o", str(plan),
                 "--all-pairs", "--workers", str(args.workers)], f"plan {name}", timings)
            kept = simulate(plan, lib, spec, work, episodes, f"simulate {name}", timings,
                            transfer_out=work / f"library-{name}")
            task = load_task(spec)
            start = time.perf_counter()
            reachable = len(missing_pairs(task, load_library(lib, task.state_grid,
                                                             task.controller_grid)))
            timings[f"missing_pairs {name}"] = time.perf_counter() - start
            rows.append(_row(name, task, training, kept, reachable, timings))
            counts[name] = (reachable, rows[-1][4])
            if kept["code"] == 0 and (kept["summary"]["clopper_pearson_95"][1] <
                                      kept["summary"]["value_mean_over_runs"]):
                optimistic.append(name)
            if kept["code"] == 0:
                grown = len(json.loads((work / f"library-{name}" / "manifest.json")
                                       .read_text())["entries"])
                assert grown == size + len(kept["runtime"].transfer.added), (grown, size)
                wins = int(kept["sim"].success.sum())
                same = _same_as(task, training)
                tag = f"obstacles of {same}" if same else "unseen"
                panels.append((task, kept["sim"],
                               f"{name} ({tag}): {wins}/{len(kept['sim'].success)} runs "
                               f"satisfy\n{len(kept['runtime'].transfer.added)} networks "
                               f"transferred (first {DRAWN} runs drawn)"))
            print(" | ".join(rows[-1]), flush=True)
    rows.append(["paper W2 (Study#2)", "(a figure)", "-", "-", "28 along the one 35-step "
                 "trajectory shown", "10.5", "-", "-", "not reported (all drawn "
                 "trajectories satisfy)", "-", "35 / 28"])
    if panels:
        draw(panels, RESULTS / "study2.png",
             "Study 2: the library trained on dubins, dubins_c0, dubins_c1 (Alg. 4) in unseen "
             "workspaces, missing networks transferred at runtime (Alg. 5), true kernel\n"
             "each run is drawn to its end: the goal must be reached and the obstacles "
             "avoided up to step 40, so runs go on after the goal")
    notes = [
        f"library: the shipped specs/pretrained/dubins, {size:,} networks (1 hidden layer of 6 "
        "ReLUs) trained by Alg. 4 on the plans of dubins, dubins_c0 and dubins_c1, certified "
        f"by check-library in {timings['check-library (certify the shipped library)']:.0f} s "
        "in this run; the paper's NN_part: 658 networks (1 hidden layer of 6) trained on one "
        "workspace W1 by 800 PPO episodes each (2368 s in all), five unseen W2 ... W6",
        "obstacles: besides the static walls [0, 5]x[0, 0.5] and [1, 3.5]x[4.5, 5] (x-y "
        "boxes in m); dubins_c3 has the obstacles of the training workspace dubins (only its "
        "name differs), a control: of the pairs its plan uses on the reachable set "
        f"{counts['dubins_c3'][0]} are missing, and {counts['dubins_c3'][1]} were "
        "transferred for the states the runs reached outside that set",
        "missing (reachable): missing_pairs -- the pairs Γ̂ selects on the product states "
        "reachable from X0 through the transitions Σ̂ stores (mass > 1e-6 from the cell "
        "centres under the centre controllers) that the shipped library lacks; the runs "
        "also reach states outside that set (a run from a cell's corner is up to 0.25 m "
        "from where Σ̂ starts it), and those pairs are transferred too",
        "plan s: the `plan --all-pairs` call (exact certificate check, or the cached one "
        "after the first plan of the run; Σ̂ over all 240 partitions; DP; signing)",
        f"networks transferred: the pairs the plan selected during the {episodes} runs that "
        f"the shipped library lacks, each moved from its nearest library network (Dist, "
        f"α1 = α2 = 1), fine-tuned by {TRANSFER_EPISODES} PPO episodes, projected, certified "
        "and verified by the trusted checker (RuntimeTransfer); transfer s is the time in "
        "RuntimeTransfer (training + projection + certification + checker), summed over "
        "the steps at which new pairs came up",
        "simulate s: the whole `simulate --transfer` call -- plan signature, hash and label "
        f"checks, loading the library, the {episodes} batched runs of 40 steps (which include "
        "the transfer), writing the new library version with its certificate (the old "
        "entries copied from the input certificate), and the summary; no plot",
        "failed transfers: networks that could not be certified (the run would stop with "
        "an error: the runtime never applies an uncertified network)",
        f"satisfaction: {episodes} runs from uniform points of X0 on the true kernel, "
        "judged on the true labels; 95% Clopper-Pearson interval.  min V̂_0: the smallest "
        "planned value over the 8 initial cells (abstract model, centre controllers; not a "
        "guarantee, the Theorem 1 bound is vacuous for this library)",
        f"V̂_0 against the rate: in {', '.join(optimistic) or 'no workspace'} the "
        "interval lies below V̂_0 averaged over the runs' start cells (simulate's warning: "
        "Σ̂ is built from cell centres under centre controllers, on 0.5 m cells for "
        "σ = 0.05 m); dubins_c3, whose reachable set needs no transferred network, shows "
        "how much of the gap is the abstraction's rather than the transfer's",
        "steps / missing: per run that reaches the goal, the steps until its first visit to "
        "the goal region and the distinct networks applied until then that the shipped "
        "library lacks (medians over those runs); the runs continue afterwards (the "
        "formula's G[0,40] !obs holds to step 40)",
        "paper row: Study#2 reports, for W2, one 35-step trajectory using 28 networks not "
        "in NN_part, trained in 10.5 s (Keras PPO, 80 episodes, one Intel i9); it reports "
        "no satisfaction rate or V̂_0",
        *[f"time: {k}: {v:.1f} s" for k, v in timings.items()]]
    emit("study2", "Study 2: unseen Dubins workspaces with runtime transfer (Alg. 4 + 5)",
         ["workspace", "obstacles (x-y, m)", "plan s", "missing (reachable)",
          "networks transferred",
          "transfer s", "simulate s", "failed transfers", "satisfaction [95% CP]",
          "min V̂_0", "steps to goal / missing nets used (median per run)"],
         rows, notes, facts=_facts(rows[:-1]), repeats=1,
         threads=f"plan / simulate --workers {args.workers}; torch and BLAS defaults")
    return 0


def _facts(rows: list[list[str]]) -> dict[str, str]:
    """The ranges README.md quotes, over the unseen workspaces (not the control c3)."""
    unseen = [r for r in rows if r[0] != "dubins_c3"]
    if not unseen:
        return {}
    moved = [int(r[4]) for r in unseen]
    seconds = [float(r[5]) for r in unseen]
    rates = [float(r[8].split("= ")[1].split()[0]) for r in unseen]
    worst = unseen[rates.index(min(rates))]
    return {"workspaces": ", ".join(r[0].replace("dubins_", "") for r in unseen),
            "transferred": f"{min(moved)}-{max(moved)}",
            "transfer_seconds": f"{min(seconds):.1f}-{max(seconds):.1f} s",
            "satisfaction": f"{min(rates):.3f}-{max(rates):.3f}",
            "worst": f"{worst[0].replace('dubins_', '')}: {worst[8].split('= ')[1]}",
            "value_min": f"{min(float(r[9]) for r in unseen):.4f}"}


if __name__ == "__main__":
    sys.exit(main())
