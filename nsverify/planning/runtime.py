"""The composed planner NN_[𝔑𝔑,Γ] at runtime (the loop of Alg. 5 without training).

From state x and DFA state s at step k: ``q = abs(x)``, ``P* = Γ̂_k(q, s)``,
``u = NN_(q,P*)(x)``; after the move, ``s ← δ(s, L̂(abs(x')))``.  The DFA is tracked with
the plan's sound cell labels -- exactly the labels the DP planned with.  Only a
:class:`~nsverify.planning.plan.VerifiedPlan` can be loaded, and only
:func:`nsverify.planning.plan.verify_plan` makes one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nsverify.errors import PlanError
from nsverify.geometry import StateGrid
from nsverify.nn import Library, ReluNetwork
from nsverify.planning.plan import Plan, VerifiedPlan

__all__ = ["ComposedPlanner"]


@dataclass
class ComposedPlanner:
    verified: VerifiedPlan
    library: Library
    grid: StateGrid
    _index: dict[tuple[int, int], int] = field(default_factory=dict)
    _nets: dict[int, ReluNetwork] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.verified, VerifiedPlan):
            raise PlanError("the runtime runs only verified plans: pass the result of "
                            "verify_plan, not a plan object")
        if self.library.sha256 != self.plan.library_sha256:
            raise PlanError("library hash check failed: the runtime library is not the "
                            "plan's library")
        self._index = self.library.index()

    @property
    def plan(self) -> Plan:
        return self.verified.plan

    def accepting(self, s: np.ndarray) -> np.ndarray:
        return np.isin(s, list(self.plan.accepting))

    def start(self, x: np.ndarray) -> np.ndarray:
        """Initial DFA states δ(s0, L̂(abs(x0)))."""
        return self.plan.start_states(self.grid.abs(x))

    def network(self, q: int, p: int) -> ReluNetwork:
        i = self._index.get((q, p))
        if i is None:
            raise PlanError(f"the plan selects NN_(q={q}, P={p}), which the library does not "
                            "contain (transfer training is not available in this version)")
        if i not in self._nets:
            self._nets[i] = self.library.network(i)
        return self._nets[i]

    def control(self, x: np.ndarray, s: np.ndarray, k: int) -> np.ndarray:
        """Inputs [E, m] for states x [E, n] in DFA states s (none accepting) at step k."""
        q = self.grid.abs(x)
        p = self.plan.policy[k, q, s]
        u = np.zeros((len(x), self.library.manifest["architecture"]["outputs"]))
        for qi, pi in set(zip(q.tolist(), p.tolist(), strict=True)):
            rows = (q == qi) & (p == pi)
            u[rows] = self.network(qi, pi)(x[rows])
        return u

    def advance(self, s: np.ndarray, x_next: np.ndarray) -> np.ndarray:
        """DFA states after moving to x_next (cells outside X keep s; the caller stops)."""
        q = self.grid.abs(x_next)
        inside = q >= 0
        out = s.copy()
        out[inside] = self.plan.delta[s[inside], self.plan.labels[q[inside]]]
        return out
