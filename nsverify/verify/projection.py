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

Solver: HiGHS as ``scipy.optimize.linprog(method="highs")`` runs it, called directly
(:mod:`nsverify.verify.highs`: the same model, options and result, without linprog's
~2 ms of Python around a ~0.4 ms solve of a Study-2 network's LP), far below cvxpy's
per-problem canonicalisation cost (benchmarks/regions.py prints both).  The rows are
built with numpy, in the order and with the values of the row-by-row construction.
Outcomes map onto the closed enum :class:`LPStatus`; only ``OPTIMAL`` is ever used.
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


def _abs_rows(lay: _Layout, w: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``±(Ŵ_rj - W_rj) <= s_rj`` and ``±(b̂_r - b_r) <= v_r``: per output row r, the
    pairs (+, -) of each weight j, then those of the bias."""
    m, h = lay.m, lay.h
    per = 2 * (h + 1)  # rows per output row
    rows = np.zeros((m * per, lay.size))
    rhs = np.empty(m * per)
    sign = np.tile([1.0, -1.0], h + 1)
    for r in range(m):
        base = r * per
        idx = np.arange(base, base + per)
        cols = np.repeat([lay.w(r, j) for j in range(h)] + [lay.b(r)], 2)
        slack = np.repeat([lay.s(r, j) for j in range(h)] + [lay.v(r)], 2)
        rows[idx, cols] = sign
        rows[idx, slack] = -1.0
        rhs[idx] = sign * np.repeat(np.append(w[r], b[r]), 2)
    return rows, rhs


_last_hidden: list[tuple[tuple[Region, ...], np.ndarray]] = []


def _hidden_vectors(regions: Sequence[Region]) -> np.ndarray:
    """The distinct hidden vectors h(x) at the regions' vertices (rounded to 1e-15).  The
    certifier projects one entry's regions at several margins, so the vectors of the
    last regions are kept (Region is frozen; the regions are held here, so ``is``
    cannot match a new object)."""
    key = tuple(regions)
    if _last_hidden and len(_last_hidden[0][0]) == len(key) and \
            all(a is b for a, b in zip(_last_hidden[0][0], key, strict=True)):
        return _last_hidden[0][1]
    hs = np.unique(np.vstack([r.hidden(r.vertices) for r in regions]).round(15), axis=0)
    _last_hidden[:] = [(key, hs)]
    return hs


def _vertex_rows(lay: _Layout, regions: Sequence[Region]) -> tuple[np.ndarray, np.ndarray]:
    """``Σ_rj s_rj h_j(x) + Σ_r v_r <= t`` at every distinct hidden vector h(x) of a vertex."""
    hs = _hidden_vectors(regions)
    rows = np.zeros((len(hs), lay.size))
    for r in range(lay.m):
        rows[:, lay.s(r, 0):lay.s(r, 0) + lay.h] = hs
        rows[:, lay.v(r)] = 1.0
    rows[:, lay.t] = -1.0
    return rows, np.zeros(len(hs))


def _entry_coefficients(lay: _Layout, regions: Sequence[Region], n: int) -> np.ndarray:
    """Coefficients [R, m, n+1, size] of every K̂_i[r, d] in the LP variables."""
    coef = np.zeros((len(regions), lay.m, n + 1, lay.size))
    a = np.stack([np.append(region.hidden_A, region.hidden_c[:, None], axis=1)
                  for region in regions])  # [R, h, n+1]
    for r in range(lay.m):
        coef[:, r, :, lay.w(r, 0):lay.w(r, 0) + lay.h] = a.transpose(0, 2, 1)
        coef[:, r, n, lay.b(r)] = 1.0
    return coef


def _box_rows(lay: _Layout, regions: Sequence[Region], lo: np.ndarray, hi: np.ndarray,
              margin: float, pinned: Sequence[int]) -> tuple[np.ndarray, np.ndarray,
                                                             str | None]:
    """``K̂_i[r, d] <= hi - pad`` and ``-K̂_i[r, d] <= -(lo + pad)`` for every region i and
    entry (r, d) that depends on the variables (in that order: regions, rows, entries),
    or the first entry that is a constant outside P."""
    n = lo.shape[1] - 1
    pad = margin * (hi - lo)
    coef = _entry_coefficients(lay, regions, n)
    coef[..., list(pinned)] = 0.0
    live = np.any(coef != 0.0, axis=3)  # [R, m, n+1]
    outside = ~live & ~((lo <= 0.0) & (hi >= 0.0))[None]
    if outside.any():
        i, r, d = (int(v) for v in np.argwhere(outside)[0])
        return (np.zeros((0, lay.size)), np.zeros(0),
                f"region {regions[i].pattern} has K[{r}][{d}] = 0 whatever the output layer, "
                f"outside [{lo[r, d]}, {hi[r, d]}]")
    picked = coef[live]  # [k, size], in (region, r, d) order
    upper = np.broadcast_to(hi - pad, live.shape)[live]
    lower = np.broadcast_to(-(lo + pad), live.shape)[live]
    rows = np.empty((2 * len(picked), lay.size))
    rows[0::2], rows[1::2] = picked, -picked
    rhs = np.empty(2 * len(picked))
    rhs[0::2], rhs[1::2] = upper, lower
    return rows, rhs, None


def _solve(a_ub: np.ndarray, b_ub: np.ndarray, size: int,
           zero: Sequence[int] = ()) -> tuple[LPStatus, np.ndarray | None]:
    """Minimise the last variable subject to ``a_ub x <= b_ub``, free variables except
    ``zero`` (fixed at 0): HiGHS, as ``scipy.optimize.linprog(method="highs")`` calls it
    (:mod:`nsverify.verify.highs`, the same model, options and result)."""
    from nsverify.verify.highs import linprog_highs

    cost = np.zeros(size)
    cost[-1] = 1.0
    lower, upper = np.full(size, -np.inf), np.full(size, np.inf)
    lower[list(zero)] = upper[list(zero)] = 0.0
    code, x = linprog_highs(cost, a_ub, b_ub, lower, upper, _TOLERANCES)
    status = _HIGHS_STATUS.get(code, LPStatus.SOLVER_ERROR)
    return status, (x if status is LPStatus.OPTIMAL else None)


_TOLERANCES = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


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
    status, x = _solve(np.concatenate([rows, vrows, box]), np.concatenate([rhs, vrhs, box_rhs]),
                       lay.size, fixed)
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
