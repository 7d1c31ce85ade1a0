"""Study 4's PPO stand-in: training with a learning curve (deterministic success on every
training workspace every ``every`` environment steps) and the plateau criterion."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from _study4_env import Workspace, WorkspaceVecEnv, evaluate
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

N_ENVS, N_STEPS, BATCH, EPOCHS, LR, NET = 256, 32, 2048, 10, 3e-4, (128, 128)
# initial log σ of a in [-1, 1]: σ_u = 0.30 x 3.128 = 0.94 rad/s, the exploration of the
# earlier +-1.5 rad/s version (log σ -0.5: 0.61 x 1.5 = 0.91 rad/s)
LOG_STD = -1.2
# plateau: the mean of the last PLATEAU_WINDOW checkpoints differs from the mean of the
# PLATEAU_WINDOW before them by less than PLATEAU_TOL in pooled success and less than
# RETURN_TOL in mean training return (reward units; a run that satisfies the task earns
# about 80-110).  Means of windows, not the span of one, because PPO's deterministic
# success oscillates by a few hundredths between checkpoints on its plateau.
PLATEAU_WINDOW, PLATEAU_TOL, RETURN_TOL = 3, 0.02, 2.5
CURVE_SEED = 7000  # the same start points and noise at every checkpoint


@dataclass(frozen=True)
class Checkpoint:
    timesteps: int
    success: dict[str, float]  # deterministic policy, per training workspace
    collision: dict[str, float]
    train_return: float  # mean return of the training episodes since the last checkpoint
    train_success: float  # (stochastic policy)

    @property
    def pooled(self) -> float:
        return float(np.mean(list(self.success.values())))


@dataclass
class Curve:
    every: int
    runs: int
    points: list[Checkpoint] = field(default_factory=list)
    seconds: float = 0.0  # spent evaluating the checkpoints

    def window_means(self, end: int) -> tuple[float, float, float, float] | None:
        """(success, return) means of the window ending at checkpoint ``end`` and of the
        window before it, or None if there are not enough checkpoints."""
        if end + 1 < 2 * PLATEAU_WINDOW:
            return None
        last = self.points[end - PLATEAU_WINDOW + 1:end + 1]
        before = self.points[end - 2 * PLATEAU_WINDOW + 1:end - PLATEAU_WINDOW + 1]
        return (float(np.mean([p.pooled for p in last])),
                float(np.mean([p.pooled for p in before])),
                float(np.mean([p.train_return for p in last])),
                float(np.mean([p.train_return for p in before])))

    def flat(self, end: int) -> bool:
        means = self.window_means(end)
        return means is not None and bool(abs(means[0] - means[1]) < PLATEAU_TOL and
                                          abs(means[2] - means[3]) < RETURN_TOL)

    def plateau_at(self) -> int | None:
        """The first checkpoint index meeting the plateau criterion, or None."""
        return next((i for i in range(len(self.points)) if self.flat(i)), None)


class CurveCallback(BaseCallback):
    """Evaluates the policy on every training workspace every ``curve.every`` steps (at
    the start of a rollout); with ``stop``, training ends at the first checkpoint meeting
    the plateau criterion (the model is the one evaluated there)."""

    def __init__(self, curve: Curve, workspaces: Sequence[Workspace], env: WorkspaceVecEnv,
                 bounds: tuple[float, float], stop: bool) -> None:
        super().__init__()
        self.curve, self.spaces, self.env, self.bounds = curve, workspaces, env, bounds
        self.next, self.seen, self.stop, self.flat = 0, 0, stop, False

    def _on_training_start(self) -> None:
        self._checkpoint()

    def _on_rollout_start(self) -> None:  # the policy after the last update
        if self.num_timesteps >= self.next:
            self._checkpoint()

    def _on_step(self) -> bool:  # False: stop before the next update
        return not (self.stop and self.flat)

    def _on_training_end(self) -> None:
        self._on_rollout_start()

    def _checkpoint(self) -> None:
        start = time.perf_counter()
        runs = {w.name: evaluate(self.model, w, self.curve.runs, CURVE_SEED + i, self.bounds)
                for i, w in enumerate(self.spaces)}
        recent = self.env.finished[self.seen:]
        self.seen = len(self.env.finished)
        returns = [r for r, _ in recent]
        self.curve.points.append(Checkpoint(
            int(self.num_timesteps), {k: float(v.success.mean()) for k, v in runs.items()},
            {k: float(v.collided.mean()) for k, v in runs.items()},
            float(np.mean(returns)) if returns else float("nan"),
            float(np.mean([s for _, s in recent])) if recent else float("nan")))
        self.next = self.num_timesteps + self.curve.every
        self.curve.seconds += time.perf_counter() - start
        self.flat = self.curve.flat(len(self.curve.points) - 1)
        p = self.curve.points[-1]
        print(f"  {p.timesteps:>9,} steps: success {p.pooled:.3f} (deterministic, pooled), "
              f"training return {p.train_return:.1f}", flush=True)


def train(workspaces: Sequence[Workspace], timesteps: int, seed: int,
          bounds: tuple[float, float], curve: Curve, stop: bool
          ) -> tuple[Any, dict[str, Any]]:
    """PPO on ``workspaces`` (one drawn per episode) for ``timesteps`` environment steps,
    rounded up to whole checkpoint intervals (``curve.every``, itself rounded up to whole
    rollouts), or to the plateau with ``stop``; the model and {seconds, timesteps (of
    the model's last update), episodes, stopped}."""
    rollout = N_ENVS * N_STEPS
    curve.every = -(-curve.every // rollout) * rollout
    timesteps = -(-timesteps // curve.every) * curve.every
    env = WorkspaceVecEnv(workspaces, N_ENVS, seed, bounds)
    model = PPO("MlpPolicy", env, n_steps=N_STEPS, batch_size=BATCH, n_epochs=EPOCHS,
                learning_rate=LR, gamma=0.99, gae_lambda=0.95, clip_range=0.2,
                ent_coef=0.0, seed=seed, device="cpu", verbose=0,
                policy_kwargs={"net_arch": {"pi": list(NET), "vf": list(NET)},
                               "log_std_init": LOG_STD})
    start = time.perf_counter()
    callback = CurveCallback(curve, workspaces, env, bounds, stop)
    model.learn(total_timesteps=timesteps, callback=callback)
    return model, {"seconds": time.perf_counter() - start, "max": timesteps,
                   "timesteps": curve.points[-1].timesteps, "episodes": len(env.finished),
                   "stopped": curve.points[-1].timesteps < timesteps}


def config_text() -> str:
    return (f"stable-baselines3 PPO, MLP {' x '.join(map(str, NET))} for policy and value, "
            f"{N_ENVS} batched envs, n_steps {N_STEPS}, batch {BATCH}, {EPOCHS} epochs, "
            f"lr {LR:g}, γ 0.99, GAE λ 0.95, clip 0.2, initial log σ {LOG_STD:g}")
