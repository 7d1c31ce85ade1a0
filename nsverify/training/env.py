"""Batched training episodes for many local networks at once (numpy only).

Network ``i`` of a batch acts on cell ``q_i`` with partition ``P_i``.  An episode starts
at a uniform point of ``q_i``; each step applies ``u``, receives

    r(x, u) = -w1 c(x, u) - w2 ||u - κ(x)||,    κ(x) = ct(P_i) [x; 1],

and moves by ``x' = f(x, u) + μ_g(x, u) + σ ε`` (the nominal model plus the GP mean where
the spec has one, with the spec's noise; periodic axes wrap).  How long an episode lasts
is the spec's ``[training].episode`` (:data:`EPISODES`):

* ``"cell"`` (the default): it stops when ``x'`` leaves ``q_i`` (the cell the network is
  responsible for) or after ``steps`` steps.  With the default ``steps = 1`` an episode
  is one transition, its objective the one-step reward, whose optimum has a closed form.
* ``"rollout"`` (the paper's setting): a rollout of ``steps`` steps (the task horizon H,
  say) of the closed loop ``x_{t+1} = f(x_t, NN(x_t)) + ...`` from the sampled state of
  ``q_i``, the network acting wherever the state goes; the rewards of all steps add up
  to the episode's return.  It stops early only if the state leaves the state space X
  (where the model and the grid are defined).

Both ends are terminal: the objective is the return of the capped episode itself.
Every random number comes from the network's own generator, so a network's episodes
never depend on which other networks share its batch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from nsverify.geometry import StateGrid, kappa
from nsverify.spec.model import Task, TrainingConfig
from nsverify.training.cost import CostFn, build_cost

__all__ = ["EPISODES", "Batch", "Cells", "Dynamics", "cells_of", "continues", "dynamics_of",
           "generators", "reward", "step"]

EPISODES = ("cell", "rollout")  # the values of [training].episode (module docstring)

Mean = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class Cells:
    """Per-network constants [L, ...]: cell boxes, partition centres and action scales."""

    q: np.ndarray  # [L] cell indices
    p: np.ndarray  # [L] partition indices
    lower: np.ndarray  # [L, n]
    upper: np.ndarray  # [L, n]
    p_lower: np.ndarray  # [L, m, n+1]
    p_upper: np.ndarray  # [L, m, n+1]

    def take(self, rows: Sequence[int]) -> Cells:
        """The constants of the networks at ``rows``."""
        idx = np.asarray(rows, dtype=np.int64)
        return Cells(self.q[idx], self.p[idx], self.lower[idx], self.upper[idx],
                     self.p_lower[idx], self.p_upper[idx])

    @property
    def pairs(self) -> list[tuple[int, int]]:
        return [(int(q), int(p)) for q, p in zip(self.q, self.p, strict=True)]

    @property
    def center(self) -> np.ndarray:
        return (self.lower + self.upper) / 2  # type: ignore[no-any-return]

    @property
    def half(self) -> np.ndarray:
        return (self.upper - self.lower) / 2  # type: ignore[no-any-return]

    @property
    def kappa(self) -> np.ndarray:
        """ct(P) [L, m, n+1]."""
        return (self.p_lower + self.p_upper) / 2  # type: ignore[no-any-return]

    @property
    def offset(self) -> np.ndarray:
        """κ(ct(q)) [L, m]: the centre controller's input at the cell centre."""
        return kappa(self.center, self.kappa)

    @property
    def scale(self) -> np.ndarray:
        """[L, m]: half the range of ``K'x + b'`` over x in q and K in P (at least 1e-3).

        Network outputs are trained in these units, so one learning rate serves
        partitions of every size."""
        reach = np.maximum(np.abs(self.lower), np.abs(self.upper))[:, None, :]
        width = self.p_upper - self.p_lower
        spread = np.sum(width[..., :-1] * reach, axis=-1) + width[..., -1]
        return np.maximum(spread / 2, 1e-3)  # type: ignore[no-any-return]


def cells_of(task: Task, pairs: Sequence[tuple[int, int]]) -> Cells:
    qs = np.array([q for q, _ in pairs], dtype=np.int64)
    ps = np.array([p for _, p in pairs], dtype=np.int64)
    lo, hi = task.state_grid.cell_bounds(qs)
    plo, phi = task.controller_grid.bounds(ps)
    return Cells(qs, ps, lo, hi, plo, phi)


@dataclass(frozen=True, eq=False)
class Dynamics:
    """What an episode needs from the task: the kernel mean, noise, grid and reward."""

    mean: Mean
    sigma: np.ndarray  # [n]
    grid: StateGrid
    cost: CostFn
    w1: float
    w2: float
    steps: int
    episode: str = "cell"  # one of EPISODES

    @property
    def rollout(self) -> bool:
        """Episodes run on outside the network's cell (the paper's setting)."""
        return self.episode == "rollout"


def dynamics_of(task: Task, config: TrainingConfig) -> Dynamics:
    from nsverify.abstraction import mean_function

    return Dynamics(mean_function(task), np.asarray(task.dynamics.noise_std, dtype=np.float64),
                    task.state_grid, build_cost(config.cost), config.w1, config.w2,
                    config.steps, config.episode)


def generators(seed: int, pairs: Sequence[tuple[int, int]],
               stream: int) -> list[np.random.Generator]:
    """One generator per network, keyed by (seed, q, P, stream) only."""
    return [np.random.default_rng(np.random.SeedSequence([seed, int(q), int(p), stream]))
            for q, p in pairs]


def reward(dyn: Dynamics, cells: Cells, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``r(x, u)`` for states x [L, B, n] and inputs u [L, B, m] -> [L, B]."""
    lsize, bsize = x.shape[:2]
    k = np.einsum("lmd,lbd->lbm", cells.kappa[..., :-1], x) + cells.kappa[:, None, :, -1]
    cost = dyn.cost(x.reshape(lsize * bsize, -1), u.reshape(lsize * bsize, -1))
    return -dyn.w1 * cost.reshape(lsize, bsize) - dyn.w2 * np.linalg.norm(u - k, axis=-1)  # type: ignore[no-any-return]


@dataclass(frozen=True, eq=False)
class Batch:
    """The random numbers of one PPO batch: B episodes of at most T steps per network."""

    start: np.ndarray  # [L, B, n] uniform in [0, 1)
    action_noise: np.ndarray  # [L, B, T, m]
    state_noise: np.ndarray  # [L, B, T, n]

    @classmethod
    def draw(cls, rngs: Sequence[np.random.Generator], episodes: int, steps: int, n: int,
             m: int) -> Batch:
        parts = [(g.random((episodes, n)), g.standard_normal((episodes, steps, m)),
                  g.standard_normal((episodes, steps, n))) for g in rngs]
        return cls(*(np.stack(arrays) for arrays in zip(*parts, strict=True)))

    def starts(self, cells: Cells) -> np.ndarray:
        width = cells.upper - cells.lower
        return cells.lower[:, None, :] + self.start * width[:, None, :]  # type: ignore[no-any-return]


def step(dyn: Dynamics, cells: Cells, x: np.ndarray, u: np.ndarray,
         noise: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One transition of every episode: (x', r, the cell of x' (-1 outside X))."""
    lsize, bsize, n = x.shape
    flat_x, flat_u = x.reshape(lsize * bsize, n), u.reshape(lsize * bsize, -1)
    nxt = dyn.grid.wrap(dyn.mean(flat_x, flat_u) + dyn.sigma * noise.reshape(-1, n))
    where = dyn.grid.abs(nxt).reshape(lsize, bsize)
    return nxt.reshape(lsize, bsize, n), reward(dyn, cells, x, u), where


def continues(dyn: Dynamics, cells: Cells, where: np.ndarray) -> np.ndarray:
    """[L, B]: whether an episode goes on from a state in cell ``where`` (see
    :func:`step`): still in its network's cell, or (``"rollout"``) still in X."""
    return where >= 0 if dyn.rollout else where == cells.q[:, None]
