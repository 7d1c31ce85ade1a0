"""Monte-Carlo closed-loop runs of the true stochastic kernel, and of the abstract MDP.

A run starts at a uniform point of an X0 cell, applies the composed planner, and moves
by ``x' = f(x, u) + μ_g(x, u) + σ·ε``; periodic axes wrap and leaving X ends the run as
a failure.  Success is judged on the *true* labels L(x) of the visited points with the
DFA of the formula over the full powerset of its propositions (independent of the
plan's sound cell labels): the run satisfies φ iff that DFA accepts within H steps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from nsverify.abstraction import FiniteMDP, mean_function
from nsverify.logic import compile_dfa
from nsverify.planning.plan import Plan
from nsverify.planning.runtime import ComposedPlanner
from nsverify.spec import Task

__all__ = ["CAUSES", "Controller", "Simulation", "clopper_pearson", "closed_loop",
           "failure_causes", "simulate", "simulate_abstract", "true_letters"]


@dataclass(frozen=True, eq=False)
class Simulation:
    trajectories: np.ndarray  # [E, H+1, n], NaN after a run stops
    success: np.ndarray  # [E] bool
    start_cells: np.ndarray  # [E]


def clopper_pearson(successes: int, trials: int, level: float = 0.95) -> tuple[float, float]:
    from scipy.stats import binomtest

    ci = binomtest(successes, trials).proportion_ci(level, method="exact")
    return float(ci.low), float(ci.high)


def true_letters(task: Task, x: np.ndarray, props: tuple[str, ...]) -> np.ndarray:
    """Mask (bit i = props[i]) of the propositions that hold at each point (closed boxes)."""
    regions = task.regions()
    mask = np.zeros(len(x), dtype=np.int64)
    for bit, name in enumerate(props):
        inside = np.zeros(len(x), dtype=bool)
        for box in regions[name]:
            inside |= box.contains_points(x)
        mask |= inside.astype(np.int64) << bit
    return mask


class Controller(Protocol):
    """What a closed loop runs: the runtime's interface (:class:`ComposedPlanner`, or
    :class:`nsverify.planning.falsify.NetworkController` for a plain network)."""

    def start(self, x: np.ndarray) -> np.ndarray: ...

    def control(self, x: np.ndarray, s: np.ndarray, k: int) -> np.ndarray: ...

    def advance(self, s: np.ndarray, x_next: np.ndarray) -> np.ndarray: ...

    def accepting(self, s: np.ndarray) -> np.ndarray: ...


Failed = Callable[[np.ndarray, np.ndarray, int], np.ndarray]


def closed_loop(task: Task, controller: Controller, x0: np.ndarray, horizon: int,
                rng: np.random.Generator, sigma: np.ndarray, failed: Failed | None = None,
                progress: Callable[[int], None] | None = None) -> tuple[np.ndarray,
                                                                        np.ndarray]:
    """Runs from the states ``x0`` [E, n] for ``horizon`` steps: trajectories [E, H+1, n]
    (NaN after a run stops) and success [E], judged on the true labels.  A run stops when
    it leaves X, when the true DFA accepts, when the controller's automaton accepts, or
    when ``failed(x, s, k)`` marks it (a failure); ``progress(1)`` after each step."""
    grid, mean = task.state_grid, mean_function(task)
    truth = compile_dfa(task.formula)
    delta = np.asarray(truth.delta, dtype=np.int64)
    accept = np.isin(np.arange(truth.n_states), list(truth.accepting))
    x = grid.wrap(np.array(x0, dtype=np.float64))  # a state is its point of [lower, upper)
    traj = np.full((len(x), horizon + 1, task.n), np.nan)
    traj[:, 0] = x
    s = controller.start(x)
    t = delta[truth.initial, true_letters(task, x, truth.propositions)]
    alive, success = np.ones(len(x), dtype=bool), accept[t].copy()
    for k in range(horizon):
        if progress is not None:
            progress(1)
        idx = np.flatnonzero(alive & ~success & ~controller.accepting(s))
        if len(idx) and failed is not None:
            stop = failed(x[idx], s[idx], k)
            alive[idx[stop]] = False
            idx = idx[~stop]
        if not len(idx):
            break
        u = controller.control(x[idx], s[idx], k)
        nxt = grid.wrap(mean(x[idx], u) + sigma * rng.standard_normal((len(idx), task.n)))
        inside = grid.abs(nxt) >= 0
        alive[idx[~inside]] = False
        keep = idx[inside]
        x[keep] = nxt[inside]
        traj[keep, k + 1] = nxt[inside]
        s[keep] = controller.advance(s[keep], nxt[inside])
        t[keep] = delta[t[keep], true_letters(task, nxt[inside], truth.propositions)]
        success[keep] |= accept[t[keep]]
    return traj, success


def simulate(task: Task, runtime: ComposedPlanner, episodes: int, seed: int,
             progress: Callable[[int], None] | None = None) -> Simulation:
    """``episodes`` closed-loop runs of the true kernel under the runtime's verified plan
    (``progress(1)`` after each of the H steps), from uniform points of the X0 cells.  A
    run stops when it leaves X, when the plan's DFA accepts, when the plan's DFA reaches a
    state that cannot accept, or when it enters a cell where the plan (over verified
    pairs) has no network (in both the run has failed; success is still judged on the
    true labels)."""
    rng = np.random.default_rng(seed)
    grid = task.state_grid
    cells = rng.choice(task.x0, size=episodes)
    lo, hi = grid.cell_bounds(cells)
    x = lo + (hi - lo) * rng.uniform(size=(episodes, task.n))

    def failed(xs: np.ndarray, s: np.ndarray, k: int) -> np.ndarray:
        return runtime.dead(s) | runtime.stranded(xs, s, k)  # type: ignore[no-any-return]

    traj, success = closed_loop(task, runtime, x, runtime.plan.horizon, rng,
                                np.asarray(task.dynamics.noise_std), failed, progress)
    return Simulation(traj, success, cells)


def simulate_abstract(mdp: FiniteMDP, plan: Plan, q0: int, episodes: int, seed: int) -> int:
    """Successes of the abstract MDP under Γ̂ from cell q0 (lost mass = failure)."""
    rng = np.random.default_rng(seed)
    matrix = mdp.matrix.tocsr()
    wins = 0
    for _ in range(episodes):
        q = q0
        s = int(plan.start_states(np.array([q]))[0])
        for k in range(plan.horizon + 1):
            if s in plan.accepting:
                wins += 1
                break
            if k == plan.horizon:
                break
            row = int(q * mdp.n_partitions + plan.policy[k, q, s])
            start, end = matrix.indptr[row], matrix.indptr[row + 1]
            r = rng.uniform()
            cum = np.cumsum(matrix.data[start:end])
            hit = int(np.searchsorted(cum, r, side="right"))
            if hit >= end - start:
                break  # lost mass
            q = int(matrix.indices[start + hit])
            s = int(plan.delta[s, plan.labels[q]])
    return wins


#: Why a run failed, in the order the causes are tried (the first that holds is its cause).
CAUSES = ("met a region the formula avoids", "left X", "reached a cell without a network",
          "ran out of the horizon")


def failure_causes(task: Task, runtime: ComposedPlanner, sim: Simulation) -> dict[str, int]:
    """The failed runs of ``sim`` by cause (:data:`CAUSES`), replayed from their
    trajectories: a run *met a region the formula avoids* when its true DFA failed at a
    step where it was in a region of a proposition the formula uses only negated (true
    labels: an obstacle, when the formula forbade it); else it *left X* when it stopped
    early with neither of the runtime's stops holding where it stopped; else it
    *reached a cell without a network* (the plan over the verified pairs has none
    there); else it *ran out of the horizon* (it was still running at step H or past a
    deadline of the formula, or the plan's own sound labels ruled it out).

    >>> CAUSES[:2]
    ('met a region the formula avoids', 'left X')
    """
    failed = np.flatnonzero(~sim.success)
    counts = dict.fromkeys(CAUSES, 0)
    if not len(failed):
        return counts
    traj = sim.trajectories[failed]
    steps = np.isfinite(traj[:, :, 0]).sum(axis=1) - 1  # the last step each run reached
    violated = _met_avoided(task, traj)
    s, last = runtime.start(traj[:, 0]), traj[:, 0].copy()
    for k in range(1, traj.shape[1]):
        moving = steps >= k
        s[moving] = runtime.advance(s[moving], traj[moving, k])
        last[moving] = traj[moving, k]
    horizon = traj.shape[1] - 1
    early = steps < horizon
    stranded = np.zeros(len(failed), dtype=bool)
    for k in np.unique(steps[early]).tolist():
        at = np.flatnonzero(early & (steps == k))
        stranded[at] = runtime.stranded(last[at], s[at], k)
    stopped = early & (runtime.dead(s) | stranded)
    cause = np.select([violated, early & ~stopped, stranded], [0, 1, 2], default=3)
    for i, n in zip(*np.unique(cause, return_counts=True), strict=True):
        counts[CAUSES[int(i)]] = int(n)
    return counts


def _met_avoided(task: Task, traj: np.ndarray) -> np.ndarray:
    """Runs whose true DFA (true labels, closed boxes) fell into a state from which it
    cannot accept at a step where the run was in a region of a proposition the formula
    avoids (one that occurs only negated): the run met an obstacle while the formula
    forbade it (``G[1,H] !obs`` does not forbid it at step 0)."""
    from nsverify.planning.dp import coreachable

    truth = compile_dfa(task.formula)
    delta = np.asarray(truth.delta, dtype=np.int64)
    live = coreachable(delta, truth.accepting)
    polarity = dict(task.labelling.polarity)
    bits = sum(1 << i for i, name in enumerate(truth.propositions)
               if polarity.get(name) == "negative")
    t = np.full(len(traj), truth.initial, dtype=np.int64)
    met = np.zeros(len(traj), dtype=bool)
    for k in range(traj.shape[1]):
        here = np.flatnonzero(np.isfinite(traj[:, k, 0]) & live[t])
        letters = true_letters(task, traj[here, k], truth.propositions)
        t[here] = delta[t[here], letters]
        met[here] |= ~live[t[here]] & (letters & bits != 0)
    return met
