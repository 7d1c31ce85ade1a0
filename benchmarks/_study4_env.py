"""Study 4's workspaces, the PPO stand-in's observation, reward and batched training
environment, and its closed-loop evaluation (see study4.py's docstring)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from nsverify.abstraction import mean_function
from nsverify.geometry import Box
from nsverify.logic import compile_dfa
from nsverify.planning.simulate import true_letters
from nsverify.spec import Task, load_task

FORMULA = "F[0,40] goal & G[0,40] !obs"
RASTER = 0.1  # m, the geodesic-distance raster of the reward
PROGRESS, GOAL_BONUS, LOITER, SUCCESS_BONUS, CRASH = 10.0, 10.0, 1.0, 10.0, -20.0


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
        outside: np.ndarray = self.task.state_grid.abs(x) < 0
        return outside | inside(self.obs, x)  # type: ignore[no-any-return]

    def at_goal(self, x: np.ndarray) -> np.ndarray:
        return inside(self.goal, x)

    def distance(self, x: np.ndarray) -> np.ndarray:
        lower = np.asarray(self.task.state_grid.lower[:2])
        idx = ((x[:, :2] - lower) / RASTER).astype(int)
        ix = np.clip(idx[:, 0], 0, self.field.shape[0] - 1)
        iy = np.clip(idx[:, 1], 0, self.field.shape[1] - 1)
        return self.field[ix, iy]  # type: ignore[no-any-return]


def inside(boxes: Sequence[Box], x: np.ndarray) -> np.ndarray:
    out = np.zeros(len(x), dtype=bool)
    for box in boxes:
        out |= box.contains_points(x)
    return out


def boxes_key(boxes: Sequence[Box]) -> list[tuple[float, ...]]:
    """The x-y extents of ``boxes``, rounded and sorted (to compare workspaces)."""
    return sorted(tuple(round(v, 6) for v in (*b.lower[:2], *b.upper[:2])) for b in boxes)


def _xy_points(task: Task, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Points (x, y, mid-heading) of the mesh xs x ys (obstacles span every heading)."""
    grid = task.state_grid
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    mid = (grid.lower[2] + grid.upper[2]) / 2
    return np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, mid)], axis=1)


def _edges(free: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 8-connected edges between free raster cells (no corner cutting), as flat
    indices and lengths (m)."""
    nx, ny = free.shape
    index = np.arange(nx * ny).reshape(nx, ny)
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    rows, cols, weights = [], [], []
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        i2, j2 = ii + dx, jj + dy
        ok = (i2 >= 0) & (i2 < nx) & (j2 >= 0) & (j2 < ny)
        a, b, c, d = ii[ok], jj[ok], i2[ok], j2[ok]
        good = free[a, b] & free[c, d]
        if dx and dy:
            good &= free[c, b] & free[a, d]
        rows.append(index[a, b][good])
        cols.append(index[c, d][good])
        weights.append(np.full(int(good.sum()), RASTER * np.hypot(dx, dy)))
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)


def _geodesic(task: Task, obs: Sequence[Box], goal: Sequence[Box]) -> np.ndarray:
    """Shortest free path length (m) from each RASTER cell centre to a goal cell;
    obstacle / unreachable cells get the largest finite value + 1."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    grid = task.state_grid
    nx, ny = (round((grid.upper[d] - grid.lower[d]) / RASTER) for d in (0, 1))
    pts = _xy_points(task, grid.lower[0] + RASTER * (np.arange(nx) + 0.5),
                     grid.lower[1] + RASTER * (np.arange(ny) + 0.5))
    free = (~inside(obs, pts)).reshape(nx, ny)
    target = inside(goal, pts).reshape(nx, ny) & free
    r, c, w = _edges(free)
    graph = coo_matrix((w, (r, c)), shape=(nx * ny, nx * ny)).tocsr()
    dist = dijkstra(graph, directed=False, indices=np.flatnonzero(target.ravel()),
                    min_only=True)
    finite = np.isfinite(dist)
    dist[~finite] = dist[finite].max() + 1.0
    return dist.reshape(nx, ny)  # type: ignore[no-any-return]


def load_workspaces(specs: Path, train: Sequence[str], others: Sequence[str]
                    ) -> list[Workspace]:
    """The training workspaces, then those of ``others`` whose spec exists; each marked
    with the training workspace whose obstacles it shares, if any."""
    out: list[Workspace] = []
    for name in [*train, *(n for n in others if (specs / f"{n}.toml").exists())]:
        task = load_task(specs / f"{name}.toml")
        if task.formula.replace(" ", "") != FORMULA.replace(" ", ""):
            raise SystemExit(f"{name}: formula {task.formula!r} is not {FORMULA!r}")
        regions = task.regions()
        obs, goal = tuple(regions["obs"]), tuple(regions["goal"])
        edges = task.state_grid.edges
        centres = [(e[:-1] + e[1:]) / 2 for e in edges[:2]]
        occupancy = inside(obs, _xy_points(task, *centres)).astype(np.float32)
        same = next((w.name for w in out if w.trained and
                     boxes_key(w.obs) == boxes_key(obs)), None)
        out.append(Workspace(name, task, obs, goal, occupancy, _geodesic(task, obs, goal),
                             name in train, None if name in train else same))
    return out


def reachable_inputs(task: Task) -> tuple[float, float]:
    """[min, max] of u = K'x + b' over x in X and (K', b') in the controller space: the
    turn rates the planner's networks can reach (each is affine within the controller
    partition it is certified for, and the partitions cover the space).  For fixed
    (K', b') u is linear in x, so the extremes lie at the corners of X (suprema: the
    periodic heading's upper edge belongs to the next period)."""
    grid, ctrl = task.state_grid, task.controller_grid
    lo, hi = np.asarray(ctrl.lower[0]), np.asarray(ctrl.upper[0])
    corners = np.array(np.meshgrid(*zip(grid.lower, grid.upper, strict=True),
                                   indexing="ij")).reshape(grid.n, -1).T
    u_lo = lo[-1] + np.minimum(corners * lo[:-1], corners * hi[:-1]).sum(axis=1)
    u_hi = hi[-1] + np.maximum(corners * lo[:-1], corners * hi[:-1]).sum(axis=1)
    return float(u_lo.min()), float(u_hi.max())


def turn_rate(a: np.ndarray, bounds: tuple[float, float]) -> np.ndarray:
    """The action a in [-1, 1] (clipped) mapped linearly onto ``bounds`` (rad/s), [E, 1]."""
    a = np.clip(np.asarray(a, dtype=float).reshape(-1, 1), -1.0, 1.0)
    return bounds[0] + (a + 1.0) / 2.0 * (bounds[1] - bounds[0])  # type: ignore[no-any-return]


def observe(ws: Workspace, x: np.ndarray, k: np.ndarray | int, reached: np.ndarray
            ) -> np.ndarray:
    """(x, y) scaled to [0, 1], cos, sin of the heading, k / H, goal visited, occupancy."""
    grid = ws.task.state_grid
    lo, hi = np.asarray(grid.lower[:2]), np.asarray(grid.upper[:2])
    k = np.broadcast_to(np.asarray(k, dtype=float), (len(x),))
    own = np.column_stack([(x[:, :2] - lo) / (hi - lo), np.cos(x[:, 2]), np.sin(x[:, 2]),
                           k / ws.task.horizon, reached.astype(float)])
    grid_part = np.broadcast_to(ws.occupancy, (len(x), len(ws.occupancy)))
    return np.hstack([own, grid_part]).astype(np.float32)


def x0_points(task: Task, rng: np.random.Generator, count: int) -> np.ndarray:
    """Uniform points of X0, as ``nsverify simulate`` draws them."""
    cells = rng.choice(task.x0, size=count)
    lo, hi = task.state_grid.cell_bounds(cells)
    return lo + (hi - lo) * rng.uniform(size=(count, task.n))  # type: ignore[no-any-return]


def step_reward(ws: Workspace, x: np.ndarray, nxt: np.ndarray, k: np.ndarray,
                reached: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Reward, episode end, success and the updated goal-visited flag of one step."""
    hit = ws.hits(nxt)
    goal = ws.at_goal(nxt) & ~hit
    r = np.where(reached, LOITER, PROGRESS * (ws.distance(x) - ws.distance(nxt)))
    r += GOAL_BONUS * (goal & ~reached)
    reached = reached | goal
    end = k >= ws.task.horizon
    won = end & reached & ~hit
    r = np.where(hit, CRASH, r + SUCCESS_BONUS * won)
    return r, hit | end, won, reached


class WorkspaceVecEnv(VecEnv):
    """``n_envs`` Dubins episodes stepped as one batch; each runs in one of
    ``workspaces``, drawn uniformly at its reset.  ``finished`` records every episode's
    return and success."""

    def __init__(self, workspaces: Sequence[Workspace], n_envs: int, seed: int,
                 bounds: tuple[float, float]) -> None:
        self.dim = dim = 6 + len(workspaces[0].occupancy)
        super().__init__(n_envs, spaces.Box(-np.inf, np.inf, (dim,), np.float32),
                         spaces.Box(-1.0, 1.0, (1,), np.float32))
        self.spaces, self.bounds = list(workspaces), bounds
        self.rng = np.random.default_rng(seed)
        self.means = [mean_function(w.task) for w in workspaces]
        self.sigmas = [np.asarray(w.task.dynamics.noise_std) for w in workspaces]
        self.w = np.zeros(n_envs, dtype=int)
        self.x = np.zeros((n_envs, workspaces[0].task.n))
        self.k = np.zeros(n_envs, dtype=int)
        self.reached = np.zeros(n_envs, dtype=bool)
        self.ret = np.zeros(n_envs)
        self.actions = np.zeros((n_envs, 1))
        self.finished: list[tuple[float, bool]] = []  # (return, success) per episode

    def _reset(self, idx: np.ndarray) -> None:
        self.w[idx] = self.rng.integers(0, len(self.spaces), len(idx))
        for i in idx:
            self.x[i] = x0_points(self.spaces[self.w[i]].task, self.rng, 1)[0]
        self.k[idx], self.reached[idx], self.ret[idx] = 0, False, 0.0

    def _obs(self) -> np.ndarray:
        out = np.zeros((self.num_envs, self.dim), dtype=np.float32)
        for j, ws in enumerate(self.spaces):
            rows = np.flatnonzero(self.w == j)
            if len(rows):
                out[rows] = observe(ws, self.x[rows], self.k[rows], self.reached[rows])
        return out

    def reset(self) -> np.ndarray:
        self._reset(np.arange(self.num_envs))
        return self._obs()

    def step_async(self, actions: np.ndarray) -> None:
        self.actions = np.asarray(actions, dtype=float).reshape(self.num_envs, 1)

    def step_wait(self) -> Any:
        u = turn_rate(self.actions, self.bounds)
        reward, done, won = np.zeros(self.num_envs), np.zeros(self.num_envs, bool), \
            np.zeros(self.num_envs, bool)
        for j, ws in enumerate(self.spaces):
            rows = np.flatnonzero(self.w == j)
            if not len(rows):
                continue
            x = self.x[rows]
            noise = self.sigmas[j] * self.rng.standard_normal(x.shape)
            nxt = ws.task.state_grid.wrap(self.means[j](x, u[rows]) + noise)
            self.k[rows] += 1
            reward[rows], done[rows], won[rows], self.reached[rows] = step_reward(
                ws, x, nxt, self.k[rows], self.reached[rows])
            self.x[rows] = nxt
        self.ret += reward
        obs = self._obs()
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        idx = np.flatnonzero(done)
        for i in idx:
            infos[i]["terminal_observation"] = obs[i]
            self.finished.append((float(self.ret[i]), bool(won[i])))
        if len(idx):
            self._reset(idx)
            obs[idx] = self._obs()[idx]
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        if attr_name == "render_mode":
            return [None] * self.num_envs
        raise AttributeError(attr_name)

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        raise AttributeError(attr_name)

    def env_method(self, method_name: str, *args: Any, indices: Any = None,
                   **kwargs: Any) -> list[Any]:
        raise AttributeError(method_name)

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
        return [False] * self.num_envs


@dataclass(frozen=True)
class Runs:
    trajectories: np.ndarray  # [E, H+1, n], NaN after a collision
    success: np.ndarray  # [E]
    collided: np.ndarray  # [E]


def evaluate(model: Any, ws: Workspace, runs: int, seed: int,
             bounds: tuple[float, float]) -> Runs:
    """``runs`` closed-loop runs of the deterministic policy on ws's true kernel, judged
    by the DFA of the formula on the true labels (checked against 'goal visited within H
    and no collision')."""
    task, rng = ws.task, np.random.default_rng(seed)
    grid, mean, sigma = task.state_grid, mean_function(task), np.asarray(task.dynamics.noise_std)
    dfa = compile_dfa(task.formula)
    delta = np.asarray(dfa.delta, dtype=np.int64)
    x = x0_points(task, rng, runs)
    traj = np.full((runs, task.horizon + 1, task.n), np.nan)
    traj[:, 0] = x
    collided, reached = ws.hits(x), ws.at_goal(x)
    t = delta[dfa.initial, true_letters(task, x, dfa.propositions)]
    for k in range(task.horizon):
        idx = np.flatnonzero(~collided)
        if not len(idx):
            break
        a, _ = model.predict(observe(ws, x[idx], k, reached[idx]), deterministic=True)
        nxt = grid.wrap(mean(x[idx], turn_rate(a, bounds)) +
                        sigma * rng.standard_normal((len(idx), task.n)))
        traj[idx, k + 1] = nxt
        ok = grid.abs(nxt) >= 0  # a run that left X keeps a stale DFA state
        t[idx[ok]] = delta[t[idx[ok]], true_letters(task, nxt[ok], dfa.propositions)]
        collided[idx] |= ws.hits(nxt)
        reached[idx] |= ws.at_goal(nxt) & ~ws.hits(nxt)
        x[idx] = nxt
    success = np.isin(t, list(dfa.accepting)) & ~collided
    wrong = int((success != (reached & ~collided)).sum())
    if wrong:
        raise SystemExit(f"{ws.name}: the DFA of {task.formula!r} disagrees with 'goal "
                         f"within H and no collision' on {wrong} runs")
    return Runs(traj, success, collided)
