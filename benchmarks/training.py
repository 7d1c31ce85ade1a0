"""Training benchmark: ``nsverify train`` end to end, beside the paper and stable-baselines3.

What an *episode* is matters for every row (docs/spec.md, ``[training].episode``): with
the shipped specs' ``"cell"`` episodes and ``steps = 1`` an episode is ONE transition
from a uniform state of the network's cell q (the one-step reward); the paper's episode
is a rollout of H steps of the closed loop under the network (``episode = "rollout"``,
``steps = H``; here it also ends when the state leaves X).  Rows:

* **paper job**: 658 Dubins networks (3 inputs, one hidden layer of 6; a seeded sample
  of the pairs the Γ̂ of ``specs/dubins.toml`` uses, Alg. 4), 10 PPO / projection rounds,
  final projection, exact certification, the trusted checker's confirmation, library
  written -- ``nsverify train --pairs FILE --workers W`` in a fresh process, once with
  the spec's setting (80 one-transition episodes) and once with the paper's (800
  rollouts of H = 40 steps).  Paper: 2368 s.  One run each (too long to repeat).
* **256 networks, the performance case**: ``nsverify train SPEC --pairs all --workers W``
  on ``specs/dubins.toml`` with the state grid 8 x 8 x 4 (256 cells) and ONE controller
  partition (the whole controller space, so that ``--pairs all`` is exactly 256
  networks; X0 and the goal moved onto the 0.625 m grid), end to end in a fresh process
  (start-up and torch import included): ``--cli-repeats`` runs of the spec's setting
  (goal <= 30 s on 2 quiet cores), one of the paper's setting.
* **where the time goes** in that case: CPU seconds per phase of Alg. 1 measured in this
  process on ``--phase-networks`` of the 256 networks (one worker), the start-up of a
  fresh process, and the checker's re-verification of the 256-entry certificate.
* **PPO only against stable-baselines3** (one thread each, this process): the SAME work
  per network -- 80 one-transition episodes, 80 environment steps, 5 updates of 16
  samples x 10 epochs x 1 minibatch (50 gradient steps), the same hyper-parameters --
  batched here (``--ours-networks`` at once) against one SB3 ``PPO`` per network
  (``--sb3-networks``); the ratio of per-network times with construction excluded (and,
  in its own row, included) on both sides, after one untimed warm-up on each side.
* runtime transfer (Alg. 5): 28 pairs that ``specs/dubins_c0.toml``'s plan uses and the
  658-network library lacks, 80 episodes each, projected, certified and written as a new
  library version (paper: 10.5 s), in this warm process.
* the projection backends on ``--backend-networks`` pairs: LP (Prop. 2) vs QP.

Run:  python benchmarks/training.py [--workers 2] [--networks 658] [--paper-networks N]
      [--cli-repeats 3] [--repeats 3] [--quick]
``--paper-networks`` sizes (0 skips) the paper-setting job, the longest row; ``--quick``
runs a small version of every row, for development (not a result).  The full run is
about 360 CPU seconds, two thirds of them in the nsverify train jobs on 2 workers: about
4 minutes of wall time on 2 quiet cores, 9.4 minutes measured at load 4-6.5.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import Timing, child, emit, goal, limit_threads, load, timed

from nsverify.spec import Task, load_task
from nsverify.training import formal, ppo
from nsverify.training.env import cells_of, dynamics_of, generators, reward
from nsverify.training.formal import TrainOptions, train_chunk
from nsverify.training.transfer import transfer_missing, used_pairs

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "dubins.toml"
RUNTIME = ROOT / "specs" / "dubins_c0.toml"
HORIZON = 40  # [task].horizon of specs/dubins.toml: the paper's rollout length H
PAPER_TRAINING = f'episodes = 800\nsteps = {HORIZON}\nepisode = "rollout"'
EPISODE = ("an episode here is ONE transition from a uniform state of the network's cell "
           "q, rewarded r(x, u) = -w1 c(x, u) - w2 ||u - κ(x)|| (spec keys training.episode "
           "= \"cell\", steps = 1, the shipped specs' setting); the paper's episode is a "
           "rollout of H = 40 steps of the closed loop under the network from a sampled "
           "state of q (episode = \"rollout\", steps = 40; here it also ends when the state "
           "leaves X)")
Row = list[str]


@dataclass(frozen=True)
class Run:
    """One ``nsverify train`` in a fresh process and what its library says."""

    seconds: float
    cpu: float  # user + system seconds of the process and its workers
    trained: int
    certified: int
    j_centre: float
    j_trained: float


# -- the specs -------------------------------------------------------------------------


def _replace(text: str, old: str, new: str) -> str:
    if text.count(old) != 1:
        raise SystemExit(f"specs/dubins.toml changed: {old!r} is not there once")
    return text.replace(old, new)


def paper_setting(text: str) -> str:
    """A spec text with the paper's [training]: 800 rollouts of H steps."""
    return _replace(text, "\nepisodes = 80\n", f"\n{PAPER_TRAINING}\n")


def grid_884(text: str) -> str:
    """specs/dubins.toml on 8 x 8 x 4 cells and one controller partition (256 pairs)."""
    text = _replace(text, "cells = [10, 10, 8]", "cells = [8, 8, 4]")
    text = _replace(text, "cells = [[2, 2, 2, 30]]", "cells = [[1, 1, 1, 1]]")
    text = _replace(text, "{ lower = [0.5, 1.0, 0.0], upper = [1.0, 1.5,",
                    "{ lower = [0.625, 1.25, 0.0], upper = [1.25, 1.875,")
    return _replace(text, "goal = [ { lower = [4.0, 4.5, 0.0]",
                    "goal = [ { lower = [3.75, 4.375, 0.0]")


# -- nsverify train in a fresh process ---------------------------------------------------


def cli_train(spec: Path, pairs: str, workers: int, out: Path) -> Run:
    argv = [sys.executable, "-m", "nsverify", "train", str(spec), "-o", str(out), "--pairs",
            pairs, "--workers", str(workers), "--force"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, check=False, **child())
    seconds = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} exited {done.returncode}:\n{done.stdout[-3000:]}"
                         f"\n{done.stderr[-3000:]}")
    summary = json.loads((out / "training.json").read_text())["summary"]
    return Run(seconds, cpu, summary["trained"], summary["certified"],
               summary["mean_j_centre"], summary["mean_j_trained"])


def _job_row(label: str, run: Run, setting: str, workers: int, paper: str) -> Row:
    return [label, f"{run.certified}/{run.trained} certified and confirmed", setting,
            f"{run.seconds:.1f} (n=1)", f"{run.seconds / run.trained * 1e3:.0f}", paper,
            f"{workers} workers, {run.cpu:.0f} CPU s; mean J {run.j_centre:.3f} (κ) -> "
            f"{run.j_trained:.3f}"]


def _setting(config: Any) -> str:
    if config.episode == "rollout":
        return (f"{config.episodes} rollouts of up to {config.steps} steps, {config.max_iter} "
                "rounds")
    return f"{config.episodes} one-transition episodes, {config.max_iter} rounds"


# -- where the time goes ------------------------------------------------------------------


ENUMERATION = "intermediate Π_P: region enumeration"
LP = "intermediate Π_P: the LP (its rows, scipy linprog / HiGHS)"
PROJECTION_REST = "intermediate Π_P: the rest (folding, the inside test, loading layers)"
PPO_PHASE = "PPO (batched, all rounds)"
FINAL = "final projection + exact certification + split-tree proof"


@contextlib.contextmanager
def phase_clock() -> Iterator[Counter[str]]:
    """CPU seconds spent in Alg. 1's phases (formal.py's calls), while the block runs."""
    spent: Counter[str] = Counter()
    names = ("train", "enumerate_regions", "projector", "_certify", "_project_batch")
    saved = {name: getattr(formal, name) for name in names}

    def clocked(key: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def run(*args: Any, **kwargs: Any) -> Any:
            start = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[key] += time.process_time() - start
        return run

    formal.train = clocked(PPO_PHASE, saved["train"])
    formal.enumerate_regions = clocked(ENUMERATION, saved["enumerate_regions"])
    formal.projector = lambda name: clocked(LP, saved["projector"](name))
    formal._certify = clocked(FINAL, saved["_certify"])
    formal._project_batch = clocked(PROJECTION_REST, saved["_project_batch"])
    try:
        yield spent
    finally:
        for name, fn in saved.items():
            setattr(formal, name, fn)
        spent[PROJECTION_REST] -= spent[ENUMERATION] + spent[LP]


def _startup() -> tuple[float, float, float]:
    """Wall seconds of a fresh ``python -c pass``, ``python -m nsverify --help`` and
    ``python -c "import torch, scipy.optimize"`` (what each training worker imports)."""
    def wall(argv: list[str]) -> float:
        start = time.perf_counter()
        subprocess.run(argv, capture_output=True, check=True)
        return time.perf_counter() - start

    return (wall([sys.executable, "-c", "pass"]),
            wall([sys.executable, "-m", "nsverify", "--help"]),
            wall([sys.executable, "-c", "import torch, scipy.optimize"]))


def phase_rows(task: Task, count: int, lib: Path, spec: Path) -> tuple[list[Row], str]:
    from nsverify.checker import check_certificate

    pairs = [(q, 0) for q in range(count)]
    train_chunk((task, pairs[:1], task.training, TrainOptions()))  # warm-up: imports
    start = time.process_time()
    with phase_clock() as spent:
        for part in formal.chunks(pairs, TrainOptions().chunk):
            train_chunk((task, part, task.training, TrainOptions()))
    total = time.process_time() - start
    spent["the rest of Alg. 1 (held-out J, bookkeeping)"] = total - sum(spent.values())
    bare, cli, torch_s = _startup()
    report = check_certificate(lib / "certificate.json", lib, spec)
    rows = [[f"  {key}", f"{count}", "", f"{value:.2f} CPU s", f"{value / count * 1e3:.1f}",
             f"{value / total:.0%} of Alg. 1", "1 process"] for key, value in spent.most_common()]
    rows += [["  start-up of a fresh python / nsverify --help / import torch, scipy.optimize",
              "", "", f"{bare:.2f} / {cli:.2f} / {torch_s:.2f}", "", "",
              "each training worker pays the torch import"],
             ["  trusted checker re-verifies the 256-entry certificate", str(len(report.entries)),
              "", f"{report.seconds:.2f}", f"{report.seconds / len(report.entries) * 1e3:.1f}",
              "verified" if report.verified else "NOT VERIFIED", "1 process"]]
    top = spent.most_common(2)
    share = ", ".join(f"{k} {v / total:.0%}" for k, v in top)
    return rows, share


# -- PPO only: ours and stable-baselines3 --------------------------------------------------


SB3_UPDATE = {"n_steps": 16, "batch_size": 16, "n_epochs": 10, "learning_rate": 0.01,
              "gamma": 0.99, "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0,
              "vf_coef": 0.5, "max_grad_norm": 1.0}


def _ours(task: Task, pairs: list[tuple[int, int]], episodes: int,
          config: Any) -> tuple[Callable[[], Any], Callable[[Any], int]]:
    """(construct, train) of our batched PPO; train returns the transitions it used."""
    options = ppo.PPOOptions()

    def construct() -> Any:
        cells, dyn = cells_of(task, pairs), dynamics_of(task, config)
        learner = ppo.init_learner(generators(0, pairs, 0), task.n, config.hidden, task.m,
                                   options)
        return cells, dyn, learner

    def train(made: Any) -> int:
        cells, dyn, learner = made
        seen = [0]
        original = ppo.update

        def counting(learner: Any, roll: Any, *args: Any, **kwargs: Any) -> None:
            seen[0] += int(roll.alive.sum())
            original(learner, roll, *args, **kwargs)

        ppo.update = counting
        try:
            ppo.train(learner, cells, dyn, generators(0, pairs, 1), episodes, options)
        finally:
            ppo.update = original
        return seen[0]

    return construct, train


def _sb3_env(task: Task, pair: tuple[int, int]) -> Any:
    import gymnasium as gym

    cells, dyn = cells_of(task, [pair]), dynamics_of(task, task.training)

    class OneCell(gym.Env):  # type: ignore[misc]
        """One network's episodes: start uniform in q, one step, the same reward."""

        def __init__(self) -> None:
            self.observation_space = gym.spaces.Box(cells.lower[0], cells.upper[0],
                                                    dtype=np.float64)
            wide = 10 * cells.scale[0]  # SB3 needs a bounded box; far beyond P's inputs
            self.action_space = gym.spaces.Box(cells.offset[0] - wide, cells.offset[0] + wide,
                                               dtype=np.float64)
            self.x = cells.center[0]

        def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
            super().reset(seed=seed)
            self.x = self.np_random.uniform(cells.lower[0], cells.upper[0])
            return self.x.copy(), {}

        def step(self, action: np.ndarray) -> Any:
            r = reward(dyn, cells, self.x[None, None], np.asarray(action)[None, None])
            return self.x.copy(), float(r[0, 0]), True, False, {}

    return OneCell()


def _sb3(task: Task, pairs: list[tuple[int, int]],
         episodes: int) -> tuple[Callable[[], Any], Callable[[Any], int]] | None:
    try:
        from stable_baselines3 import PPO
    except ImportError:
        return None
    import torch

    def construct() -> Any:
        kwargs = {"net_arch": {"pi": list(task.training.hidden), "vf": [16]},
                  "activation_fn": torch.nn.ReLU}
        return [PPO("MlpPolicy", _sb3_env(task, p), policy_kwargs=kwargs, seed=0,
                    device="cpu", verbose=0, **SB3_UPDATE) for p in pairs]

    def train(models: Any) -> int:
        for model in models:
            model.learn(total_timesteps=episodes)
            assert model._n_updates == episodes // 16 * 10, model._n_updates
        return sum(int(m.num_timesteps) for m in models)

    return construct, train


@dataclass(frozen=True)
class Side:
    """One side of the PPO comparison: wall times of construction and training, their
    CPU-time medians (this process: both sides are single-threaded), env steps used."""

    make: Timing
    run: Timing
    make_cpu: float
    run_cpu: float
    steps: int


def _clock(fn: Callable[[], Any]) -> tuple[float, float, Any]:
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - wall, time.process_time() - cpu, out



def interleaved(sides: dict[str, tuple[Callable[[], Any], Callable[[Any], int]]],
                repeats: int) -> dict[str, Side]:
    """Each side's construction and training, timed apart, the sides taking turns in
    every repetition (so that they share the machine's load), after one warm-up each."""
    for construct, train in sides.values():
        train(construct())  # warm-up: lazy imports and first-call initialisation
    rec: dict[str, list[tuple[float, float, float, float, int]]] = {k: [] for k in sides}
    for _ in range(max(repeats, 1)):
        for name, (construct, train) in sides.items():
            mw, mc, made = _clock(construct)
            rw, rc, steps = _clock(partial(train, made))
            rec[name].append((mw, mc, rw, rc, steps))
    return {name: Side(Timing.of([r[0] for r in rows]), Timing.of([r[2] for r in rows]),
                       statistics.median(r[1] for r in rows),
                       statistics.median(r[3] for r in rows), rows[-1][4])
            for name, rows in rec.items()}


def _ppo_row(label: str, side: Side, count: int, episodes: str) -> Row:
    return [label, str(count), episodes, side.run.text(3),
            f"{side.run.median / count * 1e3:.1f} ({side.run_cpu / count * 1e3:.1f} CPU)",
            f"{side.steps // count} env steps / network",
            f"construction {side.make.text(3)} s"]


def ppo_rows(task: Task, pairs: list[tuple[int, int]], count: int,
             repeats: tuple[int, int], facts: dict[str, str]) -> list[Row]:
    """The one-step comparison (``repeats[0]`` interleaved runs) and the paper-setting
    row (``repeats[1]``)."""
    import torch

    torch.set_num_threads(1)
    episodes = task.training.episodes
    work = f"{episodes} x 1 step, 5 updates x 10 epochs x 1 minibatch"
    sides = {"ours": _ours(task, pairs, episodes, task.training)}
    theirs = _sb3(task, pairs[:count], episodes)
    if theirs is not None:
        sides["sb3"] = theirs
    got = interleaved(sides, repeats[0])
    rows = [_ppo_row("PPO only, batched (ours), spec setting", got["ours"], len(pairs), work)]
    if theirs is None:
        rows.append(["PPO only, stable-baselines3 one by one", "-", "", "-", "-",
                     "SB3 not installed: pip install -e '.[peers]'", "skipped"])
    else:
        rows += _sb3_rows(got["ours"], got["sb3"], len(pairs), count, work, repeats[0],
                          facts)
    return [*rows, _paper_ppo_row(task, pairs, repeats[1], facts)]


def _sb3_rows(ours: Side, sb3: Side, n_ours: int, n_sb3: int, work: str, repeats: int,
              facts: dict[str, str]) -> list[Row]:
    cpu = (sb3.run_cpu / n_sb3) / (ours.run_cpu / n_ours)
    wall = (sb3.run.median / n_sb3) / (ours.run.median / n_ours)
    whole = ((sb3.make_cpu + sb3.run_cpu) / n_sb3) / ((ours.make_cpu + ours.run_cpu) / n_ours)
    facts["sb3_ratio"] = (
        f"{cpu:.0f}x: batched PPO trains {n_ours} networks at "
        f"{ours.run_cpu / n_ours * 1e3:.1f} ms CPU per network, stable-baselines3 PPO (one "
        f"model per network) at {sb3.run_cpu / n_sb3 * 1e3:.1f} ms, for the same work per "
        f"network (80 one-transition episodes = 80 environment steps, 5 updates x 10 epochs "
        f"x 1 minibatch of 16), construction excluded on both sides ({whole:.0f}x "
        f"included), one thread each, medians of {repeats} interleaved runs ({wall:.0f}x "
        "in wall time)")
    return [_ppo_row("PPO only, stable-baselines3 one by one, same work", sb3, n_sb3, work),
            ["  throughput ratio SB3 / ours per network: CPU time, construction excluded / "
             "included; wall time", "", "", "", "", f"{cpu:.1f}x / {whole:.1f}x; {wall:.1f}x",
             "medians, runs interleaved"]]


def _paper_ppo_row(task: Task, pairs: list[tuple[int, int]], repeats: int,
                   facts: dict[str, str]) -> Row:
    from dataclasses import replace

    config = replace(task.training, episodes=800, steps=HORIZON, episode="rollout")
    side = interleaved({"ours": _ours(task, pairs, 800, config)}, repeats)["ours"]
    per = side.steps / (len(pairs) * 800)
    facts["paper_rollout_steps"] = (
        f"{per:.1f} steps: the mean length of the paper setting's rollouts (capped at H = "
        f"{HORIZON}, ending early when the car leaves X), over {len(pairs)} of the paper "
        "job's networks trained by PPO alone")
    row = _ppo_row("PPO only, batched (ours), paper setting", side, len(pairs),
                   f"800 rollouts of <= {HORIZON} steps (mean {per:.1f})")
    row[-1] += "; no SB3 row: episode lengths depend on the policy"
    return row


# -- transfer, backends, memory -----------------------------------------------------------


def _missing(have: set[tuple[int, int]], count: int) -> list[tuple[int, int]]:
    runtime = load_task(RUNTIME)
    absent = sorted(used_pairs(runtime) - have)
    picked = np.random.default_rng(1).choice(len(absent), min(count, len(absent)),
                                             replace=False)
    return sorted(absent[i] for i in picked)


def transfer_row(task: Task, lib_path: Path, folder: Path, repeats: int,
                 facts: dict[str, str]) -> Row:
    from nsverify.checker import check_certificate
    from nsverify.nn import load_library

    lib = load_library(lib_path)
    missing = _missing(set(lib.entries), 28)
    outs = iter(range(repeats + 1))

    def once() -> Any:
        return transfer_missing(lib, task, missing, folder / f"transfer{next(outs)}",
                                certificate=lib_path / "certificate.json")

    once()  # warm-up (imports)
    t, out = timed(once, repeats)
    report = check_certificate(out.certificate, out.certificate.parent, RUNTIME)  # type: ignore[attr-defined]
    added = len(out.added)  # type: ignore[attr-defined]
    facts["transfer"] = (f"{t.median:.2f} s (median of {repeats}; min {t.min:.2f} s) for "
                         f"{added} of {len(missing)} missing networks, 80 episodes each, "
                         "projected, certified and written as a new library version "
                         "(paper: 10.5 s)")
    return ["Alg. 5: runtime transfer, 80 episodes, certified, new version written",
            f"{added}/{len(missing)} added", "80 one-transition episodes", t.text(2),
            f"{t.median / max(len(missing), 1) * 1e3:.0f}", "10.5 s (paper)",
            "checker verified" if report.verified else "CHECKER REJECTED"]


def backend_rows(task: Task, subset: list[tuple[int, int]]) -> list[Row]:
    rows = []
    for backend in ("lp", "qp"):
        start = time.perf_counter()
        results = train_chunk((task, subset, task.training, TrainOptions(projection=backend)))
        seconds = time.perf_counter() - start
        ok = [r for r in results if r.certified]
        jt = np.mean([r.j_trained for r in ok])
        rows.append([f"projection {backend}: train + certify", f"{len(ok)}/{len(subset)} "
                     "certified", _setting(task.training), f"{seconds:.1f} (n=1)",
                     f"{seconds / len(subset) * 1e3:.0f}", f"mean J {jt:.4f}", "1 process"])
    return rows


def _peak_mib() -> tuple[float, float]:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return own, kids


# -- main ---------------------------------------------------------------------------------


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--networks", type=int, default=658, help="the paper job's size")
    parser.add_argument("--paper-networks", type=int, default=None,
                        help="the paper job's size in the paper's setting (default: "
                             "--networks; 0 skips it)")
    parser.add_argument("--cli-repeats", type=int, default=3,
                        help="runs of the 256-network case (spec setting)")
    parser.add_argument("--phase-networks", type=int, default=64)
    parser.add_argument("--ours-networks", type=int, default=32)
    parser.add_argument("--sb3-networks", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=3, help="of the in-process timings")
    parser.add_argument("--ppo-repeats", type=int, default=5,
                        help="interleaved runs of the PPO-only comparison (cheap)")
    parser.add_argument("--backend-networks", type=int, default=32)
    parser.add_argument("--quick", action="store_true",
                        help="every row, small (64-network jobs, 1 repeat): not a result")
    args = parser.parse_args()
    if args.quick:
        args.networks, args.cli_repeats, args.phase_networks = 64, 1, 32
        args.sb3_networks, args.repeats, args.backend_networks = 2, 1, 8
        args.ppo_repeats = 1
    if args.paper_networks is None or args.quick:
        args.paper_networks = args.networks
    return args


def _paper_jobs(args: argparse.Namespace, folder: Path, pairs: list[tuple[int, int]],
                facts: dict[str, str]) -> tuple[list[Row], Path]:
    file = folder / "pairs.json"
    file.write_text(json.dumps([list(p) for p in pairs]))
    paper_spec = folder / "dubins_paper.toml"
    paper_spec.write_text(paper_setting(SPEC.read_text()))
    rows = []
    jobs = [(SPEC, "spec", file)]
    if args.paper_networks:
        fewer = folder / "pairs_paper.json"
        keep = np.random.default_rng(2).choice(len(pairs), min(args.paper_networks,
                                                             len(pairs)), replace=False)
        fewer.write_text(json.dumps(sorted([list(pairs[i]) for i in keep])))
        jobs.append((paper_spec, "paper", fewer))
    for spec, tag, chosen in jobs:
        config = load_task(spec).training
        run = cli_train(spec, str(chosen), args.workers, folder / f"lib_{tag}")
        rows.append(_job_row(f"paper job, {tag} setting: nsverify train --pairs FILE",
                             run, _setting(config), args.workers, "2368 s (paper)"))
        facts[f"paper_job_{tag}"] = (
            f"{run.seconds:.0f} s (one run, {load()}; {run.cpu:.0f} CPU s of all its "
            f"processes): {run.trained} Dubins networks "
            f"(3-6-1), {_setting(config)}, {args.workers} workers, end to end "
            f"(PPO, projections, exact certification, the checker's confirmation; "
            f"{run.certified} certified); paper: 2368 s for 658 networks x 800 episodes")
    return rows, folder / "lib_spec"


def _case_256(args: argparse.Namespace, folder: Path,
              facts: dict[str, str]) -> tuple[list[Row], Path, Task]:
    spec = folder / "dubins_884.toml"
    spec.write_text(grid_884(SPEC.read_text()))
    paper = folder / "dubins_884_paper.toml"
    paper.write_text(paper_setting(grid_884(SPEC.read_text())))
    task = load_task(spec)
    assert task.state_grid.n_cells * task.controller_grid.n_partitions == 256
    runs: list[Run] = []
    t, _ = timed(lambda: runs.append(cli_train(spec, "all", args.workers, folder / "lib884")),
                 args.cli_repeats)
    one = runs[-1]
    rows = [["256 networks (8x8x4, 1 partition): nsverify train --pairs all, spec setting",
             f"{one.certified}/{one.trained} certified and confirmed", _setting(task.training),
             t.text(1), f"{t.median / 256 * 1e3:.0f}", "goal <= 30 s (2 quiet cores)",
             f"{args.workers} workers, fresh process, {_cpu(runs)} CPU s; mean J "
             f"{one.j_trained:.4f}"]]
    facts["cli_256"] = (f"{t.min:.1f} s min / {t.median:.1f} s median of {t.repeats} ({load()};"
                        f" {_cpu(runs)} CPU s of all its processes): nsverify train --pairs all "
                        f"--workers {args.workers} on specs/dubins.toml with 8 x 8 x 4 cells and "
                        f"one controller partition (256 networks, {_setting(task.training)}), "
                        "end to end in a fresh process")
    facts["goal"] = goal(f"train --pairs all, 256 networks (8 x 8 x 4 cells), {args.workers} "
                         "workers", t.median, 30, "s", runs=t.repeats,
                         void="--quick" if args.quick else None)
    run = cli_train(paper, "all", args.workers, folder / "lib884p")
    config = load_task(paper).training
    rows.append(["256 networks: the same, paper setting", f"{run.certified}/{run.trained} "
                 "certified and confirmed", _setting(config), f"{run.seconds:.1f} (n=1)",
                 f"{run.seconds / 256 * 1e3:.0f}", "", f"{run.cpu:.0f} CPU s; mean J "
                 f"{run.j_trained:.4f}"])
    facts["cli_256_paper"] = (f"{run.seconds:.1f} s (one run): the same 256 networks with "
                              f"{_setting(config)}")
    return rows, folder / "lib884", task


def _cpu(runs: list[Run]) -> str:
    return "/".join(f"{r.cpu:.0f}" for r in runs)


def main() -> int:
    args = _arguments()
    threads = limit_threads(1)
    task = load_task(SPEC)
    used = sorted(used_pairs(task))
    rng = np.random.default_rng(0)
    pairs = sorted(used[i] for i in rng.choice(len(used), min(args.networks, len(used)),
                                               replace=False))
    facts = {"episode": EPISODE}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rows, lib = _paper_jobs(args, folder, pairs, facts)
        case, lib884, task884 = _case_256(args, folder, facts)
        phases, share = phase_rows(task884, args.phase_networks, lib884,
                                   folder / "dubins_884.toml")
        rows += [*case, ["  where the time goes (spec setting)", "", "", "", "", "", ""],
                 *phases]
        rows += ppo_rows(task, pairs[:args.ours_networks], args.sb3_networks,
                         (args.ppo_repeats, args.repeats), facts)
        rows.append(transfer_row(task, lib, folder, args.repeats, facts))
        rows += backend_rows(task, pairs[:args.backend_networks])
    own, kids = _peak_mib()
    rows.append(["peak memory (max RSS): this process / largest child", "", "", "", "",
                 f"{own:.0f} MiB / {kids:.0f} MiB", ""])
    facts["cli_256_phases"] = f"of Alg. 1's CPU time in the 256-network case: {share}"
    notes = _notes(args, threads)
    emit("training", "nsverify train: Dubins 3-6-1 networks, end to end and PPO only",
         ["measurement", "networks", "episodes", "s (min / median)", "per network (ms)",
          "paper / peer", "notes"], rows, notes, facts=facts, threads=threads,
         repeats=f"{args.cli_repeats} runs of the 256-network case, {args.ppo_repeats} "
                 f"interleaved of the PPO-only comparison, {args.repeats} of the other "
                 "in-process timings (after a warm-up), 1 of the paper jobs and backends")
    return 0


def _notes(args: argparse.Namespace, threads: str) -> list[str]:
    notes = [f"episode: {EPISODE}.",
             "The 256-network spec is specs/dubins.toml with state_space.cells = (8, 8, 4), "
             "controller_space.cells = ((1, 1, 1, 1)) (one partition: K' in (-0.1, 0.1)^3, "
             "b' in (-1.5, 1.5)), X0 (0.625, 1.25) x (1.25, 1.875) and the goal's lower corner "
             "(3.75, 4.375) on the 0.625 m grid; --pairs all = 256 x 1 networks.",
             f"Paper setting: training table {PAPER_TRAINING.replace(chr(10), ', ')} (H = "
             "task.horizon); everything else as in the spec.",
             "nsverify train rows: a fresh process each (python start-up, imports and the "
             "workers' torch import included), the library written to a temporary folder.",
             "PPO-only rows: ours batched, SB3 one PPO model per network; both one thread; "
             "construction = building the networks / the SB3 models (env included); ours "
             "also computes the partition hinge loss (its Jacobian) that SB3 lacks; SB3 "
             "runs float32, ours float64.",
             f"threads: {threads}; --workers {args.workers} processes for nsverify train."]
    if args.quick:
        notes.insert(0, "QUICK RUN (--quick): small sizes, one repetition; not a result.")
    return notes


if __name__ == "__main__":
    sys.exit(main())
