"""``scipy.optimize.linprog(method="highs")`` for the projection's small LPs, without
its per-call Python overhead.

The projection solves thousands of LPs of ~15 variables and ~200 rows; HiGHS needs
~0.4 ms for one, ``linprog`` ~2.5 ms around it (input cleaning, a sparse-matrix
object, seven option look-ups through HiGHS's option manager, the marginals).  This
module hands HiGHS the same model with the same options -- the copy of HiGHS that
SciPy bundles, so the solver is the same code -- and reads the result the way
``linprog`` does: the model status mapped to ``linprog``'s status codes, and an
optimal solution that violates a bound or a row by more than ``linprog``'s tolerance
reported as status 4.  The returned ``x`` is therefore bit for bit what ``linprog``
returns (``tests/test_projection.py`` compares the two on the projection's LPs).

SciPy's HiGHS binding is private; when it is missing or has changed shape, every call
goes through ``linprog`` itself.  The projection only *proposes* output layers; nothing
here is part of a proof.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import cache
from typing import Any

import numpy as np

__all__ = ["linprog_highs"]

_LINPROG_TOL = 1e-9  # linprog's default ``tol``; its result check uses sqrt(tol) * 10


@cache
def _binding() -> Any:
    """SciPy's HiGHS module, or None if it is not there as expected."""
    try:
        import scipy.optimize._highspy._core as core

        for name in ("HighsLp", "_Highs", "HighsOptions", "MatrixFormat", "HighsModelStatus",
                     "HighsDebugLevel", "HighsStatus", "simplex_constants", "kHighsInf"):
            getattr(core, name)
    except (ImportError, AttributeError):
        return None
    return core


def _status_code(core: Any, status: Any) -> int:
    """linprog's status for a HiGHS model status (scipy's ``_highs_to_scipy_status_message``)."""
    s = core.HighsModelStatus
    codes = {s.kOptimal: 0, s.kTimeLimit: 1, s.kIterationLimit: 1, s.kInfeasible: 2,
             s.kModelError: 2, s.kUnbounded: 3}
    return codes.get(status, 4)


def _via_linprog(cost: np.ndarray, a_ub: np.ndarray, b_ub: np.ndarray, lower: np.ndarray,
                 upper: np.ndarray, options: Mapping[str, float]) -> tuple[int, np.ndarray | None]:
    from scipy.optimize import linprog

    bounds = [(None if np.isneginf(lo) else float(lo), None if np.isposinf(hi) else float(hi))
              for lo, hi in zip(lower, upper, strict=True)]
    try:
        res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs",
                      options=dict(options))
    except (ValueError, RuntimeError):
        return -1, None
    return int(res.status), (res.x if res.status == 0 else None)


def linprog_highs(cost: np.ndarray, a_ub: np.ndarray, b_ub: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray, options: Mapping[str, float],
                  direct: bool = True) -> tuple[int, np.ndarray | None]:
    """Minimise ``cost · x`` subject to ``a_ub x <= b_ub`` (dense) and ``lower <= x <=
    upper`` (±inf for none): linprog's status code (-1 if it raised) and, for status 0,
    ``x``.  ``options`` are HiGHS double options (the two feasibility tolerances);
    ``direct=False`` calls ``linprog`` itself."""
    core = _binding() if direct else None
    a_ub = np.asarray(a_ub, dtype=np.float64)
    if core is None or a_ub.ndim != 2 or 0 in a_ub.shape:
        return _via_linprog(cost, a_ub, b_ub, lower, upper, options)
    if not (np.isfinite(cost).all() and np.isfinite(a_ub).all() and np.isfinite(b_ub).all()):
        return -1, None  # linprog refuses these with a ValueError
    rows, cols = a_ub.shape
    inf = core.kHighsInf
    # linprog's csc_array(A): per column, its nonzero entries in row order
    transposed = a_ub.T
    nonzero = transposed != 0
    col_of, row_of = np.nonzero(nonzero)
    start = np.zeros(cols + 1, dtype=np.int32)
    np.cumsum(np.bincount(col_of, minlength=cols), out=start[1:])
    rhs = np.asarray(b_ub, dtype=np.float64)
    lo, hi = (np.where(np.isinf(v), np.copysign(inf, v), v) for v in (lower, upper))
    lp = core.HighsLp()
    lp.num_col_ = cols
    lp.num_row_ = rows
    lp.a_matrix_.num_col_ = cols
    lp.a_matrix_.num_row_ = rows
    lp.a_matrix_.format_ = core.MatrixFormat.kColwise
    lp.col_cost_ = np.asarray(cost, dtype=np.float64)
    lp.col_lower_ = lo
    lp.col_upper_ = hi
    lp.row_lower_ = np.full(rows, -inf)
    lp.row_upper_ = rhs
    lp.a_matrix_.start_ = start
    lp.a_matrix_.index_ = row_of.astype(np.int32)
    lp.a_matrix_.value_ = transposed[nonzero]
    highs = core._Highs()
    settings = core.HighsOptions()
    settings.presolve = "on"
    settings.highs_debug_level = core.HighsDebugLevel.kHighsDebugLevelNone
    settings.log_to_console = False
    settings.output_flag = False
    settings.simplex_strategy = core.simplex_constants.SimplexStrategy.kSimplexStrategyDual
    for key, value in options.items():
        setattr(settings, key, float(value))
    if highs.passOptions(settings) == core.HighsStatus.kError:
        return _status_code(core, highs.getModelStatus()), None
    if highs.passModel(lp) == core.HighsStatus.kError:
        return 2, None  # linprog: kModelError
    if highs.run() == core.HighsStatus.kError:
        return _status_code(core, highs.getModelStatus()), None
    status = highs.getModelStatus()
    if status != core.HighsModelStatus.kOptimal:
        return _status_code(core, status), None
    solution = highs.getSolution()
    x = np.array(solution.col_value)
    slack = rhs - solution.row_value
    tol = np.sqrt(_LINPROG_TOL) * 10
    bad = np.isnan(x).any() or np.isnan(highs.getInfo().objective_function_value) or \
        np.isnan(slack).any() or not np.all((x >= lower - tol) & (x <= upper + tol)) or \
        bool((slack < -tol).any())
    return (4, None) if bad else (0, x)
