"""The task spec as frozen data (docs/spec.md)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nsverify.geometry import Box, ControllerGrid, Labelling, StateGrid

__all__ = ["BUILTIN_MODELS", "Dynamics", "GPConfig", "Task", "TrainingConfig"]

BUILTIN_MODELS = ("dubins", "integrator", "unicycle2d")


@dataclass(frozen=True)
class GPConfig:
    """Learn the mean model error from data: arrays X [k,n], U [k,m], Y [k,n] in ``data``.

    ``sha256``: of the data file's bytes when the spec was loaded (part of the task's
    identity); the fit refuses a file that has changed since (None: not checked).
    """

    data: Path
    length_scale: tuple[float, ...] | None
    sha256: str | None = None


@dataclass(frozen=True)
class Dynamics:
    """``x' ~ N(f(x,u) + μ_g(x,u), diag(noise_std²))``."""

    model: str
    params: tuple[tuple[str, Any], ...]
    noise_std: tuple[float, ...]
    gp: GPConfig | None = None
    source_sha256: str | None = None  # a user model's module source (part of the identity)

    def param(self, name: str, default: Any) -> Any:
        return dict(self.params).get(name, default)


@dataclass(frozen=True)
class TrainingConfig:
    """The optional ``[training]`` table (Alg. 1-2); the defaults are those of docs/spec.md.

    Rewards are ``r(x, u) = -w1 c(x, u) - w2 ||u - κ(x)||`` with ``κ(x) = ct(P) [x; 1]``;
    ``cost`` is ``"energy"`` (``c = ||u||²``) or ``"package.module:function"``;
    ``episode`` says when an episode ends (:mod:`nsverify.training.env`).
    """

    hidden: tuple[int, ...] = (6,)
    episodes: int = 800
    steps: int = 1
    w1: float = 1.0
    w2: float = 1.0
    cost: str = "energy"
    max_iter: int = 10
    seed: int = 0
    episode: str = "cell"  # "cell" (ends on leaving q) or "rollout" (the paper's)


@dataclass(frozen=True, eq=False)
class Task:
    """A loaded, validated task; ``labelling`` and ``x0`` are derived at load time."""

    name: str
    path: Path | None
    sha256: str
    state_grid: StateGrid
    controller_grid: ControllerGrid
    dynamics: Dynamics
    propositions: tuple[tuple[str, tuple[Box, ...]], ...]
    formula: str
    horizon: int
    initial: tuple[Box, ...]
    probability: float
    labelling: Labelling
    x0: np.ndarray
    warnings: tuple[str, ...] = ()
    training: TrainingConfig = TrainingConfig()
    source_sha256: str = ""  # of the spec file's bytes alone (``sha256`` is the identity)
    dual_labelling: Labelling | None = None  # the dual labels (nsverify.imdp, section 5)

    @property
    def n(self) -> int:
        return self.state_grid.n

    @property
    def m(self) -> int:
        return self.controller_grid.m

    def regions(self) -> dict[str, tuple[Box, ...]]:
        return dict(self.propositions)
