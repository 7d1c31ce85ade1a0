"""``[training].episode = "rollout"``: the paper's multi-step episodes, for real.

The spec is a 1-D integrator x' = x + u on the periodic X = [0, 4) with four cells, so a
rollout never leaves X; the network's cell is q = [0, 1) and P = {K' ∈ [-0.5, 0.5],
b' ∈ [0, 4]}, so κ = 2.  With c = u² the reward -u² - |u - 2| is maximised by u* = 1/2
at every state.  Inputs near 0.5-2 move the state out of q within a step or two: a
"cell" episode ends there, a rollout goes on for its ``steps`` steps.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from nsverify.errors import SpecError
from nsverify.spec import TrainingConfig, loads_task
from nsverify.training import ppo
from nsverify.training.env import Batch, cells_of, dynamics_of, generators, reward
from nsverify.training.formal import TrainOptions, formal_train

RING = """
name = "ring"
[state_space]
lower = [0.0]
upper = [4.0]
cells = [4]
periodic = [true]
[controller_space]
lower = [[-0.5, 0.0]]
upper = [[0.5, 4.0]]
cells = [[1, 1]]
[dynamics]
model = "integrator"
params = { B = [[1.0]] }
noise_std = [0.01]
[propositions]
goal = [ { lower = [0.0], upper = [1.0] } ]
[task]
formula = "F[0,1] goal"
horizon = 1
initial = [ { lower = [0.0], upper = [1.0] } ]
probability = 0.5
"""
STEPS = 5
ROLLOUT = TrainingConfig(steps=STEPS, episode="rollout")


pytestmark = pytest.mark.usefixtures("torch_one_thread")


def _transitions(config: TrainingConfig, episodes: int, networks: int = 3) -> np.ndarray:
    """Transitions each network's PPO updates saw over ``episodes`` episodes."""
    task = loads_task(RING)
    pairs = [(0, 0)] * networks
    cells, options = cells_of(task, pairs), ppo.PPOOptions()
    seen = np.zeros(networks, dtype=np.int64)
    original = ppo.update

    def counting(learner, roll, *args, **kwargs):  # type: ignore[no-untyped-def]
        seen[:] += roll.alive.sum(axis=(1, 2))
        return original(learner, roll, *args, **kwargs)

    rngs = [np.random.default_rng([5, i]) for i in range(networks)]
    learner = ppo.init_learner(rngs, 1, (6,), 1, options)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(ppo, "update", counting)
        ppo.train(learner, cells, dynamics_of(task, config), rngs, episodes, options)
    return seen


def test_a_rollout_episode_is_steps_transitions() -> None:
    """48 rollouts of 5 steps are 240 transitions per network; the same 48 episodes
    ending on leaving q are far fewer (the state leaves q within a step or two)."""
    assert _transitions(ROLLOUT, 48).tolist() == [48 * STEPS] * 3
    cell = _transitions(replace(ROLLOUT, episode="cell"), 48)
    assert (cell >= 48).all() and (cell < 48 * 2).all(), cell


def test_the_rollout_is_the_closed_loop_and_its_return_adds_up() -> None:
    """Replaying a batch by hand -- u_t = NN(x_t) + σ_u ε_t, x_{t+1} = x_t + u_t + σ ε'_t
    (wrapped), r_t = -u_t² - |u_t - 2| -- gives the rollout's rewards at every one of
    the H steps, also after the state left q; the return is their sum."""
    task = loads_task(RING)
    cells, dyn = cells_of(task, [(0, 0), (0, 0)]), dynamics_of(task, ROLLOUT)
    learner = ppo.init_learner(generators(0, cells.pairs, 0), 1, (6,), 1, ppo.PPOOptions())
    batch = Batch.draw(generators(0, cells.pairs, 1), 4, STEPS, 1, 1)
    roll = ppo.rollout(learner, cells, dyn, batch)
    std = float(np.exp(learner.log_std.detach().numpy()[0, 0]))
    left = False
    for i, net in enumerate(ppo.networks(learner, cells)):
        x = batch.starts(cells)[i]  # [B, 1]
        for t in range(STEPS):
            left |= bool(np.any((x < 0.0) | (x >= 1.0)))
            u = net(x) + cells.scale[i] * std * batch.action_noise[i, :, t]
            np.testing.assert_allclose(roll.reward[i, :, t], -u[:, 0] ** 2 - np.abs(u[:, 0] - 2),
                                       rtol=1e-9, atol=1e-9)
            x = task.state_grid.wrap(x + u + 0.01 * batch.state_noise[i, :, t])
    assert left, "the replay never left q: the test would not tell a rollout from a cell episode"
    assert roll.alive.all()
    _, returns = ppo.gae(roll.reward, np.zeros_like(roll.reward), roll.alive, 1.0, 1.0)
    np.testing.assert_allclose(returns[..., 0], roll.reward.sum(-1), rtol=1e-12)
    assert roll.in_cell is not None and 0 < float(roll.in_cell.mean()) < 1


def test_one_step_rollouts_are_the_one_step_episodes_bit_for_bit() -> None:
    task = loads_task(RING)
    config = replace(TrainingConfig(), episodes=16, max_iter=2)
    cell = formal_train(task, [(0, 0), (1, 0)], config, TrainOptions())
    roll = formal_train(task, [(0, 0), (1, 0)], replace(config, episode="rollout"),
                        TrainOptions())
    for a, b in zip(cell, roll, strict=True):
        assert a.network is not None and b.network is not None
        for wa, wb in zip(a.network.weights + a.network.biases,
                          b.network.weights + b.network.biases, strict=True):
            assert wa.tobytes() == wb.tobytes()


def test_rollouts_are_reproducible_per_seed_and_certified() -> None:
    task = loads_task(RING)
    config = replace(ROLLOUT, episodes=32, max_iter=2)
    one, two = (formal_train(task, [(0, 0), (2, 0)], config, TrainOptions()) for _ in range(2))
    other = formal_train(task, [(0, 0), (2, 0)], replace(config, seed=1), TrainOptions())
    for a, b, c in zip(one, two, other, strict=True):
        assert a.certified and a.network is not None and b.network is not None
        assert all(x.tobytes() == y.tobytes()
                   for x, y in zip(a.network.weights, b.network.weights, strict=True))
        assert c.network is not None
        assert a.network.weights[0].tobytes() != c.network.weights[0].tobytes()


def test_rollout_training_reaches_the_optimum() -> None:
    """PPO on 5-step rollouts (the states spread over the whole ring) still finds
    u* = 1/2 on q: the multi-step advantages carry the right signal."""
    task = loads_task(RING)
    cells, dyn, options = cells_of(task, [(0, 0)] * 4), dynamics_of(task, ROLLOUT), \
        ppo.PPOOptions()
    rngs = [np.random.default_rng([1, i]) for i in range(4)]
    learner = ppo.init_learner(rngs, 1, (6,), 1, options)
    ppo.train(learner, cells, dyn, rngs, 400, options)
    held_out = np.linspace(0.005, 0.995, 101)[:, None]
    errors = [float(np.abs(net(held_out)[:, 0] - 0.5).mean())
              for net in ppo.networks(learner, cells)]
    assert max(errors) < 0.15, errors
    rewards = reward(dyn, cells, np.full((4, 1, 1), 0.5), np.full((4, 1, 1), 0.5))
    assert np.allclose(rewards, -0.25 - 1.5)  # the optimum's reward, as the docstring says


def test_the_spec_key_is_checked() -> None:
    text = RING + '\n[training]\nsteps = 40\nepisode = "rollout"\n'
    assert loads_task(text).training.episode == "rollout"
    assert loads_task(RING).training.episode == "cell"
    with pytest.raises(SpecError, match=r'\[training\].episode must be "cell" or "rollout"'):
        loads_task(RING + '\n[training]\nepisode = "paper"\n')


def test_rollout_libraries_do_not_depend_on_the_workers(tmp_path: Path) -> None:
    """``nsverify train`` with rollouts: 70 networks (3 chunks) on 1 and on 2 workers give
    the same library, byte for byte (a chunk's padding depends on its networks only)."""
    from nsverify.cli import main

    spec = tmp_path / "ring.toml"
    spec.write_text(RING.replace("cells = [4]", "cells = [70]").replace(
        'upper = [4.0]\ncells', 'upper = [70.0]\ncells')
        + '\n[training]\nhidden = [2]\nepisodes = 4\nmax_iter = 2\nsteps = 3\n'
          'episode = "rollout"\n')
    for workers in ("1", "2"):
        assert main(["train", str(spec), "-o", str(tmp_path / workers), "--workers",
                     workers]) == 0
    one, two = (sorted((p.name, p.read_bytes()) for p in (tmp_path / w).iterdir())
                for w in ("1", "2"))
    assert one == two and len(one) >= 4


def test_the_live_samples_are_gathered_in_order_with_zero_weight_padding() -> None:
    import torch

    keep = np.array([[True, False, True, False], [False, False, False, True]])
    x = torch.arange(24, dtype=torch.float64).reshape(2, 4, 3)
    (got,), weight = ppo._gather(keep, x)
    assert got[:, :, 0].tolist() == [[0.0, 6.0], [21.0, 12.0]]
    assert weight.tolist() == [[1.0, 1.0], [1.0, 0.0]]
