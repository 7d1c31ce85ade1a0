"""Batched PPO: it learns a closed-form optimum, and the test would catch a broken one.

The cell is q = [0, 1] of a 1-D integrator x' = x + u; the partition is K' ∈ [-0.5, 0.5],
b' ∈ [0, 4], so κ(x) = ct(P)[x; 1] = 2.  With steps = 1 and c = u², the reward is
r = -u² - |u - 2|, maximised by u* = 1/2 at every x (for u < 2: d/du = -2u + 1).  The
networks start near κ(ct(q)) = 2, 1.5 away from u*.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from nsverify.spec import TrainingConfig, loads_task
from nsverify.training import ppo
from nsverify.training.env import cells_of, dynamics_of, generators
from nsverify.training.formal import TrainOptions, formal_train

ONE_CELL = """
name = "one_cell"
[state_space]
lower = [0.0]
upper = [1.0]
cells = [1]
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
U_STAR = 0.5
THRESHOLD = 0.15  # mean |NN(x) - u*| over the cell, for every network (start: ~1.5)
HELD_OUT = np.linspace(0.005, 0.995, 101)[:, None]


pytestmark = pytest.mark.usefixtures("torch_one_thread")


def _errors(networks: int = 8, episodes: int = 800, seed: int = 0) -> np.ndarray:
    """Mean |NN(x) - u*| on held-out states of each of ``networks`` trained networks."""
    task = loads_task(ONE_CELL)
    pairs = [(0, 0)] * networks
    cells = cells_of(task, pairs)
    dyn = dynamics_of(task, TrainingConfig())
    options = ppo.PPOOptions()
    rngs = [np.random.default_rng([seed, i]) for i in range(networks)]
    learner = ppo.init_learner(rngs, 1, (6,), 1, options)
    ppo.train(learner, cells, dyn, rngs, episodes, options)
    return np.array([np.abs(net(HELD_OUT)[:, 0] - U_STAR).mean()
                     for net in ppo.networks(learner, cells)])


def test_ppo_reaches_the_closed_form_optimum() -> None:
    before = _errors(episodes=0)
    after = _errors()
    assert before.min() > 1.0  # they start near κ = 2
    assert after.max() < THRESHOLD, after


def _flipped(original: Callable[..., object]) -> Callable[..., object]:
    return lambda ratio, advantage, clip: -original(ratio, advantage, clip)  # type: ignore[operator]


def _no_reward(original: Callable[..., object]) -> Callable[..., object]:
    """An advantage that ignores the rewards (a common GAE slip: the TD error without r)."""
    def gae(reward, value, alive, gamma, lam):  # type: ignore[no-untyped-def]
        return original(np.zeros_like(reward), value, alive, gamma, lam)
    return gae


def _negated(original: Callable[..., object]) -> Callable[..., object]:
    def gae(reward, value, alive, gamma, lam):  # type: ignore[no-untyped-def]
        adv, ret = original(reward, value, alive, gamma, lam)  # type: ignore[misc]
        return -adv, ret
    return gae


@pytest.mark.parametrize(("name", "wrap"), [("clipped_surrogate", _flipped),
                                            ("gae", _no_reward), ("gae", _negated)],
                         ids=["flipped-gradient-sign", "advantage-without-reward",
                              "advantage-sign"])
def test_the_threshold_rejects_broken_ppo(monkeypatch: pytest.MonkeyPatch, name: str,
                                          wrap: Callable[..., Callable[..., object]]) -> None:
    """Every network trained by a mutant of the PPO update misses THRESHOLD (measured: the
    sign mutants end near 3.7, the reward-blind advantage at 0.3-2.2), so the test above
    fails on each of them."""
    monkeypatch.setattr(ppo, name, wrap(getattr(ppo, name)))
    assert _errors(networks=4).min() > THRESHOLD


def test_networks_in_a_batch_train_independently() -> None:
    """A network's result does not depend on which other networks share its batch."""
    task = loads_task(ONE_CELL)
    dyn = dynamics_of(task, TrainingConfig())
    options = ppo.PPOOptions()

    def trained(seeds: list[int]) -> list[np.ndarray]:
        rngs = [np.random.default_rng(s) for s in seeds]
        cells = cells_of(task, [(0, 0)] * len(seeds))
        learner = ppo.init_learner([np.random.default_rng(s) for s in seeds], 1, (6,), 1,
                                   options)
        ppo.train(learner, cells, dyn, rngs, 48, options)
        return [net.weights[0] for net in ppo.networks(learner, cells)]

    alone = trained([7])[0]
    together = trained([3, 7, 11])[1]
    np.testing.assert_allclose(together, alone, rtol=1e-12, atol=1e-12)


def test_fold_is_the_inverse_of_training_coordinates() -> None:
    task = loads_task(ONE_CELL)
    cells = cells_of(task, [(0, 0), (0, 0)])
    rngs = generators(0, cells.pairs, 0)
    learner = ppo.init_learner(rngs, 1, (4, 3), 1, ppo.PPOOptions())
    nets = ppo.networks(learner, cells)
    again = ppo.fold(ppo.training_layers(nets, cells), cells)
    for a, b in zip(nets, again, strict=True):
        np.testing.assert_allclose(a(HELD_OUT), b(HELD_OUT), rtol=1e-13, atol=1e-13)
        assert a.hidden == (4, 3)


def test_same_seed_same_bits_other_seed_other_bits() -> None:
    task = loads_task(ONE_CELL)
    config = replace(TrainingConfig(), episodes=32, max_iter=2)
    one = formal_train(task, [(0, 0)], config, TrainOptions())[0]
    two = formal_train(task, [(0, 0)], config, TrainOptions())[0]
    other = formal_train(task, [(0, 0)], replace(config, seed=1), TrainOptions())[0]
    assert one.network is not None and two.network is not None and other.network is not None
    for a, b in zip(one.network.weights, two.network.weights, strict=True):
        assert a.tobytes() == b.tobytes()
    assert one.network.weights[0].tobytes() != other.network.weights[0].tobytes()
