"""The explicit product MDP for Storm (a cross-check and a benchmark peer, not a planner).

``explicit_product`` materialises Σ̂ ⊗ A_φ in Storm's DRN format: state ``q·Z + s``
(plus one absorbing ``fail`` state that collects the lost mass), one action per
partition, label ``accept`` on the accepting product states (made absorbing, as in the
DP).  ``Pmax=? [F<=H "accept"]`` on it equals V̂_0.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nsverify.abstraction import FiniteMDP
from nsverify.logic import DFA
from nsverify.planning.product import label_successors

__all__ = ["explicit_product", "storm_values"]


def _rows(mdp: FiniteMDP, dfa: DFA, succ: np.ndarray, q: int, s: int,
          fail: int) -> list[dict[int, float]]:
    """The actions of product state (q, s): one distribution per partition."""
    z, m = dfa.n_states, mdp.n_partitions
    if s in dfa.accepting:
        return [{q * z + s: 1.0}]
    matrix = mdp.matrix
    actions = []
    for p in range(m):
        r = q * m + p
        start, end = matrix.indptr[r], matrix.indptr[r + 1]
        targets: dict[int, float] = {}
        for c, v in zip(matrix.indices[start:end].tolist(), matrix.data[start:end].tolist(),
                        strict=True):
            key = c * z + int(succ[s, c])
            targets[key] = targets.get(key, 0.0) + v
        lost = 1.0 - sum(targets.values())
        if lost > 0:
            targets[fail] = lost
        actions.append(targets)
    return actions


def explicit_product(mdp: FiniteMDP, dfa: DFA, labels: np.ndarray, path: str) -> Any:
    """Write the product as a DRN file (Storm's explicit format) and build it."""
    import stormpy

    n, z = mdp.n_cells, dfa.n_states
    succ = label_successors(dfa, labels)
    fail = n * z
    lines, choices = [], 0
    for q in range(n):
        for s in range(z):
            label = " accept" if s in dfa.accepting else ""
            lines.append(f"state {q * z + s}{label}")
            for a, targets in enumerate(_rows(mdp, dfa, succ, q, s, fail)):
                lines.append(f"\taction {a}")
                lines += [f"\t\t{t} : {v!r}" for t, v in sorted(targets.items())]
                choices += 1
    lines += [f"state {fail}", "\taction 0", f"\t\t{fail} : 1"]
    header = ["@type: MDP", "@parameters", "", "@reward_models", "", "@nr_states",
              str(fail + 1), "@nr_choices", str(choices + 1), "@model"]
    with open(path, "w") as handle:
        handle.write("\n".join(header + lines) + "\n")
    return stormpy.build_model_from_drn(path)


def storm_values(model: Any, n: int, z: int, horizon: int) -> np.ndarray:
    """Pmax=? [F<=H "accept"] for every product state, as an [N, Z] array."""
    import stormpy

    labels = model.labeling.get_labels()
    if "accept" not in labels:  # no accepting product state: DRN declares no such label
        return np.zeros((n, z))
    prop = stormpy.parse_properties(f'Pmax=? [F<={horizon} "accept"]')[0]
    result = stormpy.model_checking(model, prop, only_initial_states=False)
    values = np.array(result.get_value_vector(), dtype=np.float64)
    return values[: n * z].reshape(n, z)
