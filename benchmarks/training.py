"""Training benchmark (issue 10): ``nsverify train``'s machinery beside the paper's figures.

Rows:

* the paper's job: 658 local networks (Dubins, 3 inputs, one hidden layer of 6), 800 PPO
  episodes each, ``max_iter`` = 10 PPO / projection rounds, final projection and exact
  certification, library and certificate written -- on ``--workers`` processes (paper:
  2368 s; target <= 120 s on 2 cores).  The 658 pairs are a seeded sample of the pairs
  the Γ̂ of ``specs/dubins.toml`` uses (Alg. 4).
* PPO throughput against stable-baselines3: the same networks, same episodes, PPO only
  (no projection), batched here vs one SB3 ``PPO`` model per network, side by side in
  this run on a subset (target >= 20x).  Skipped with a note when SB3 is absent.
* runtime transfer (Alg. 5): 28 pairs that ``specs/dubins_c0.toml``'s plan uses and the
  library lacks, 80 episodes each, projected and certified, new library version written
  (paper: 10.5 s; target <= 2 s), in this warm process.
* the projection backends on a subset: LP (Prop. 2) vs QP (Euclidean), time and mean J.
* peak memory (max RSS of this process and of its workers).

Run:  python benchmarks/training.py [--workers 2] [--networks 658] [--sb3-networks 4]
"""

from __future__ import annotations

import argparse
import contextlib
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from nsverify.checker import check_certificate
from nsverify.parallel import ordered_map
from nsverify.spec import Task, load_task
from nsverify.training.env import cells_of, dynamics_of, generators
from nsverify.training.formal import PairResult, TrainOptions, chunks, train_chunk
from nsverify.training.ppo import PPOOptions, init_learner, train
from nsverify.training.transfer import transfer_missing, used_pairs, write_library

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "dubins.toml"
RUNTIME = ROOT / "specs" / "dubins_c0.toml"


def _library_job(task: Task, pairs: list[tuple[int, int]], workers: int, options: TrainOptions,
                 folder: Path) -> tuple[float, list[PairResult]]:
    start = time.perf_counter()
    jobs = [(task, part, task.training, options) for part in chunks(pairs, options.chunk)]
    with contextlib.closing(ordered_map(train_chunk, jobs, workers)) as outcomes:
        results = [r for part in outcomes for r in part]
    ok = [r for r in results if r.network is not None and r.record is not None]
    write_library(folder, task, [(r.q, r.p) for r in ok], [r.network for r in ok],  # type: ignore[misc]
                  [r.record for r in ok], {"command": "benchmark"})  # type: ignore[misc]
    return time.perf_counter() - start, results


def _batched_ppo(task: Task, pairs: list[tuple[int, int]], episodes: int) -> float:
    import torch

    torch.set_num_threads(1)
    cells, options = cells_of(task, pairs), PPOOptions()
    dyn = dynamics_of(task, task.training)
    learner = init_learner(generators(0, pairs, 0), task.n, task.training.hidden, task.m,
                           options)
    start = time.perf_counter()
    train(learner, cells, dyn, generators(0, pairs, 1), episodes, options)
    return time.perf_counter() - start


def _sb3_env(task: Task, pair: tuple[int, int]) -> Any:
    import gymnasium as gym

    cells, dyn = cells_of(task, [pair]), dynamics_of(task, task.training)
    from nsverify.training.env import reward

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


def _sb3_ppo(task: Task, pairs: list[tuple[int, int]], episodes: int) -> float | None:
    try:
        from stable_baselines3 import PPO
    except ImportError:
        return None
    import torch

    torch.set_num_threads(1)
    start = time.perf_counter()
    for pair in pairs:
        model = PPO("MlpPolicy", _sb3_env(task, pair), n_steps=16, batch_size=16, n_epochs=10,
                    learning_rate=0.01, policy_kwargs={"net_arch": {"pi": [6], "vf": [16]},
                                                       "activation_fn": torch.nn.ReLU},
                    seed=0, device="cpu", verbose=0)
        model.learn(total_timesteps=episodes)
    return time.perf_counter() - start


def _missing(task: Task, have: set[tuple[int, int]], count: int) -> list[tuple[int, int]]:
    runtime = load_task(RUNTIME)
    absent = sorted(used_pairs(runtime) - have)
    picked = np.random.default_rng(1).choice(len(absent), min(count, len(absent)),
                                             replace=False)
    return sorted(absent[i] for i in picked)


def _peak_mib() -> tuple[float, float]:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return own, kids


def main() -> int:
    from rich.console import Console
    from rich.table import Table

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--networks", type=int, default=658)
    parser.add_argument("--sb3-networks", type=int, default=4)
    parser.add_argument("--backend-networks", type=int, default=64)
    args = parser.parse_args()
    console = Console(width=150)
    task = load_task(SPEC)
    with console.status("planning specs/dubins.toml over all pairs (Alg. 4)"):
        used = sorted(used_pairs(task))
    rng = np.random.default_rng(0)
    pairs = sorted(used[i] for i in rng.choice(len(used), min(args.networks, len(used)),
                                               replace=False))
    table = Table(title="nsverify train: Dubins 3-6-1 networks, 800 PPO episodes, "
                        f"{args.workers} worker(s)")
    for col in ("measurement", "networks", "ours (s)", "per network (ms)", "paper / peer",
                "target", "ok"):
        table.add_column(col, justify="right")
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        seconds, results = _library_job(task, pairs, args.workers, TrainOptions(),
                                        folder / "lib")
        certified = sum(r.certified for r in results)
        report = check_certificate(folder / "lib" / "certificate.json", folder / "lib", SPEC)
        good = seconds <= 120 and certified == len(pairs) and report.verified
        ok &= good
        table.add_row("Alg. 1/2: PPO + projection + certification + write",
                      f"{certified}/{len(pairs)} certified", f"{seconds:.1f}",
                      f"{seconds / len(pairs) * 1e3:.0f}", "2368 s (paper)", "<= 120 s",
                      "yes" if good else "NO")
        jc = np.mean([r.j_centre for r in results if r.certified])
        jt = np.mean([r.j_trained for r in results if r.certified])
        table.add_row("  checker re-verifies the certificate", str(len(report.entries)),
                      f"{report.seconds:.1f}", "", "", "verified",
                      "yes" if report.verified else "NO")
        table.add_row("  mean J on held-out states: centre κ -> trained", "", "", "",
                      f"{jc:.3f} -> {jt:.3f}", "lower", "yes" if jt < jc else "NO")
        ok &= _sb3_rows(table, task, pairs[:32], args.sb3_networks)
        ok &= _transfer_row(table, task, folder, results)
        _backend_rows(table, task, pairs[:args.backend_networks])
    own, kids = _peak_mib()
    table.add_row("peak memory (max RSS): this process / one worker", "", "", "",
                  f"{own:.0f} MiB / {kids:.0f} MiB", "", "")
    console.print(table)
    return 0 if ok else 1


def _sb3_rows(table: Any, task: Task, subset: list[tuple[int, int]], count: int) -> bool:
    episodes = task.training.episodes
    ours = _batched_ppo(task, subset, episodes)
    theirs = _sb3_ppo(task, subset[:count], episodes)
    table.add_row("PPO only, batched (ours)", str(len(subset)), f"{ours:.2f}",
                  f"{ours / len(subset) * 1e3:.1f}", "", "", "")
    if theirs is None:
        table.add_row("PPO only, stable-baselines3 one by one", "-", "-", "-",
                      "SB3 not installed: pip install -e '.[peers]'", ">= 20x", "skipped")
        return True
    ratio = (theirs / count) / (ours / len(subset))
    table.add_row("PPO only, stable-baselines3 one by one", str(count), f"{theirs:.2f}",
                  f"{theirs / count * 1e3:.0f}", f"throughput ratio {ratio:.0f}x", ">= 20x",
                  "yes" if ratio >= 20 else "NO")
    return ratio >= 20


def _transfer_row(table: Any, task: Task, folder: Path, results: list[PairResult]) -> bool:
    from nsverify.nn import load_library

    lib = load_library(folder / "lib")
    missing = _missing(task, set(lib.entries), 28)
    start = time.perf_counter()
    out = transfer_missing(lib, task, missing, folder / "lib2",
                           certificate=folder / "lib" / "certificate.json")
    seconds = time.perf_counter() - start
    report = check_certificate(out.certificate, folder / "lib2", RUNTIME)
    good = seconds <= 2.0 and len(out.added) == len(missing) and report.verified
    table.add_row("Alg. 5: runtime transfer, 80 episodes, certified, new version written",
                  f"{len(out.added)}/{len(missing)} added", f"{seconds:.2f}",
                  f"{seconds / max(len(missing), 1) * 1e3:.0f}", "10.5 s (paper)", "<= 2 s",
                  "yes" if good else "NO")
    return good


def _backend_rows(table: Any, task: Task, subset: list[tuple[int, int]]) -> None:
    for backend in ("lp", "qp"):
        start = time.perf_counter()
        results = train_chunk((task, subset, task.training, TrainOptions(projection=backend)))
        seconds = time.perf_counter() - start
        ok = [r for r in results if r.certified]
        jt = np.mean([r.j_trained for r in ok])
        table.add_row(f"projection {backend}: train + certify (1 process)",
                      f"{len(ok)}/{len(subset)} certified", f"{seconds:.1f}",
                      f"{seconds / len(subset) * 1e3:.0f}", f"mean J {jt:.4f}", "", "")


if __name__ == "__main__":
    sys.exit(main())
