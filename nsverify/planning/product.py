"""The product Σ̂ ⊗ A_φ without materialising it.

Labels depend on the successor cell only, so the product transition
``t̂⊗(q', s' | q, s, P) = t̂(q' | q, P) · [s' = δ(s, L̂(q'))]`` is fully described by the
MDP and the table ``succ[s, q'] = δ(s, L̂(q'))`` built here.
"""

from __future__ import annotations

import numpy as np

from nsverify.logic import DFA, compile_dfa
from nsverify.spec import Task

__all__ = ["label_successors", "task_dfa"]


def task_dfa(task: Task) -> DFA:
    """The DFA of the task's formula over exactly the letters of its labelling (same order,
    so a cell's letter index is also the DFA's letter index)."""
    return compile_dfa(task.formula, list(task.labelling.letters))


def label_successors(dfa: DFA, labels: np.ndarray) -> np.ndarray:
    """``succ[s, q] = δ(s, letters[labels[q]])`` as an int array [Z, N].

    >>> dfa = compile_dfa("F a", [set(), {"a"}])
    >>> label_successors(dfa, np.array([0, 1, 0])).tolist()
    [[0, 1, 0], [1, 1, 1]]
    """
    delta = np.asarray(dfa.delta, dtype=np.int64)
    return delta[:, np.asarray(labels, dtype=np.int64)]
