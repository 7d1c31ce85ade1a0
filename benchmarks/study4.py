"""Study 4 (the paper's Study#4): generalisation to unseen workspaces -- the neurosymbolic
planner against a meta-RL baseline.

THE BASELINE IS NOT PEARL.  The paper compares with PEARL (Rakelly et al. 2019: a
probabilistic context encoder, 3 x 20, that infers z in R^5 from trajectories collected in
the workspace, and a controller NN(x, z), 3 x 30).  This script uses a stand-in: a
*workspace-conditioned* PPO policy (stable-baselines3 PPO, MLP), i.e. a policy that is told
the workspace instead of inferring it from trajectories -- if anything an easier setting
than PEARL's, since no context needs to be collected or inferred at test time.

* Workspaces: the shipped Dubins specs (specs/dubins.toml, dubins_c0 ... dubins_c4, and
  dubins_c5, dubins_c6 when present), each loaded with nsverify.spec.load_task; its own
  dynamics mean (nsverify.abstraction.mean_function) and noise: x' = wrap(mean(x, u) +
  sigma * eps), eps ~ N(0, I); its own obstacles and goal (task.regions(), closed boxes),
  X0 cells (task.x0, uniform points) and horizon H = task.horizon = 40.
* Training: PPO on dubins, dubins_c0, dubins_c1, dubins_c2, one workspace drawn uniformly
  per episode.  Unseen: the other workspaces whose obstacles differ from all four
  (dubins_c3 has exactly the obstacles of dubins -- only its name differs -- so it is
  reported as seen).
* Observation (106 numbers): (x, y) scaled to [0, 1] by X, cos theta, sin theta, k / H, a
  flag "goal already visited", and the workspace: the 10 x 10 x-y cells of the spec's
  state grid, 1 where the cell centre lies in an obstacle box (Box.contains_points), else 0.
* Action: a in [-1, 1], mapped linearly to the turn rate u in [-1.5, 1.5] rad/s: the inputs
  the spec's controller space (u = K'x + b', K' in [-0.1, 0.1]^3, b' in [-1.5, 1.5]) admits
  at *every* state of X (the intersection over X of {K'x + b'}; the planner's networks may
  reach up to about +-3.13 rad/s at some states).
* Reward per step: 10 x the geodesic progress d(x) - d(x') while the goal has not been
  visited, d = shortest 8-connected path length (m) to the goal on a 0.1 m raster of the
  free x-y space (computed from the workspace's obstacles; shaping only, the policy sees
  just the occupancy grid); +10 at the first visit of the goal; +1 per step after it (so
  that staying clear of obstacles and inside X after the goal pays: without it the policy
  reached the goal and drove out of X); -20 and the episode ends
  when the car enters an obstacle or leaves X; +10 at step H when the run satisfied the
  task.  Episodes last H steps (the formula "F[0,40] goal & G[0,40] !obs" also needs the
  car to stay clear of obstacles and inside X after the goal, up to step 40).
* Evaluation: ``--runs`` runs per workspace from uniform points of X0, deterministic
  policy (the Gaussian's mean), true noise.  A run *collides* if a point of it (steps 0 ..
  H) lies in an obstacle box or outside X; it *succeeds* if the DFA of the spec's formula
  (nsverify.logic.compile_dfa, on the true labels, as ``nsverify simulate`` judges) accepts
  -- checked to coincide with "visits the goal within H steps and never collides".
  95% Clopper-Pearson intervals (nsverify.planning.simulate.clopper_pearson).
* Neurosymbolic planner: from benchmarks/results/study2.md if it exists (the shipped
  library specs/pretrained/dubins, Alg. 4 on dubins, dubins_c0, dubins_c1; ``plan
  --all-pairs`` and ``simulate --transfer``: runtime transfer, Alg. 5); otherwise, or with
  ``--planner compute``, the same commands are run here and collisions are counted from
  the runs.  The figure's planner panels are always run here (``--figure-runs`` runs).

Writes benchmarks/results/study4.md and benchmarks/results/study4.png.

Run:  python benchmarks/study4.py [--timesteps 800000] [--runs 500] [--planner auto] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's nsverify
sys.path.insert(0, str(Path(__file__).resolve().parent))  # harness
from harness import RESULTS, emit
from study2 import PRETRAINED, SPECS, kept_simulation

from nsverify.abstraction import mean_function
from nsverify.cli import main as cli
from nsverify.commands.demo import copy_pretrained
from nsverify.geometry import Box
from nsverify.logic import compile_dfa
from nsverify.planning.simulate import Simulation, clopper_pearson, true_letters
from nsverify.report.plots import axis_labels
from nsverify.spec import Task, load_task

TRAIN = ("dubins", "dubins_c0", "dubins_c1", "dubins_c2")
OTHERS = ("dubins_c3", "dubins_c4", "dubins_c5", "dubins_c6")
FORMULA = "F[0,40] goal & G[0,40] !obs"
RASTER = 0.1  # m, the geodesic-distance raster of the reward
PROGRESS, GOAL_BONUS, LOITER, SUCCESS_BONUS, CRASH = 10.0, 10.0, 1.0, 10.0, -20.0
DRAWN = 40  # runs drawn per panel
PAPER_PEARL = ("paper (PEARL, Fig. compare_meta)", "1 training + 3 unseen",
               "(a figure: one trajectory per workspace)",
               "training workspace: the trajectory shown is safe (z updated with 2 "
               "trajectories); 3 unseen: the trajectories shown are unsafe (z updated with "
               "100 trajectories); no rates", "-", "-",
               "all trajectories shown satisfy (4 workspaces); no rates", "-")


# ------------------------------------------------------------------------ workspaces

@dataclass(eq=False)
class Workspace:
    name: str
    task: Task
    obs: tuple[Box, ...]
    goal: tuple[Box, ...]
    occupancy: np.ndarray  # [cells_x * cells_y] 1.0 where the x-y cell centre is in obs
    field: np.ndarray  # [Rx, Ry] geodesic distance (m) to the goal on the RASTER grid
    trained: bool
    same_as: str | None = None  # the training workspace with the same obstacles

    @property
    def seen(self) -> bool:
        return self.trained or self.same_as is not None

    def hits(self, x: np.ndarray) -> np.ndarray:
        """[E]: the point is in an obstacle (closed boxes) or outside X."""
        inside = self.task.state_grid.abs(x) >= 0
        return ~inside | _inside(self.obs, x)

    def at_goal(self, x: np.ndarray) -> np.ndarray:
        return _inside(self.goal, x)

    def distance(self, x: np.ndarray) -> np.ndarray:
        grid = self.task.state_grid
        ix = np.clip(((x[:, 0] - grid.lower[0]) / RASTER).astype(int), 0,
                     self.field.shape[0] - 1)
        iy = np.clip(((x[:, 1] - grid.lower[1]) / RASTER).astype(int), 0,
                     self.field.shape[1] - 1)
        return self.field[ix, iy]  # type: ignore[no-any-return]


def _inside(boxes: Sequence[Box], x: np.ndarray) -> np.ndarray:
    out = np.zeros(len(x), dtype=bool)
    for box in boxes:
        out |= box.contains_points(x)
    return out


def _xy_points(task: Task, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Points (x, y, mid-heading) of the mesh xs x ys (obstacles span every heading)."""
    grid = task.state_grid
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    mid = (grid.lower[2] + grid.upper[2]) / 2
    return np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, mid)], axis=1)


def _geodesic(task: Task, obs: Sequence[Box], goal: Sequence[Box]) -> np.ndarray:
    """Shortest 8-connected path length (m) from each RASTER cell centre to a goal cell
    through free cells (no corner cutting); obstacle / unreachable cells get the largest
    finite value + 1."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    grid = task.state_grid
    nx = round((grid.upper[0] - grid.lower[0]) / RASTER)
    ny = round((grid.upper[1] - grid.lower[1]) / RASTER)
    xs = grid.lower[0] + RASTER * (np.arange(nx) + 0.5)
    ys = grid.lower[1] + RASTER * (np.arange(ny) + 0.5)
    pts = _xy_points(task, xs, ys)
    free = (~_inside(obs, pts)).reshape(nx, ny)
    target = (_inside(goal, pts).reshape(nx, ny)) & free
    index = np.arange(nx * ny).reshape(nx, ny)
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    rows, cols, weights = [], [], []
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        i2, j2 = ii + dx, jj + dy
        ok = (i2 >= 0) & (i2 < nx) & (j2 >= 0) & (j2 < ny)
        a, b, c, d = ii[ok], jj[ok], i2[ok], j2[ok]
        good = free[a, b] & free[c, d]
        if dx and dy:  # no corner cutting
            good &= free[c, b] & free[a, d]
        rows.append(index[a, b][good])
        cols.append(index[c, d][good])
        weights.append(np.full(int(good.sum()), RASTER * np.hypot(dx, dy)))
    r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
    graph = coo_matrix((w, (r, c)), shape=(nx * ny, nx * ny)).tocsr()
    dist = dijkstra(graph, directed=False, indices=np.flatnonzero(target.ravel()),
                    min_only=True)
    finite = np.isfinite(dist)
    dist[~finite] = dist[finite].max() + 1.0
    return dist.reshape(nx, ny)  # type: ignore[no-any-return]


def _boxes_key(boxes: Sequence[Box]) -> list[tuple[float, ...]]:
    return sorted(tuple(round(v, 6) for v in (*b.lower[:2], *b.upper[:2])) for b in boxes)


def load_workspaces() -> list[Workspace]:
    names = [*TRAIN, *(n for n in OTHERS if (SPECS / f"{n}.toml").exists())]
    out: list[Workspace] = []
    for name in names:
        task = load_task(SPECS / f"{name}.toml")
        if task.formula.replace(" ", "") != FORMULA.replace(" ", ""):
            raise SystemExit(f"{name}: formula {task.formula!r} is not {FORMULA!r}")
        regions = task.regions()
        obs, goal = tuple(regions["obs"]), tuple(regions["goal"])
        grid = task.state_grid
        cx = (grid.edges[0][:-1] + grid.edges[0][1:]) / 2
        cy = (grid.edges[1][:-1] + grid.edges[1][1:]) / 2
        occupancy = _inside(obs, _xy_points(task, cx, cy)).astype(np.float32)
        same = next((w.name for w in out if w.trained and
                     _boxes_key(w.obs) == _boxes_key(obs)), None)
        out.append(Workspace(name, task, obs, goal, occupancy, _geodesic(task, obs, goal),
                             name in TRAIN, None if name in TRAIN else same))
    return out


def turn_range(task: Task) -> tuple[float, float]:
    """[max_x min_K u, min_x max_K u] of u = K'x + b' over the controller space: the
    turn rates admissible at every state of X (evaluated at the corners of X, where the
    extremes of these piecewise-linear functions of x lie)."""
    grid, ctrl = task.state_grid, task.controller_grid
    lo, hi = np.asarray(ctrl.lower[0]), np.asarray(ctrl.upper[0])
    corners = np.array(np.meshgrid(*zip(grid.lower, grid.upper, strict=True),
                                   indexing="ij")).reshape(grid.n, -1).T
    u_lo = lo[-1] + np.minimum(corners * lo[:-1], corners * hi[:-1]).sum(axis=1)
    u_hi = hi[-1] + np.maximum(corners * lo[:-1], corners * hi[:-1]).sum(axis=1)
    return float(u_lo.max()), float(u_hi.min())


def observe(ws: Workspace, x: np.ndarray, k: np.ndarray | int, reached: np.ndarray
            ) -> np.ndarray:
    grid = ws.task.state_grid
    lo, hi = np.asarray(grid.lower[:2]), np.asarray(grid.upper[:2])
    k = np.broadcast_to(np.asarray(k, dtype=float), (len(x),))
    own = np.column_stack([(x[:, :2] - lo) / (hi - lo), np.cos(x[:, 2]), np.sin(x[:, 2]),
                           k / ws.task.horizon, reached.astype(float)])
    return np.hstack([own, np.broadcast_to(ws.occupancy, (len(x), len(ws.occupancy)))]
                     ).astype(np.float32)


def x0_points(task: Task, rng: np.random.Generator, count: int) -> np.ndarray:
    """Uniform points of X0, as ``nsverify simulate`` draws them."""
    cells = rng.choice(task.x0, size=count)
    lo, hi = task.state_grid.cell_bounds(cells)
    return lo + (hi - lo) * rng.uniform(size=(count, task.n))  # type: ignore[no-any-return]


# ------------------------------------------------------------------- training env

def make_env(workspaces: Sequence[Workspace], n_envs: int, seed: int, u_range: tuple[float,
             float]) -> Any:
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import VecEnv

    class WorkspaceVecEnv(VecEnv):  # type: ignore[misc]
        """``n_envs`` Dubins episodes stepped as one batch; each episode runs in one of
        ``workspaces``, drawn uniformly at its reset."""

        def __init__(self) -> None:
            dim = 6 + len(workspaces[0].occupancy)
            super().__init__(n_envs, spaces.Box(-np.inf, np.inf, (dim,), np.float32),
                             spaces.Box(-1.0, 1.0, (1,), np.float32))
            self.rng = np.random.default_rng(seed)
            self.means = [mean_function(w.task) for w in workspaces]
            self.sigmas = [np.asarray(w.task.dynamics.noise_std) for w in workspaces]
            self.w = np.zeros(n_envs, dtype=int)
            self.x = np.zeros((n_envs, workspaces[0].task.n))
            self.k = np.zeros(n_envs, dtype=int)
            self.reached = np.zeros(n_envs, dtype=bool)
            self.ret = np.zeros(n_envs)
            self.actions = np.zeros((n_envs, 1))
            self.finished: list[dict[str, float]] = []

        def _reset(self, idx: np.ndarray) -> None:
            self.w[idx] = self.rng.integers(0, len(workspaces), len(idx))
            for i in idx:
                self.x[i] = x0_points(workspaces[self.w[i]].task, self.rng, 1)[0]
            self.k[idx] = 0
            self.reached[idx] = False
            self.ret[idx] = 0.0

        def _obs(self) -> np.ndarray:
            out = np.zeros((n_envs, self.observation_space.shape[0]), dtype=np.float32)
            for j, ws in enumerate(workspaces):
                rows = np.flatnonzero(self.w == j)
                if len(rows):
                    out[rows] = observe(ws, self.x[rows], self.k[rows], self.reached[rows])
            return out

        def reset(self) -> np.ndarray:
            self._reset(np.arange(n_envs))
            return self._obs()

        def step_async(self, actions: np.ndarray) -> None:
            self.actions = np.asarray(actions, dtype=float).reshape(n_envs, 1)

        def step_wait(self) -> Any:
            a = np.clip(self.actions, -1.0, 1.0)
            u = u_range[0] + (a + 1.0) / 2.0 * (u_range[1] - u_range[0])
            reward = np.zeros(n_envs)
            done = np.zeros(n_envs, dtype=bool)
            success = np.zeros(n_envs, dtype=bool)
            for j, ws in enumerate(workspaces):
                rows = np.flatnonzero(self.w == j)
                if not len(rows):
                    continue
                x = self.x[rows]
                nxt = ws.task.state_grid.wrap(self.means[j](x, u[rows]) + self.sigmas[j] *
                                              self.rng.standard_normal(x.shape))
                hit = ws.hits(nxt)
                goal = ws.at_goal(nxt) & ~hit
                fresh = goal & ~self.reached[rows]
                r = np.where(self.reached[rows], LOITER,
                             PROGRESS * (ws.distance(x) - ws.distance(nxt)))
                r += GOAL_BONUS * fresh
                self.reached[rows] |= goal
                self.k[rows] += 1
                end = self.k[rows] >= ws.task.horizon
                won = end & self.reached[rows] & ~hit
                r += SUCCESS_BONUS * won
                r = np.where(hit, CRASH, r)
                reward[rows], done[rows], success[rows] = r, hit | end, won
                self.x[rows] = nxt
            self.ret += reward
            obs = self._obs()
            infos: list[dict[str, Any]] = [{} for _ in range(n_envs)]
            idx = np.flatnonzero(done)
            if len(idx):
                for i in idx:
                    infos[i]["terminal_observation"] = obs[i]
                    infos[i]["episode"] = {"r": float(self.ret[i]), "l": int(self.k[i]),
                                           "t": 0.0}
                    self.finished.append({"success": float(success[i])})
                self._reset(idx)
                obs[idx] = self._obs()[idx]
            return obs, reward.astype(np.float32), done, infos

        def close(self) -> None:
            pass

        def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
            if attr_name == "render_mode":
                return [None] * n_envs
            raise AttributeError(attr_name)

        def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
            raise AttributeError(attr_name)

        def env_method(self, method_name: str, *args: Any, indices: Any = None,
                       **kwargs: Any) -> list[Any]:
            raise AttributeError(method_name)

        def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
            return [False] * n_envs

    return WorkspaceVecEnv()


def train(workspaces: Sequence[Workspace], timesteps: int, seed: int,
          u_range: tuple[float, float]) -> tuple[Any, dict[str, Any]]:
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    env = make_env(workspaces, 64, seed, u_range)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=512, n_epochs=10,
                learning_rate=3e-4, gamma=0.99, gae_lambda=0.95, clip_range=0.2,
                ent_coef=0.0, seed=seed, device="cpu", verbose=0,
                policy_kwargs={"net_arch": {"pi": [128, 128], "vf": [128, 128]},
                               "log_std_init": -0.5})
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    seconds = time.perf_counter() - start
    tail = env.finished[-2000:]
    info = {"seconds": seconds, "timesteps": int(model.num_timesteps),
            "episodes": len(env.finished),
            "train_success_last": float(np.mean([e["success"] for e in tail])) if tail
            else float("nan")}
    return model, info


# ------------------------------------------------------------------- evaluation

@dataclass(frozen=True)
class Runs:
    trajectories: np.ndarray  # [E, H+1, n], NaN after a collision
    success: np.ndarray  # [E]
    collided: np.ndarray  # [E]


def evaluate(model: Any, ws: Workspace, runs: int, seed: int,
             u_range: tuple[float, float]) -> Runs:
    """``runs`` closed-loop runs of the deterministic policy on ws's true kernel."""
    task = ws.task
    rng = np.random.default_rng(seed)
    grid, n, horizon = task.state_grid, task.n, task.horizon
    mean, sigma = mean_function(task), np.asarray(task.dynamics.noise_std)
    truth = compile_dfa(task.formula)
    delta = np.asarray(truth.delta, dtype=np.int64)
    accept = np.isin(np.arange(truth.n_states), list(truth.accepting))
    x = x0_points(task, rng, runs)
    traj = np.full((runs, horizon + 1, n), np.nan)
    traj[:, 0] = x
    collided = ws.hits(x)
    reached = ws.at_goal(x)
    t = delta[truth.initial, true_letters(task, x, truth.propositions)]
    for k in range(horizon):
        idx = np.flatnonzero(~collided)
        if not len(idx):
            break
        a, _ = model.predict(observe(ws, x[idx], k, reached[idx]), deterministic=True)
        u = u_range[0] + (np.clip(a, -1, 1).reshape(-1, 1) + 1) / 2 * (u_range[1] - u_range[0])
        nxt = grid.wrap(mean(x[idx], u) + sigma * rng.standard_normal((len(idx), n)))
        traj[idx, k + 1] = nxt
        inside = grid.abs(nxt) >= 0
        collided[idx] |= ws.hits(nxt)
        t[idx[inside]] = delta[t[idx[inside]], true_letters(task, nxt[inside],
                                                            truth.propositions)]
        reached[idx] |= ws.at_goal(nxt) & ~ws.hits(nxt)
        x[idx] = nxt
    success = accept[t] & ~collided  # a run that left X keeps a stale DFA state
    check = reached & ~collided
    if not np.array_equal(success, check):
        raise SystemExit(f"{ws.name}: the DFA of {task.formula!r} disagrees with 'goal "
                         f"within H and no collision' on {int((success != check).sum())} runs")
    return Runs(traj, success, collided)


def rate(hits: int, total: int) -> str:
    if not total:
        return "-"
    low, high = clopper_pearson(hits, total)
    return f"{hits}/{total} = {hits / total:.3f} [{low:.3f}, {high:.3f}]"


# ---------------------------------------------------------------- neurosymbolic side

def read_study2(path: Path) -> tuple[dict[str, tuple[int, int]], str] | None:
    """{workspace: (successes, runs)} from study2.md's satisfaction column, and its
    'Run ...' line; None if the file is missing or has no such column."""
    if not path.exists():
        return None
    text = path.read_text()
    lines = text.splitlines()
    header = next((ln for ln in lines if ln.startswith("| workspace")), None)
    if header is None:
        return None
    columns = [c.strip() for c in header.strip("|").split("|")]
    col = next((i for i, c in enumerate(columns) if c.startswith("satisfaction")), None)
    if col is None:
        return None
    out: dict[str, tuple[int, int]] = {}
    for line in lines:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == len(columns) and cells[0].startswith("dubins"):
            found = re.match(r"(\d+)/(\d+)", cells[col])
            if found:
                out[cells[0]] = (int(found.group(1)), int(found.group(2)))
    run_line = next((ln for ln in lines if ln.startswith("Run ")), "")
    run_line = run_line.split(" on ")[0]  # "Run <date time zone>"
    return out, run_line


def _cli(argv: Sequence[str], name: str, timings: dict[str, float]) -> int:
    print(f"\n=== {name}: nsverify {' '.join(argv)}", flush=True)
    start = time.perf_counter()
    code = cli(list(argv))
    timings[name] = timings.get(name, 0.0) + time.perf_counter() - start
    return code


class Planner:
    """The shipped library, certified once (check-library) with a key; per workspace
    ``plan --all-pairs`` and ``simulate --transfer`` (Alg. 3 + 5)."""

    def __init__(self, work: Path, workers: int, timings: dict[str, float]) -> None:
        self.work, self.workers, self.timings = work, workers, timings
        os.environ["NSVERIFY_CACHE_DIR"] = str(work / "cache")
        self.lib = work / "library"
        copy_pretrained(PRETRAINED, self.lib)
        if _cli(["check-library", str(self.lib), "--spec", str(SPECS / "dubins.toml"),
                 "--workers", str(workers)], "planner: check-library", timings):
            raise SystemExit("check-library failed")
        if _cli(["keygen", "-o", str(work / "key")], "planner: keygen", timings):
            raise SystemExit("keygen failed")

    def run(self, ws: Workspace, episodes: int, tag: str) -> dict[str, Any] | None:
        spec = SPECS / f"{ws.name}.toml"
        plan = self.work / f"{ws.name}-{tag}.plan"
        key, cert = self.work / "key", self.lib / "certificate.json"
        if _cli(["plan", str(spec), "--library", str(self.lib), "--certificate", str(cert),
                 "--key", str(key), "-o", str(plan), "--all-pairs", "--workers",
                 str(self.workers)], "planner: plan --all-pairs", self.timings):
            return None
        summary = self.work / f"{ws.name}-{tag}.json"
        with kept_simulation() as kept:
            code = _cli(["simulate", str(plan), "--library", str(self.lib), "--spec", str(spec),
                         "--public-key", f"{key}.pub", "--episodes", str(episodes),
                         "--transfer", "--transfer-out", str(self.work / f"new-{ws.name}-{tag}"),
                         "--certificate", str(cert), "--summary", str(summary)],
                        "planner: simulate --transfer", self.timings)
        if code or "sim" not in kept:
            return None
        runtime, _ = kept.pop("runtime"), kept.pop("task")
        kept["transferred"] = len(runtime.transfer.added) if runtime.transfer else 0
        kept.update(json.loads(summary.read_text()))
        sim: Simulation = kept["sim"]
        assert kept["successes"] == int(sim.success.sum())
        traj = sim.trajectories
        valid = ~np.isnan(traj[:, :, 0])
        in_obs = np.zeros(valid.shape, dtype=bool)
        in_obs[valid] = _inside(ws.obs, traj[valid])
        last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
        # with --transfer no run is stranded, so a run that stops early without
        # entering an obstacle has left X
        kept["collided"] = in_obs.any(axis=1) | ((last < ws.task.horizon) & ~sim.success)
        return kept


# --------------------------------------------------------------------------- figure

def _panel(ax: Any, ws: Workspace, traj: np.ndarray, success: np.ndarray,
           collided: np.ndarray, title: str) -> None:
    from matplotlib.patches import Rectangle

    task = ws.task
    grid = task.state_grid
    for e in grid.edges[0]:
        ax.axvline(e, color="0.9", lw=0.5, zorder=0)
    for e in grid.edges[1]:
        ax.axhline(e, color="0.9", lw=0.5, zorder=0)
    for i, box in enumerate(ws.obs):
        ax.add_patch(Rectangle(box.lower[:2], box.upper[0] - box.lower[0],
                               box.upper[1] - box.lower[1], facecolor="tab:blue", alpha=0.45,
                               edgecolor="tab:blue", label="obstacle" if i == 0 else None,
                               zorder=1))
    for i, box in enumerate(ws.goal):
        ax.add_patch(Rectangle(box.lower[:2], box.upper[0] - box.lower[0],
                               box.upper[1] - box.lower[1], facecolor="gold", alpha=0.6,
                               edgecolor="darkgoldenrod", label="goal" if i == 0 else None,
                               zorder=1))
    for i, box in enumerate(task.initial):
        ax.add_patch(Rectangle(box.lower[:2], box.upper[0] - box.lower[0],
                               box.upper[1] - box.lower[1], fill=False, ls="--",
                               edgecolor="black", lw=1, label="X0" if i == 0 else None,
                               zorder=1))
    for e in range(min(DRAWN, len(traj))):
        pts = traj[e][~np.isnan(traj[e, :, 0])]
        colour = "tab:green" if success[e] else "tab:red" if collided[e] else "tab:orange"
        ax.plot(pts[:, 0], pts[:, 1], color=colour, lw=0.8, alpha=0.7, zorder=2)
        ax.plot(pts[:1, 0], pts[:1, 1], "o", color="black", ms=2.5, zorder=3)
        if collided[e]:
            ax.plot(pts[-1, 0], pts[-1, 1], "x", color="tab:red", ms=5, zorder=3)
    labels = axis_labels(task)
    ax.set_xlim(grid.lower[0], grid.upper[0])
    ax.set_ylim(grid.lower[1], grid.upper[1])
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=8)


def draw(panels: Sequence[Sequence[tuple[Workspace, np.ndarray, np.ndarray, np.ndarray,
                                          str]]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    rows, cols = len(panels), max(len(r) for r in panels)
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols + 2.4, 4.3 * rows),
                             squeeze=False)
    for i, row in enumerate(panels):
        for j in range(cols):
            if j < len(row):
                _panel(axes[i, j], *row[j])
            else:
                axes[i, j].axis("off")
    handles, _ = axes[0, 0].get_legend_handles_labels()
    handles += [Line2D([], [], color="tab:green", lw=1, label="satisfies the task"),
                Line2D([], [], color="tab:red", lw=1, label="collides (obstacle or leaves X)"),
                Line2D([], [], color="tab:orange", lw=1, label="no collision, goal not reached"),
                Line2D([], [], marker="o", color="black", lw=0, ms=4, label="start"),
                Line2D([], [], marker="x", color="tab:red", lw=0, ms=6,
                       label="end of a colliding run (its point in the obstacle;\n"
                             "for a run leaving X: PPO its point outside X,\n"
                             "planner its last point in X)")]
    axes[0, -1].legend(handles=handles, loc="upper left", bbox_to_anchor=(1.03, 1.0),
                       fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)


# ----------------------------------------------------------------------------- main

def _obstacles_text(ws: Workspace, static: list[tuple[float, ...]]) -> str:
    def r(v: float) -> str:
        return f"{round(v, 6):g}"
    own = [b for b in _boxes_key(ws.obs) if b not in static]
    return ", ".join(f"[{r(a)}, {r(c)}]x[{r(b)}, {r(d)}]" for a, b, c, d in own)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=800_000,
                        help="PPO environment steps (all training workspaces together)")
    parser.add_argument("--runs", type=int, default=500, help="evaluation runs per workspace")
    parser.add_argument("--planner", choices=("auto", "study2", "compute"), default="auto",
                        help="neurosymbolic rates from benchmarks/results/study2.md (auto: "
                             "if it exists) or computed here")
    parser.add_argument("--figure-runs", type=int, default=DRAWN,
                        help="planner runs per figure workspace when its rates come from "
                             "study2.md (0: PPO panels only)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true",
                        help="50k PPO steps, 100 runs per workspace (a smoke run)")
    args = parser.parse_args()
    if args.quick:
        args.timesteps, args.runs = 50_000, 100
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    wall = time.perf_counter()
    timings: dict[str, float] = {}
    workspaces = load_workspaces()
    training = [w for w in workspaces if w.trained]
    unseen = [w for w in workspaces if not w.seen]
    u_range = turn_range(workspaces[0].task)
    if any(turn_range(w.task) != u_range for w in workspaces):
        raise SystemExit("the workspaces' controller spaces differ")

    print(f"=== PPO stand-in: {args.timesteps:,} steps on {[w.name for w in training]}",
          flush=True)
    model, info = train(training, args.timesteps, args.seed, u_range)
    timings["PPO training"] = info["seconds"]
    print(f"trained in {info['seconds']:.0f} s, {info['episodes']:,} episodes, success in "
          f"the last 2000: {info['train_success_last']:.3f}", flush=True)
    start = time.perf_counter()
    ppo = {w.name: evaluate(model, w, args.runs, 1000 + i, u_range)
           for i, w in enumerate(workspaces)}
    timings["PPO evaluation"] = time.perf_counter() - start

    study2 = read_study2(RESULTS / "study2.md") if args.planner != "compute" else None
    if args.planner == "study2" and study2 is None:
        raise SystemExit("--planner study2: benchmarks/results/study2.md is missing or "
                         "has no satisfaction column")
    from_study2 = study2[0] if study2 is not None else {}
    figure_ws = [w for w in unseen if w.name in ("dubins_c5", "dubins_c6")] or unseen
    figure_ws = (figure_ws + [w for w in unseen if w not in figure_ws])[:2]
    # rates: study2.md's where it has the workspace; the unseen rest is run here (not
    # with --planner study2); the figure's workspaces are run here in any case
    here = [] if args.planner == "study2" else \
        [w for w in unseen if w.name not in from_study2]
    extra = [w for w in figure_ws if w not in here] if args.figure_runs > 0 else []
    ns: dict[str, dict[str, Any]] = {}
    ns_fig: dict[str, dict[str, Any]] = {}
    failed: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        if here or extra:
            planner = Planner(Path(tmp), args.workers, timings)
            for w in [*here, *extra]:
                rates_run = w in here
                kept = planner.run(w, args.runs if rates_run else args.figure_runs,
                                   "rates" if rates_run else "figure")
                if kept is None:
                    failed.append(w.name)
                    continue
                if rates_run:
                    ns[w.name] = kept
                if w in figure_ws:
                    ns_fig[w.name] = kept

    static = [b for b in _boxes_key(training[0].obs)
              if all(b in _boxes_key(w.obs) for w in workspaces)]
    rows = []
    for w in workspaces:
        runs = ppo[w.name]
        e = len(runs.success)
        timeout = int((~runs.success & ~runs.collided).sum())
        seen = "seen (trained)" if w.trained else \
            f"seen (= {w.same_as}'s obstacles)" if w.same_as else "unseen"
        fail, coll = "-", "-"
        if w.name in from_study2:
            wins, total = from_study2[w.name]
            fail = f"{rate(total - wins, total)} (study2.md)"
            coll = "not counted (study2.md)"
        elif w.name in ns:
            kept = ns[w.name]
            fail = f"{rate(kept['runs'] - kept['successes'], kept['runs'])} (run here)"
            coll = rate(int(kept["collided"].sum()), kept["runs"])
        elif w.name in failed:
            fail = coll = "plan or simulate failed"
        rows.append([w.name, seen, _obstacles_text(w, static) or "(walls only)",
                     rate(int(runs.collided.sum()), e), rate(int(runs.success.sum()), e),
                     str(timeout), fail, coll])
    rows.append(list(PAPER_PEARL))

    panels = []
    ppo_row = []
    for w in figure_ws:
        runs = ppo[w.name]
        ppo_row.append((w, runs.trajectories, runs.success, runs.collided,
                        f"PPO stand-in, {w.name} (unseen): {int(runs.collided.sum())}/"
                        f"{len(runs.success)} collide\n(first {DRAWN} of the table's runs)"))
    panels.append(ppo_row)
    ns_row = []
    for w in figure_ws:
        if w.name in ns_fig:
            kept = ns_fig[w.name]
            sim = kept["sim"]
            ns_row.append((w, sim.trajectories, sim.success, kept["collided"],
                           f"neurosymbolic, {w.name} (unseen): {int(kept['collided'].sum())}/"
                           f"{len(sim.success)} collide\n({kept['transferred']} networks "
                           f"transferred; first {DRAWN} runs drawn)"))
    if ns_row:
        panels.append(ns_row)
    draw(panels, RESULTS / "study4.png",
         "Study 4: workspace-conditioned PPO (a stand-in for PEARL, NOT PEARL; trained on "
         f"{', '.join(w.name for w in training)})\nvs the neurosymbolic planner on unseen "
         "workspaces (true kernel, runs from uniform points of X0)")
    timings["total"] = time.perf_counter() - wall

    ppo_unseen = [ppo[w.name] for w in unseen]
    pooled = (int(sum(r.collided.sum() for r in ppo_unseen)),
              sum(len(r.collided) for r in ppo_unseen))
    notes = [
        "THE BASELINE IS NOT PEARL: a stand-in -- a workspace-conditioned PPO policy "
        "(stable-baselines3 PPO, MLP 2 x 128 for policy and value, 64 batched envs, "
        "n_steps 64, batch 512, 10 epochs, lr 3e-4) that is *given* the workspace as a "
        "10 x 10 occupancy grid (cells whose centre lies in an obstacle), with (x, y), "
        "cos θ, sin θ, k/H and a goal-visited flag; PEARL instead infers a context z "
        "from trajectories collected in the workspace (encoder 3 x 20, z ∈ R^5, "
        "controller 3 x 30)",
        f"PPO training: {info['timesteps']:,} environment steps ({info['episodes']:,} "
        f"episodes) on {', '.join(w.name for w in training)} (one drawn uniformly per "
        f"episode), {info['seconds']:.0f} s on this machine; success in the last 2,000 "
        f"training episodes (stochastic policy): {info['train_success_last']:.3f}",
        f"PPO reward: {PROGRESS:g} x geodesic progress to the goal (m, shortest 8-connected "
        f"path on a {RASTER} m raster of the free space, until the goal is visited), "
        f"+{GOAL_BONUS:g} at the first goal visit, +{LOITER:g} per step after it, "
        f"{CRASH:g} and the end of the episode on "
        f"entering an obstacle or leaving X, +{SUCCESS_BONUS:g} at step H if the run "
        "satisfies the task; the action in [-1, 1] is mapped to the turn rate "
        f"[{u_range[0]:g}, {u_range[1]:g}] rad/s, the inputs K'x + b' of the spec's "
        "controller space admits at every state",
        f"PPO evaluation: {args.runs} runs per workspace from uniform points of X0, "
        "deterministic policy (the Gaussian's mean), the spec's own dynamics and noise "
        "(σ = 0.05 per axis); collision = a point in an obstacle (closed boxes) or outside "
        "X at steps 0 ... 40; success = the DFA of 'F[0,40] goal & G[0,40] !obs' accepts "
        "on the true labels (checked equal to 'goal visited and no collision'); 'neither' = "
        "runs that stay safe but never reach the goal; 95% Clopper-Pearson intervals",
        f"PPO collisions pooled over the {len(unseen)} unseen workspaces: "
        f"{rate(*pooled)}",
        "seen / unseen: dubins_c3 has exactly the obstacles of dubins (only its name "
        "differs), so it is not unseen for either method",
    ]
    notes.append(
        "neurosymbolic planner: the shipped library specs/pretrained/dubins (5,168 networks, "
        "Alg. 4 on dubins, dubins_c0, dubins_c1 -- so dubins_c2 is unseen for it but seen "
        "for the PPO stand-in), certified by `check-library`; per workspace `plan "
        "--all-pairs` and `simulate --transfer` (runtime transfer of missing networks, "
        "Alg. 5), runs from uniform points of X0 on the true kernel.  '(study2.md)': "
        "satisfaction read from benchmarks/results/study2.md (" +
        (study2[1] if study2 is not None and study2[1] else "missing") +
        "), which does not count collisions, so 1 - satisfaction is only an upper bound on "
        f"the collision rate.  '(run here)': the same commands run by this script, "
        f"--episodes {args.runs}; collision = a recorded point in an obstacle, or a run "
        "that stopped early without satisfying (with --transfer no run is stranded, so it "
        "left X).  '-': not run (seen workspaces)")
    if extra and ns_fig:
        notes.append("figure: the planner panels of "
                     f"{', '.join(w.name for w in extra if w.name in ns_fig)} are separate "
                     f"runs made here ({args.figure_runs} per workspace, same commands), not "
                     "the runs of study2.md")
    notes += [
        "paper row (Study#4, Fig. compare_meta): PEARL's trajectory is safe only in the "
        "training workspace shown (posterior of z updated with 2 trajectories) and unsafe "
        "in the three unseen workspaces even after 100 trajectories; the neurosymbolic "
        "planner's trajectories satisfy the reach-avoid task in all four; the paper "
        "reports trajectories only, no collision or success rates",
        *[f"time: {k}: {v:.1f} s" for k, v in timings.items()]]
    emit("study4", "Study 4: unseen workspaces -- workspace-conditioned PPO (a stand-in, "
         "NOT PEARL) vs the neurosymbolic planner",
         ["workspace", "PPO training", "obstacles besides the walls (x-y, m)",
          "PPO stand-in collision [95% CP]", "PPO stand-in success [95% CP]",
          "PPO neither", "neurosymbolic failure = 1 - sat. [95% CP]",
          "neurosymbolic collision [95% CP]"], rows, notes, started)
    return 0


if __name__ == "__main__":
    sys.exit(main())
