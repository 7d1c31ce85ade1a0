"""The ``qp`` projection backend: the Euclidean projection of the output layer onto P.

Variables ``θ = [vec(Ŵ), b̂]`` (Ŵ row-major).  Minimise ``||θ - θ_0||²`` subject to
``K̂_i = [Ŵ A_i | Ŵ c_i + b̂] ∈ P`` for every region i (h = A_i x + c_i on region i), the
box shrunk by ``margin`` as in :mod:`nsverify.verify.projection`, and pinned weights
exactly 0.  Every entry of every ``K̂_i`` is one row of a matrix ``M`` acting on θ, so the
problem is ``min ||θ - θ_0||²  s.t.  lo <= M θ <= hi,  pin ∘ θ = 0``.

It is a cvxpy problem in *parameters* ``M, lo, hi, θ_0, pin`` -- DPP (parameter-affine
``M`` times the parameter-free θ, ``pin ∘ θ`` likewise, and ``θ - θ_0`` inside
``sum_squares``), so cvxpy canonicalises it once and later solves only substitute
numbers.  The shape is fixed per architecture (θ has ``m(h+1)`` entries) and per row
capacity: rows are padded (``0 <= 1``) up to a power of two, so one network
architecture compiles a handful of problems, each once per process.  Solver: Clarabel
(interior point).  Its statuses map onto :class:`LPStatus`; "inaccurate" outcomes are
``NUMERICAL`` and never used.  Infeasibility at margin 0 is decided by the LP backend
(which also names the regions at fault), since the constraints are the same.

Like the LP, this only proposes a layer; the certifier checks it exactly.  The reported
objective is Prop. 1's bound ``max_x Σ_ij |ΔW_ij| h_j(x) + Σ_i |Δb_i|`` over the region
vertices, the same quantity the LP minimises, so the two backends compare directly.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np

from nsverify.nn.network import ReluNetwork
from nsverify.verify.projection import MARGINS, LPStatus, Projection, project
from nsverify.verify.regions import Region

__all__ = ["constraint_rows", "project_qp"]

_STATUS = {"optimal": LPStatus.OPTIMAL, "infeasible": LPStatus.INFEASIBLE,
           "unbounded": LPStatus.UNBOUNDED, "user_limit": LPStatus.ITERATION_LIMIT,
           "optimal_inaccurate": LPStatus.NUMERICAL,
           "infeasible_inaccurate": LPStatus.NUMERICAL,
           "unbounded_inaccurate": LPStatus.NUMERICAL}
# Feasible projections converge in well under 30 interior-point iterations (measured on
# the Dubins library); a margin that makes the problem infeasible would otherwise run to
# Clarabel's default 200 before giving up, and the certifier moves on to the next margin.
_SETTINGS = {"tol_feas": 1e-10, "tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "max_iter": 30}


def constraint_rows(regions: Sequence[Region], m: int,
                    pinned: Sequence[tuple[int, int]] = ()) -> np.ndarray:
    """``M`` [R, m, n+1, m(h+1)]: the coefficients of every ``K̂_i[r, d]`` in θ.

    >>> from nsverify.nn import ReluNetwork
    >>> from nsverify.verify.regions import enumerate_regions
    >>> net = ReluNetwork.from_layers([([[1.0]], [0.0]), ([[2.0]], [0.5])])
    >>> regions = enumerate_regions(net, np.array([0.5]), np.array([1.0]))
    >>> constraint_rows(regions, 1)[0].tolist()  # K' = Ŵ, b' = b̂ on the one region
    [[[1.0, 0.0], [0.0, 1.0]]]
    """
    g = np.stack([np.hstack([r.hidden_A, r.hidden_c[:, None]]) for r in regions])
    count, h, cols = g.shape
    rows = np.zeros((count, m, cols, m * (h + 1)))
    for r in range(m):
        rows[:, r, :, r * h:(r + 1) * h] = g.transpose(0, 2, 1)
        rows[:, r, cols - 1, m * h + r] = 1.0
    for r, j in pinned:
        rows[..., r * h + j] = 0.0
    return rows


@lru_cache(maxsize=32)
def _compiled(size: int, capacity: int) -> tuple[Any, dict[str, Any], Any]:
    """The parameterised problem for θ of ``size`` entries and ``capacity`` rows."""
    import cvxpy as cp

    theta = cp.Variable(size)
    params = {"M": cp.Parameter((capacity, size)), "lo": cp.Parameter(capacity),
              "hi": cp.Parameter(capacity), "theta0": cp.Parameter(size),
              "pin": cp.Parameter(size, nonneg=True)}
    rows = params["M"] @ theta
    problem = cp.Problem(cp.Minimize(cp.sum_squares(theta - params["theta0"])),  # type: ignore[attr-defined]
                         [rows <= params["hi"], rows >= params["lo"],
                          cp.multiply(params["pin"], theta) == 0])  # type: ignore[attr-defined]
    assert problem.is_dpp()
    return problem, params, theta


def _bounds(rows: np.ndarray, regions: Sequence[Region], lo: np.ndarray, hi: np.ndarray,
            margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, str | None]:
    """Flat non-constant rows with their shrunk bounds, or why a constant row fails."""
    count, m, cols, size = rows.shape
    flat = rows.reshape(-1, size)
    low = np.broadcast_to(lo, (count, m, cols)).reshape(-1)
    high = np.broadcast_to(hi, (count, m, cols)).reshape(-1)
    constant = ~np.any(flat != 0.0, axis=1)
    bad = constant & ~((low <= 0.0) & (high >= 0.0))
    if np.any(bad):
        i, r, d = (int(v) for v in np.unravel_index(int(np.flatnonzero(bad)[0]),
                                                    (count, m, cols)))
        return flat, low, high, (f"region {regions[i].pattern} has K[{r}][{d}] = 0 whatever "
                                 f"the output layer, outside [{lo[r, d]}, {hi[r, d]}]")
    pad = np.broadcast_to(margin * (hi - lo), (count, m, cols)).reshape(-1)
    keep = ~constant
    return flat[keep], (low + pad)[keep], (high - pad)[keep], None


def _solve(flat: np.ndarray, low: np.ndarray, high: np.ndarray, theta0: np.ndarray,
           pin: np.ndarray) -> tuple[LPStatus, np.ndarray | None]:
    import cvxpy as cp

    capacity = max(64, 1 << max(len(flat) - 1, 0).bit_length())
    problem, params, theta = _compiled(len(theta0), capacity)
    pad = capacity - len(flat)
    params["M"].value = np.vstack([flat, np.zeros((pad, len(theta0)))])
    params["lo"].value = np.concatenate([low, -np.ones(pad)])
    params["hi"].value = np.concatenate([high, np.ones(pad)])
    params["theta0"].value = theta0
    params["pin"].value = pin
    try:
        with warnings.catch_warnings():  # "inaccurate" is mapped to NUMERICAL below
            warnings.simplefilter("ignore")
            problem.solve(solver=cp.CLARABEL, **_SETTINGS)
    except cp.error.SolverError:
        return LPStatus.SOLVER_ERROR, None
    status = _STATUS.get(str(problem.status), LPStatus.SOLVER_ERROR)
    if status is not LPStatus.OPTIMAL or theta.value is None:
        return status, None
    return status, np.asarray(theta.value, dtype=np.float64)


def _prop1_objective(regions: Sequence[Region], dw: np.ndarray, db: np.ndarray) -> float:
    hs = np.vstack([r.hidden(r.vertices) for r in regions])
    return float(np.max(hs @ np.abs(dw).sum(axis=0)) + np.abs(db).sum())


def project_qp(net: ReluNetwork, regions: Sequence[Region], lo: np.ndarray, hi: np.ndarray,
               margin: float = MARGINS[0], zero: Sequence[tuple[int, int]] = ()) -> Projection:
    """Drop-in for :func:`nsverify.verify.projection.project` with the Euclidean objective."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    w, b = net.weights[-1], net.biases[-1]
    m, h = w.shape
    flat, low, high, constant = _bounds(constraint_rows(regions, m, zero), regions, lo, hi,
                                        margin)
    if constant is not None:
        return Projection(LPStatus.INFEASIBLE, None, None, None, margin, constant)
    pin = np.zeros(m * (h + 1))
    for r, j in zero:
        pin[r * h + j] = 1.0
    status, theta = _solve(flat, low, high, np.concatenate([w.ravel(), b]), pin)
    if status is LPStatus.INFEASIBLE and margin == 0.0:
        return project(net, regions, lo, hi, 0.0, zero)
    if theta is None:
        return Projection(status, None, None, None, margin, f"QP status {status.value}")
    weight, bias = theta[: m * h].reshape(m, h), theta[m * h:]
    weight = np.where(pin[: m * h].reshape(m, h) > 0, 0.0, weight)
    if margin == 0.0:
        tiny = 1e-12 * max(1.0, float(np.abs(w).max()))
        weight = np.where(np.abs(weight) <= tiny, 0.0, weight)
    return Projection(LPStatus.OPTIMAL, weight, bias,
                      _prop1_objective(regions, weight - w, bias - b), margin)
