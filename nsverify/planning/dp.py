"""The DP recursion of Alg. 3 (eq. abst_Q / abst_V) on the implicit product.

``V̂_H = 1_G``; for k = H-1, ..., 0 and every non-accepting DFA state s,
``Q_k(q, s, P) = Σ_q' t̂(q' | q, P) V̂_{k+1}(q', δ(s, L̂(q')))`` and
``V̂_k(q, s) = max_P Q_k``, ``Γ̂_k(q, s) = argmax_P`` (ties: lowest partition index);
accepting states have ``V̂ = 1`` and ``Γ̂ = -1``; states that cannot reach acceptance
have ``V̂ = 0`` and the lowest available partition.  Per step, one sparse x dense
product of the (N·M, N) matrix with ``W[q', s] = V̂_{k+1}(q', succ[s, q'])`` (one column
per live DFA state) serves every (q, P, s).
Lost mass (leaving X, truncation) is never stored, so it counts as failure.  Rows that
were not built (``available = False``) are never selected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nsverify.abstraction import FiniteMDP
from nsverify.logic import DFA
from nsverify.planning.product import label_successors

__all__ = ["DPResult", "dp_plan", "initial_values"]


@dataclass(frozen=True, eq=False)
class DPResult:
    policy: np.ndarray  # [H, N, Z] int32
    values: np.ndarray  # [N, Z] float64: V̂_0
    history: np.ndarray | None = None  # [H+1, N, Z] when requested


def dp_plan(mdp: FiniteMDP, dfa: DFA, labels: np.ndarray, horizon: int,
            keep_history: bool = False) -> DPResult:
    """Run the DP for ``horizon`` steps."""
    n, m, z = mdp.n_cells, mdp.n_partitions, dfa.n_states
    accepting = np.zeros(z, dtype=bool)
    accepting[list(dfa.accepting)] = True
    # DFA states that cannot reach acceptance have V̂ = 0 and every Q = 0 (so Γ̂ is the
    # lowest available partition); only the others enter the products.
    live = np.flatnonzero(~accepting & _coreachable(dfa))
    succ = label_successors(dfa, labels)[live]  # [live, N]
    cells = np.arange(n)
    value = np.where(accepting, 1.0, 0.0)[None, :].repeat(n, axis=0)
    blocked = ~mdp.available.reshape(n, m)
    first = np.argmax(~blocked, axis=1).astype(np.int32)  # lowest available partition
    policy = np.where(accepting[None, :], -1, first[:, None]).astype(np.int32)[None].repeat(
        horizon, axis=0)
    history = [value] if keep_history else []
    for k in range(horizon - 1, -1, -1):
        w = value[cells[None, :], succ].T  # [N, live]
        q = _products(mdp, w).reshape(n, m, len(live))
        if blocked.any():
            q[blocked] = -np.inf
        best = np.argmax(q, axis=1)  # first maximum = lowest partition index
        new = np.where(accepting, 1.0, 0.0)[None, :].repeat(n, axis=0)
        new[:, live] = np.maximum(np.take_along_axis(q, best[:, None, :], axis=1)[:, 0, :], 0.0)
        policy[k][:, live] = best
        value = new
        if keep_history:
            history.append(value)
    stacked = np.stack(history[::-1]) if keep_history else None
    return DPResult(policy, value, stacked)


def _coreachable(dfa: DFA) -> np.ndarray:
    """Boolean [Z]: states from which some word reaches an accepting state."""
    good = np.zeros(dfa.n_states, dtype=bool)
    good[list(dfa.accepting)] = True
    changed = True
    while changed:
        changed = False
        for s, row in enumerate(dfa.delta):
            if not good[s] and any(good[t] for t in row):
                good[s] = changed = True
    return good


def _products(mdp: FiniteMDP, w: np.ndarray) -> np.ndarray:
    """``T @ w`` as [N·M, live]; a single live state takes the 1-D matrix-vector path
    (measured 2x faster than scipy's multi-vector kernel with one column)."""
    if w.shape[1] == 1:
        return np.asarray(mdp.matrix @ np.ascontiguousarray(w[:, 0]))[:, None]
    return np.asarray(mdp.matrix @ w)


def initial_values(result: DPResult, dfa: DFA, labels: np.ndarray,
                   x0: np.ndarray) -> np.ndarray:
    """``V̂_0(q0, δ(s0, L̂(q0)))`` for each initial cell q0."""
    s = label_successors(dfa, labels)[dfa.initial, x0]
    return result.values[x0, s]  # type: ignore[no-any-return]
