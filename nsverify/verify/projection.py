"""The weight projection Π_P of Prop. 1-2: an LP on the output layer.

Variables (in this order): Ŵ [m, h], b̂ [m], s [m, h], v [m], t.  Minimise t subject to

* ``|Ŵ - W| <= s`` and ``|b̂ - b| <= v`` (entrywise),
* ``Σ_ij s_ij h_j(x) + Σ_i v_i <= t`` at every vertex x of every region ∩ q (Prop. 1:
  t then bounds ``max_x ||NN_new(x) - NN(x)||_1`` on q),
* ``K̂_i = [Ŵ A_i | Ŵ c_i + b̂] ∈ P`` for every region i (h = A_i x + c_i on region i).

The box P is shrunk by a small margin (relative to each side) wherever an entry of K̂
depends on the variables, so the float solution lies strictly inside P; entries that
are constants (``K'`` of a region where every last-layer neuron is off is exactly 0)
are checked directly.  The certifier tries the margins of ``MARGINS`` in turn (a larger
margin absorbs the solver's feasibility tolerance; the closed box, margin 0, comes last
and snaps numerically-zero weights to exact zeros) until the exact check passes.  This
module only proposes; it never certifies.

Solver: HiGHS through ``scipy.optimize.linprog`` -- measured at about 1-3 ms for the
Study-2 networks, far below cvxpy's per-problem canonicalisation cost (benchmarks/regions.py
prints both).  Outcomes map onto the closed enum :class:`LPStatus`; only ``OPTIMAL``
is ever used.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nsverify.nn.network import ReluNetwork
from nsverify.verify.regions import Region

__all__ = ["MARGINS", "LPStatus", "Projection", "project"]

MARGINS = (1e-6, 1e-4, 1e-2, 0.0)


class LPStatus(enum.Enum):
    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    UNBOUNDED = "unbounded"
    ITERATION_LIMIT = "iteration_limit"
    NUMERICAL = "numerical"
    SOLVER_ERROR = "solver_error"


_HIGHS_STATUS = {0: LPStatus.OPTIMAL, 1: LPStatus.ITERATION_LIMIT, 2: LPStatus.INFEASIBLE,
                 3: LPStatus.UNBOUNDED, 4: LPStatus.NUMERICAL}


@dataclass(frozen=True, eq=False)
class Projection:
    status: LPStatus
    weight: np.ndarray | None
    bias: np.ndarray | None
    objective: float | None
    margin: float
    reason: str | None = None


@dataclass(frozen=True)
class _Layout:
    m: int
    h: int

    @property
    def size(self) -> int:
        return 2 * self.m * self.h + 2 * self.m + 1

    def w(self, r: int, j: int) -> int:
        return r * self.h + j

    def b(self, r: int) -> int:
        return self.m * self.h + r

    def s(self, r: int, j: int) -> int:
        return self.m * self.h + self.m + r * self.h + j

    def v(self, r: int) -> int:
        return 2 * self.m * self.h + self.m + r

    @property
    def t(self) -> int:
        return self.size - 1


def _abs_rows(lay: _Layout, w: np.ndarray, b: np.ndarray) -> tuple[list[np.ndarray], list[float]]:
    rows, rhs = [], []
    for r in range(lay.m):
        for j in range(lay.h):
            for sign in (1.0, -1.0):
                row = np.zeros(lay.size)
                row[lay.w(r, j)], row[lay.s(r, j)] = sign, -1.0
                rows.append(row)
                rhs.append(sign * w[r, j])
        for sign in (1.0, -1.0):
            row = np.zeros(lay.size)
            row[lay.b(r)], row[lay.v(r)] = sign, -1.0
            rows.append(row)
            rhs.append(sign * b[r])
    return rows, rhs


def _vertex_rows(lay: _Layout, regions: Sequence[Region]) -> tuple[list[np.ndarray], list[float]]:
    hs = np.unique(np.vstack([r.hidden(r.vertices) for r in regions]).round(15), axis=0)
    rows = []
    for h in hs:
        row = np.zeros(lay.size)
        for r in range(lay.m):
            row[[lay.s(r, j) for j in range(lay.h)]] = h
            row[lay.v(r)] = 1.0
        row[lay.t] = -1.0
        rows.append(row)
    return rows, [0.0] * len(rows)


def _entry_coefficients(lay: _Layout, region: Region, r: int, d: int, n: int) -> np.ndarray:
    """Coefficients of K̂_i[r, d] in the LP variables."""
    row = np.zeros(lay.size)
    idx = [lay.w(r, j) for j in range(lay.h)]
    if d < n:
        row[idx] = region.hidden_A[:, d]
    else:
        row[idx] = region.hidden_c
        row[lay.b(r)] = 1.0
    return row


def _box_rows(lay: _Layout, regions: Sequence[Region], lo: np.ndarray, hi: np.ndarray,
              margin: float, pinned: Sequence[int]) -> tuple[list[np.ndarray], list[float],
                                                             str | None]:
    n = lo.shape[1] - 1
    pad = margin * (hi - lo)
    rows, rhs = [], []
    for region in regions:
        for r in range(lay.m):
            for d in range(n + 1):
                coef = _entry_coefficients(lay, region, r, d, n)
                coef[list(pinned)] = 0.0
                if not np.any(coef):
                    if not lo[r, d] <= 0.0 <= hi[r, d]:
                        return [], [], (f"region {region.pattern} has K[{r}][{d}] = 0 whatever "
                                        f"the output layer, outside [{lo[r, d]}, {hi[r, d]}]")
                    continue
                rows += [coef, -coef]
                rhs += [hi[r, d] - pad[r, d], -(lo[r, d] + pad[r, d])]
    return rows, rhs, None


def _solve(a_ub: np.ndarray, b_ub: np.ndarray, size: int,
           zero: Sequence[int] = ()) -> tuple[LPStatus, np.ndarray | None]:
    from scipy.optimize import linprog

    cost = np.zeros(size)
    cost[-1] = 1.0
    bounds: list[tuple[float | None, float | None]] = [(None, None)] * size
    for k in zero:
        bounds[k] = (0.0, 0.0)
    try:
        res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs",
                      options={"primal_feasibility_tolerance": 1e-10,
                               "dual_feasibility_tolerance": 1e-10})
    except (ValueError, RuntimeError):
        return LPStatus.SOLVER_ERROR, None
    status = _HIGHS_STATUS.get(res.status, LPStatus.SOLVER_ERROR)
    return status, (res.x if status is LPStatus.OPTIMAL else None)


def _infeasible_regions(net: ReluNetwork, regions: Sequence[Region], lo: np.ndarray,
                        hi: np.ndarray) -> str:
    alone = [r.pattern for r in regions
             if _attempt(net, [r], lo, hi, 0.0).status is LPStatus.INFEASIBLE]
    if alone:
        return f"infeasible: no output layer puts region(s) {alone} inside P"
    return f"infeasible: no output layer puts all {len(regions)} regions inside P together"


def _attempt(net: ReluNetwork, regions: Sequence[Region], lo: np.ndarray, hi: np.ndarray,
             margin: float, zero: Sequence[tuple[int, int]] = ()) -> Projection:
    w, b = net.weights[-1], net.biases[-1]
    lay = _Layout(w.shape[0], w.shape[1])
    fixed = [lay.w(r, j) for r, j in zero]
    box, box_rhs, constant_violation = _box_rows(lay, regions, lo, hi, margin, fixed)
    if constant_violation:
        return Projection(LPStatus.INFEASIBLE, None, None, None, margin, constant_violation)
    rows, rhs = _abs_rows(lay, w, b)
    vrows, vrhs = _vertex_rows(lay, regions)
    status, x = _solve(np.array(rows + vrows + box), np.array(rhs + vrhs + box_rhs), lay.size,
                       fixed)
    if x is None:
        return Projection(status, None, None, None, margin, f"LP status {status.value}")
    weight = x[: lay.m * lay.h].reshape(lay.m, lay.h)
    bias = x[lay.m * lay.h: lay.m * lay.h + lay.m]
    return Projection(status, weight, bias, float(x[lay.t]), margin)


def _snap(weight: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Exact zeros for entries the LP drove to (numerically) zero."""
    tiny = 1e-12 * max(1.0, float(np.abs(reference).max()))
    return np.where(np.abs(weight) <= tiny, 0.0, weight)


def project(net: ReluNetwork, regions: Sequence[Region], lo: np.ndarray,
            hi: np.ndarray, margin: float = MARGINS[0],
            zero: Sequence[tuple[int, int]] = ()) -> Projection:
    """Project the output layer of ``net`` so that every region's K lies in [lo, hi]
    shrunk by ``margin`` (relative to each side of the box; 0 = the closed box).

    ``zero`` lists output weights ``(r, j)`` forced to be exactly 0: where the feasible
    layers all put some K entry on a face of P (a lower-dimensional feasible set), a
    float solution generally misses the face by rounding, while zero weights hit it
    exactly when the face is at 0 (as it is for partitions that split K at 0).
    """
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    result = _attempt(net, regions, lo, hi, margin, zero)
    if result.status is LPStatus.INFEASIBLE and margin == 0.0:
        reason = result.reason if result.reason and "whatever" in result.reason else \
            _infeasible_regions(net, regions, lo, hi)
        return Projection(LPStatus.INFEASIBLE, None, None, None, 0.0, reason)
    if result.status is not LPStatus.OPTIMAL or result.weight is None:
        return result
    weight = _snap(result.weight, net.weights[-1]) if margin == 0.0 else result.weight
    return Projection(LPStatus.OPTIMAL, weight, result.bias, result.objective, margin)
