"""Batched PPO: L local networks trained at once, one forward/backward for all of them.

Every tensor carries the network index first: policy layers ``W_l`` [L, out, in] and
``b_l`` [L, out] (the library's ReLU network, any depth), a state-independent log
standard deviation [L, m], and a value baseline (its own small ReLU network per local
network, same stacking).  The loss is the *sum* of the per-network PPO losses, and
advantages are normalised per network, gradients are clipped per network and Adam is
elementwise, so each network's update is exactly what it would be if trained alone.

The policy is Gaussian, ``u ~ N(NN(x), diag(σ²))``; PPO maximises the clipped surrogate
``min(ρ A, clip(ρ, 1-ε, 1+ε) A)`` with advantages from GAE(γ, λ) on the value baseline,
plus ``value_coef`` times the value regression loss.  Inside training the network sees
cell-relative inputs ``z = (x - ct(q)) / half-width`` and produces outputs in units of
the partition's action scale around ``κ(ct(q))``; both maps are affine, so
:func:`networks` folds them exactly into the first and last layers and the result is a
plain ReLU network of the raw state (what is projected, certified and stored).

Why no library's PPO: stable-baselines3 trains one policy per model (its vectorised
environments share that one policy), so L networks would mean L models and L small
updates per step -- the cost this module removes.  TorchRL's ``ClipPPOLoss`` reduces the
loss over the whole batch and normalises advantages across it, which couples the
networks (each one's step size would depend on the others), and its GAE functional
would fit but brings torchrl and tensordict for a ten-line recursion.  So the loss, GAE
and per-network clipping are written out here, compactly.

With ``[training].episode = "rollout"`` most steps of a capped rollout may lie past its
end (the state left X) and most of its states outside q: the gradient steps then see
each network's live samples only (gathered, padded to the batch's largest count with
weight 0), and the partition hinge loss -- which needs the Jacobian -- only the samples
in q.  One-transition episodes keep the plain full-batch arithmetic.

All arithmetic is float64.  Random numbers come from per-network numpy generators
(:mod:`nsverify.training.env`), so runs are bit-for-bit reproducible on CPU.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from nsverify.nn.network import ReluNetwork
from nsverify.training.env import Batch, Cells, Dynamics, continues, step

if TYPE_CHECKING:
    import torch

__all__ = ["Adam", "Learner", "PPOOptions", "Partitions", "clipped_surrogate", "fold", "gae",
           "init_learner", "load_output_layers", "networks", "partition_excess", "train",
           "training_layers", "update"]

Layers = list[tuple["torch.Tensor", "torch.Tensor"]]
NpLayers = list[tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class PPOOptions:
    """PPO hyper-parameters (recorded in every artifact they influence)."""

    batch_episodes: int = 16  # episodes per network per update
    epochs: int = 10  # gradient steps per update (full batch)
    learning_rate: float = 0.01
    clip: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    value_coef: float = 0.5
    entropy_coef: float = 0.0
    max_grad_norm: float = 1.0
    value_hidden: tuple[int, ...] = (16,)
    init_std: float = 0.3  # initial σ in units of the partition's action scale
    partition_coef: float = 10.0  # weight of the hinge loss keeping sampled pieces in P


@dataclass(eq=False)
class Adam:
    """Adam (Kingma & Ba), elementwise, so stacked networks update independently.

    Written out because constructing ``torch.optim.Adam`` the first time imports
    ``torch._dynamo`` (measured 1 s), which would dominate a runtime transfer of a few
    networks; the update itself is the textbook one.
    """

    params: list[torch.Tensor]
    lr: float
    beta1: float = 0.9
    beta2: float = 0.999
    eps: float = 1e-8
    steps: int = 0
    first: list[torch.Tensor] = field(default_factory=list)
    second: list[torch.Tensor] = field(default_factory=list)

    def __post_init__(self) -> None:
        import torch

        self.first = [torch.zeros_like(p) for p in self.params]
        self.second = [torch.zeros_like(p) for p in self.params]

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    def step(self) -> None:
        import torch

        self.steps += 1
        c1, c2 = 1 - self.beta1 ** self.steps, 1 - self.beta2 ** self.steps
        with torch.no_grad():
            for p, m, v in zip(self.params, self.first, self.second, strict=True):
                if p.grad is None:
                    continue
                m.mul_(self.beta1).add_(p.grad, alpha=1 - self.beta1)
                v.mul_(self.beta2).addcmul_(p.grad, p.grad, value=1 - self.beta2)
                p.sub_(self.lr * (m / c1) / (torch.sqrt(v / c2) + self.eps))


@dataclass(eq=False)
class Learner:
    """The mutable training state of one batch of networks."""

    policy: Layers
    log_std: torch.Tensor  # [L, m]
    value: Layers
    optimizer: Adam
    return_mean: torch.Tensor | None = None  # [L]: value targets are normalised per network
    return_scale: torch.Tensor | None = None


def _he(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    return rng.normal(0.0, np.sqrt(2.0 / cols), (rows, cols))


def _policy_init(rng: np.random.Generator, sizes: Sequence[int]) -> NpLayers:
    """Hidden hyperplanes through the cell (|b| < ||w||_1 on z in [-1, 1]^n), small outputs."""
    layers: NpLayers = []
    for i in range(len(sizes) - 1):
        w = _he(rng, sizes[i + 1], sizes[i])
        if i == 0:
            b = rng.uniform(-0.8, 0.8, sizes[1]) * np.abs(w).sum(axis=1)
        elif i < len(sizes) - 2:
            b = rng.normal(0.0, 0.1, sizes[i + 1])
        else:
            w, b = rng.normal(0.0, 0.1 / np.sqrt(sizes[i]), w.shape), np.zeros(sizes[i + 1])
        layers.append((w, b))
    return layers


def _value_init(rng: np.random.Generator, sizes: Sequence[int]) -> NpLayers:
    layers = [(_he(rng, sizes[i + 1], sizes[i]), np.zeros(sizes[i + 1]))
              for i in range(len(sizes) - 1)]
    layers[-1] = (layers[-1][0] * 0.1, layers[-1][1])
    return layers


def _stack(per_net: Sequence[NpLayers], device: str) -> Layers:
    import torch

    out = []
    for layer in range(len(per_net[0])):
        w = np.stack([net[layer][0] for net in per_net])
        b = np.stack([net[layer][1] for net in per_net])
        out.append((torch.tensor(w, dtype=torch.float64, device=device, requires_grad=True),
                    torch.tensor(b, dtype=torch.float64, device=device, requires_grad=True)))
    return out


def init_learner(rngs: Sequence[np.random.Generator], n: int, hidden: Sequence[int], m: int,
                 options: PPOOptions, device: str = "cpu", train_hidden: bool = True,
                 policy: Sequence[Sequence[tuple[np.ndarray, np.ndarray]]] | None = None,
                 ) -> Learner:
    """Fresh stacked networks (one generator per network), or ``policy`` given in
    training coordinates (see :func:`load_networks`).  ``train_hidden=False`` freezes the
    hidden layers: only the output layer, σ and the value baseline learn."""
    import torch

    if not hidden:
        raise ValueError("a local network needs at least one hidden layer")
    sizes = [n, *hidden, m]
    nets = [list(p) for p in policy] if policy is not None else \
        [_policy_init(g, sizes) for g in rngs]
    values = [_value_init(g, [n + 1, *options.value_hidden, 1]) for g in rngs]
    layers, value = _stack(nets, device), _stack(values, device)
    log_std = torch.full((len(nets), m), float(np.log(options.init_std)), dtype=torch.float64,
                         device=device, requires_grad=True)
    if not train_hidden:
        for w, b in layers[:-1]:
            w.requires_grad_(False)
            b.requires_grad_(False)
    params = [t for pair in layers + value for t in pair if t.requires_grad] + [log_std]
    return Learner(layers, log_std, value, Adam(params, options.learning_rate))


def _mlp(layers: Layers, x: torch.Tensor) -> torch.Tensor:
    import torch

    for i, (w, b) in enumerate(layers):
        x = torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
        if i < len(layers) - 1:
            x = torch.relu(x)
    return x


def fold(coords: Sequence[Sequence[tuple[np.ndarray, np.ndarray]]],
         cells: Cells) -> list[ReluNetwork]:
    """Raw-state ReLU networks from layers in training coordinates (network i on cell
    ``cells.q[i]``): the input map folds into the first layer, the output map into the
    last.  :func:`training_layers` is its inverse."""
    out = []
    for i, layers in enumerate(coords):
        ws, bs = [w.copy() for w, _ in layers], [b.copy() for _, b in layers]
        ws[0] = ws[0] / cells.half[i][None, :]
        bs[0] = bs[0] - ws[0] @ cells.center[i]
        ws[-1] = ws[-1] * cells.scale[i][:, None]
        bs[-1] = bs[-1] * cells.scale[i] + cells.offset[i]
        out.append(ReluNetwork(tuple(ws), tuple(bs)))
    return out


def networks(learner: Learner, cells: Cells) -> list[ReluNetwork]:
    """The raw-state ReLU networks of a learner (what is projected and certified)."""
    layers = [(w.detach().cpu().numpy(), b.detach().cpu().numpy()) for w, b in learner.policy]
    return fold([[(w[i], b[i]) for w, b in layers] for i in range(len(cells.q))], cells)


def training_layers(nets: Sequence[ReluNetwork],
                    cells: Cells) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """The inverse of :func:`networks`: raw networks in training coordinates."""
    out = []
    for i, net in enumerate(nets):
        layers = [(w.copy(), b.copy()) for w, b in zip(net.weights, net.biases, strict=True)]
        w0, b0 = layers[0]
        layers[0] = (w0 * cells.half[i][None, :], b0 + w0 @ cells.center[i])
        wf, bf = layers[-1]
        layers[-1] = (wf / cells.scale[i][:, None], (bf - cells.offset[i]) / cells.scale[i])
        out.append(layers)
    return out


def load_output_layers(learner: Learner, nets: Sequence[ReluNetwork], cells: Cells,
                       rows: Sequence[int]) -> None:
    """Overwrite the output layer of the networks at ``rows`` (after a projection) with
    those of the raw networks ``nets`` (one per row; ``cells`` covers the whole batch)."""
    import torch

    if not rows:
        return
    coords = training_layers(nets, cells.take(rows))
    w, b = learner.policy[-1]
    idx = torch.as_tensor(list(rows), dtype=torch.int64)
    with torch.no_grad():
        w[idx] = torch.from_numpy(np.stack([c[-1][0] for c in coords])).to(w.device)
        b[idx] = torch.from_numpy(np.stack([c[-1][1] for c in coords])).to(b.device)


@dataclass(frozen=True, eq=False)
class Rollout:
    """B episodes of at most T steps per network, flattened to [L, B*T] (t-major inside)."""

    inputs: torch.Tensor  # [L, N, n]   cell-relative states
    value_inputs: torch.Tensor  # [L, N, n+1] with t/T
    actions: torch.Tensor  # [L, N, m]   in training units
    log_prob: torch.Tensor  # [L, N]
    reward: np.ndarray  # [L, B, T]
    alive: np.ndarray  # [L, B, T] the step was taken
    in_cell: torch.Tensor | None = None  # [L, N] 1.0 where x_t lies in q ("rollout" only)


def _log_prob(mean: torch.Tensor, log_std: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    import torch

    var = torch.exp(2 * log_std).unsqueeze(1)
    return (-0.5 * (y - mean) ** 2 / var - log_std.unsqueeze(1)).sum(-1)


def rollout(learner: Learner, cells: Cells, dyn: Dynamics, batch: Batch,
            device: str = "cpu") -> Rollout:
    """B episodes per network under the current policy (see :mod:`nsverify.training.env`
    for when an episode ends)."""
    import torch

    x = start = batch.starts(cells)
    lsize, bsize, steps = batch.action_noise.shape[:3]
    alive = in_q = np.ones((lsize, bsize), dtype=bool)
    zs, ys, rewards, alives, in_qs = [], [], [], [], []
    scale, offset = cells.scale[:, None, :], cells.offset[:, None, :]
    std = torch.exp(learner.log_std.detach()).unsqueeze(1)
    for t in range(steps):
        z = (x - cells.center[:, None, :]) / cells.half[:, None, :]
        with torch.no_grad():
            mean = _mlp(learner.policy, torch.from_numpy(z).to(device))
            y = mean + std * torch.from_numpy(batch.action_noise[:, :, t]).to(device)
        u = offset + scale * y.cpu().numpy()
        nxt, r, where = step(dyn, cells, x, u, batch.state_noise[:, :, t])
        zs.append(z)
        ys.append(y)
        rewards.append(r)
        alives.append(alive)
        in_qs.append(in_q)
        alive = alive & continues(dyn, cells, where)
        in_q = where == cells.q[:, None]
        x = np.where(alive[..., None], nxt, start)
    z_all = np.stack(zs, axis=1).reshape(lsize, steps * bsize, -1)
    tfeat = np.repeat(np.arange(steps) / steps, bsize)[None, :, None].repeat(lsize, 0)
    inputs = torch.from_numpy(z_all).to(device)
    actions = torch.stack(ys, dim=1).reshape(lsize, steps * bsize, -1)
    with torch.no_grad():
        log_prob = _log_prob(_mlp(learner.policy, inputs), learner.log_std, actions)
    in_cell = torch.from_numpy(np.stack(in_qs, axis=1).reshape(lsize, -1).astype(np.float64)
                               ).to(device) if dyn.rollout else None
    return Rollout(inputs, torch.cat([inputs, torch.from_numpy(tfeat).to(device)], -1),
                   actions, log_prob, np.stack(rewards, axis=-1), np.stack(alives, axis=-1),
                   in_cell)


def gae(reward: np.ndarray, value: np.ndarray, alive: np.ndarray, gamma: float,
        lam: float) -> tuple[np.ndarray, np.ndarray]:
    """GAE(γ, λ) advantages and returns over [..., T]; an episode ends (no bootstrap)
    after its last alive step.

    >>> adv, ret = gae(np.array([[1.0, 1.0]]), np.array([[0.5, 0.5]]),
    ...                np.array([[True, True]]), 1.0, 1.0)
    >>> adv.tolist(), ret.tolist()
    ([[1.5, 0.5]], [[2.0, 1.0]])
    """
    adv = np.zeros_like(reward)
    last = np.zeros(reward.shape[:-1])
    steps = reward.shape[-1]
    for t in range(steps - 1, -1, -1):
        cont = alive[..., t + 1] if t + 1 < steps else np.zeros(reward.shape[:-1], dtype=bool)
        nxt = np.where(cont, value[..., t + 1] if t + 1 < steps else 0.0, 0.0)
        delta = reward[..., t] + gamma * nxt - value[..., t]
        last = delta + gamma * lam * cont * last
        adv[..., t] = last
    return adv, adv + value


def clipped_surrogate(ratio: torch.Tensor, advantage: torch.Tensor,
                      clip: float) -> torch.Tensor:
    """The PPO-clip loss per sample (to minimise): ``-min(ρA, clip(ρ, 1±ε)A)``."""
    import torch

    return -torch.minimum(ratio * advantage, torch.clamp(ratio, 1 - clip, 1 + clip) * advantage)


def _t_major(a: np.ndarray) -> np.ndarray:
    """[L, B, T] -> [L, T*B], the order of the rollout tensors."""
    return np.ascontiguousarray(a.transpose(0, 2, 1)).reshape(a.shape[0], -1)


def _normalise_returns(learner: Learner, reward: np.ndarray, alive: np.ndarray,
                       device: str) -> None:
    """Fix the per-network scale of value targets from the first batch's returns."""
    import torch

    totals = np.where(alive, reward, 0.0).sum(-1)
    mean = totals.mean(axis=1)
    scale = np.maximum(totals.std(axis=1), 1e-6 * (1.0 + np.abs(mean)))
    learner.return_mean = torch.from_numpy(mean).to(device)
    learner.return_scale = torch.from_numpy(scale).to(device)


def _clip_per_network(params: list[torch.Tensor], max_norm: float) -> None:
    import torch

    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return
    norm = torch.sqrt(torch.stack([g.pow(2).reshape(g.shape[0], -1).sum(1)
                                   for g in grads]).sum(0))
    factor = torch.clamp(max_norm / (norm + 1e-12), max=1.0)
    for g in grads:
        g.mul_(factor.reshape(-1, *([1] * (g.dim() - 1))))


@dataclass(frozen=True, eq=False)
class Partitions:
    """Per-network constants, as tensors, to read the network's affine piece at a state."""

    scale: torch.Tensor  # [L, m]
    offset: torch.Tensor  # [L, m]
    center: torch.Tensor  # [L, n]
    half: torch.Tensor  # [L, n]
    lower: torch.Tensor  # [L, m, n+1]  the box P
    upper: torch.Tensor

    @classmethod
    def of(cls, cells: Cells, device: str = "cpu") -> Partitions:
        import torch

        arrays = (cells.scale, cells.offset, cells.center, cells.half, cells.p_lower,
                  cells.p_upper)
        return cls(*(torch.as_tensor(a, dtype=torch.float64, device=device) for a in arrays))


def _forward_pieces(layers: Layers, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The output [L, N, m] and its Jacobian in z [L, N, m, n] (the slope of the affine
    piece each sample lies on), in training units."""
    import torch

    h, grad = z, None
    for i, (w, b) in enumerate(layers):
        pre = torch.baddbmm(b.unsqueeze(1), h, w.transpose(1, 2))
        grad = w.unsqueeze(1).expand(-1, z.shape[1], -1, -1) if grad is None else \
            torch.einsum("lij,lnjk->lnik", w, grad)
        if i < len(layers) - 1:
            on = (pre > 0).to(pre.dtype)
            h, grad = pre * on, grad * on.unsqueeze(-1)
        else:
            h = pre
    assert grad is not None
    return h, grad


def partition_excess(mean: torch.Tensor, slope: torch.Tensor, z: torch.Tensor,
                     parts: Partitions) -> torch.Tensor:
    """[L, N]: how far the piece ``K = [K' | b']`` at each sample lies outside P, summed
    over entries in units of P's side lengths (0 inside P)."""
    import torch

    k_prime = parts.scale[:, None, :, None] * slope / parts.half[:, None, None, :]
    x = parts.center[:, None, :] + parts.half[:, None, :] * z
    u = parts.offset[:, None, :] + parts.scale[:, None, :] * mean
    bias = u - torch.einsum("lnmd,lnd->lnm", k_prime, x)
    k = torch.cat([k_prime, bias.unsqueeze(-1)], dim=-1)
    lo, hi = parts.lower.unsqueeze(1), parts.upper.unsqueeze(1)
    return (torch.relu(lo - k) + torch.relu(k - hi)).div(hi - lo).sum((-1, -2))


@dataclass(frozen=True, eq=False)
class _Samples:
    """What the gradient steps of one update see, [L, K] per network; ``hinge`` holds the
    inputs and weights of the partition hinge loss where it is not on every sample."""

    inputs: torch.Tensor
    value_inputs: torch.Tensor
    actions: torch.Tensor
    log_prob: torch.Tensor
    advantage: torch.Tensor
    target: torch.Tensor
    mask: torch.Tensor
    hinge: tuple[torch.Tensor, torch.Tensor] | None = None


def _gather(keep: np.ndarray, *tensors: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
    """Per network, the samples where ``keep`` [L, N] holds, in order, padded with the
    first sample up to the largest count (weight 0): the tensors [L, K, ...] and the
    weights [L, K]."""
    import torch

    count = keep.sum(axis=1)
    width = max(int(count.max()), 1)
    order = np.argsort(~keep, axis=1, kind="stable")[:, :width]
    real = np.arange(width)[None, :] < count[:, None]
    idx = torch.from_numpy(np.where(real, order, 0))
    out = [torch.take_along_dim(t, idx.reshape(*idx.shape, *([1] * (t.dim() - 2))), dim=1)
           for t in tensors]
    return out, torch.from_numpy(real.astype(np.float64)).to(tensors[0].device)


def _rollout_samples(samples: _Samples, roll: Rollout) -> _Samples:
    """A rollout's live samples only (most steps of a capped rollout may be past its end),
    and its samples in q for the hinge loss."""
    assert roll.in_cell is not None
    alive = _t_major(roll.alive)
    (inputs, value_inputs, actions, log_prob, adv, target), mask = _gather(
        alive, samples.inputs, samples.value_inputs, samples.actions, samples.log_prob,
        samples.advantage, samples.target)
    (hinge,), weight = _gather(alive & (roll.in_cell.cpu().numpy() > 0), samples.inputs)
    return _Samples(inputs, value_inputs, actions, log_prob, adv, target, mask, (hinge, weight))


def _samples(learner: Learner, roll: Rollout, options: PPOOptions, device: str) -> _Samples:
    """The advantages (GAE, normalised per network) and value targets of a rollout."""
    import torch

    if learner.return_mean is None:
        _normalise_returns(learner, roll.reward, roll.alive, device)
    assert learner.return_mean is not None and learner.return_scale is not None
    mu, sc = learner.return_mean[:, None], learner.return_scale[:, None]
    with torch.no_grad():
        v_now = (mu + sc * _mlp(learner.value, roll.value_inputs)[..., 0]).cpu().numpy()
    lsize, bsize, steps = roll.reward.shape
    v_bt = v_now.reshape(lsize, steps, bsize).transpose(0, 2, 1)
    adv_np, ret_np = gae(roll.reward, v_bt, roll.alive, options.gamma, options.lam)
    mask = torch.from_numpy(_t_major(roll.alive).astype(np.float64)).to(device)
    adv = torch.from_numpy(_t_major(adv_np)).to(device)
    target = (torch.from_numpy(_t_major(ret_np)).to(device) - mu) / sc
    count = mask.sum(1)
    mean = (adv * mask).sum(1, keepdim=True) / count[:, None]
    std = torch.sqrt((((adv - mean) * mask) ** 2).sum(1, keepdim=True) / count[:, None])
    adv = (adv - mean) / (std + 1e-8)
    out = _Samples(roll.inputs, roll.value_inputs, roll.actions, roll.log_prob, adv, target,
                   mask)
    return out if roll.in_cell is None else _rollout_samples(out, roll)


def _loss(learner: Learner, s: _Samples, options: PPOOptions,
          parts: Partitions) -> torch.Tensor:
    """The summed per-network PPO loss (clipped surrogate, value, partition hinge)."""
    import torch

    count = s.mask.sum(1)
    sample_hinge: torch.Tensor | float = 0.0
    if s.hinge is None:  # every sample is in q
        mean_now, slope = _forward_pieces(learner.policy, s.inputs)
        sample_hinge = options.partition_coef * partition_excess(mean_now, slope, s.inputs,
                                                                 parts)
    else:
        mean_now = _mlp(learner.policy, s.inputs)
    logp = _log_prob(mean_now, learner.log_std, s.actions)
    policy_loss = clipped_surrogate(torch.exp(logp - s.log_prob), s.advantage, options.clip)
    value_loss = (_mlp(learner.value, s.value_inputs)[..., 0] - s.target) ** 2
    per_net = ((policy_loss + options.value_coef * value_loss + sample_hinge) * s.mask
               ).sum(1) / count
    if s.hinge is not None:  # the hinge on the samples in q only
        inside, weight = s.hinge
        excess = partition_excess(*_forward_pieces(learner.policy, inside), inside, parts)
        per_net = per_net + options.partition_coef * (excess * weight).sum(1) / count
    return (per_net - options.entropy_coef * learner.log_std.sum(1)).sum()


def update(learner: Learner, roll: Rollout, options: PPOOptions, parts: Partitions,
           device: str = "cpu") -> None:
    """One PPO update (``epochs`` full-batch gradient steps) of every network."""
    samples = _samples(learner, roll, options, device)
    params = learner.optimizer.params
    for _ in range(options.epochs):
        loss = _loss(learner, samples, options, parts)
        learner.optimizer.zero_grad()
        loss.backward()  # type: ignore[no-untyped-call]
        _clip_per_network(params, options.max_grad_norm)
        learner.optimizer.step()


def train(learner: Learner, cells: Cells, dyn: Dynamics, rngs: Sequence[np.random.Generator],
          episodes: int, options: PPOOptions, device: str = "cpu") -> None:
    """``episodes`` episodes per network, in updates of ``batch_episodes``."""
    n, m = cells.lower.shape[1], cells.p_lower.shape[1]
    parts = Partitions.of(cells, device)
    done = 0
    while done < episodes:
        size = min(options.batch_episodes, episodes - done)
        batch = Batch.draw(rngs, size, dyn.steps, n, m)
        update(learner, rollout(learner, cells, dyn, batch, device), options, parts, device)
        done += size
