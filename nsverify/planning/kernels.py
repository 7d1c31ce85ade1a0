"""Compiled inner loop of the DP step (numba, ``nogil``): products and maximum fused.

For each cell q of a block and each live DFA state s, ``Q(q, P, s) = Σ_j t_j w[j, s]``
over the stored entries of row ``q·M + P`` in their stored order, starting from +0.0 --
the very sums, in the very order, of scipy's ``csr_matvec`` / ``csr_matvecs`` -- and
their maximum over the available partitions, with the lowest maximising partition
(``np.argmax``'s choice).  No ``fastmath``: nothing is contracted into fused
multiply-adds or reordered, so the values are bit for bit those of the two-pass numpy
step the DP used before (tested).  The product is never stored, so the step reads the
matrix once and writes only the [cells, live] results.

A cell whose partitions are all blocked gets ``-inf`` and partition ``-1``.  The
kernels release the GIL; the DP runs blocks of cells on its threads, each cell on one.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["cell_max"]


@njit(nogil=True, cache=True)
def _cell_max_one(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray,
                  w: np.ndarray, m: int, lo: int, hi: int, blocked: np.ndarray,
                  value: np.ndarray, best: np.ndarray) -> None:  # pragma: no cover (compiled)
    for q in range(lo, hi):
        top, arg = -np.inf, -1
        for p in range(m):
            row = q * m + p
            total = 0.0
            for jj in range(indptr[row], indptr[row + 1]):
                total += data[jj] * w[indices[jj]]
            if not blocked[q, p] and total > top:
                top, arg = total, p
        value[q, 0], best[q, 0] = top, arg


@njit(nogil=True, cache=True)
def _cell_max_many(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray,
                   w: np.ndarray, m: int, lo: int, hi: int, blocked: np.ndarray,
                   value: np.ndarray, best: np.ndarray) -> None:  # pragma: no cover (compiled)
    live = w.shape[1]
    total = np.zeros(live)
    for q in range(lo, hi):
        for s in range(live):
            value[q, s], best[q, s] = -np.inf, -1
        for p in range(m):
            row = q * m + p
            total[:] = 0.0
            for jj in range(indptr[row], indptr[row + 1]):
                t, j = data[jj], indices[jj]
                for s in range(live):
                    total[s] += t * w[j, s]
            if blocked[q, p]:
                continue
            for s in range(live):
                if total[s] > value[q, s]:
                    value[q, s], best[q, s] = total[s], p


def cell_max(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, w: np.ndarray,
             m: int, lo: int, hi: int, blocked: np.ndarray, value: np.ndarray,
             best: np.ndarray) -> None:
    """Fill ``value[lo:hi]`` and ``best[lo:hi]`` ([cells, live] float64 / int64) with
    ``max_P Q`` and the lowest maximising P of cells ``lo .. hi-1`` (M rows each) of the
    CSR matrix, for ``w`` [N, live] (C order); ``blocked`` is [cells, M] bool.

    >>> import scipy.sparse as sp
    >>> t = sp.csr_array(np.array([[0.5, 0.5], [1.0, 0.0], [0.0, 1.0], [0.5, 0.5]]))
    >>> value, best = np.empty((2, 1)), np.empty((2, 1), dtype=np.int64)
    >>> cell_max(t.indptr, t.indices, t.data, np.array([[0.0], [1.0]]), 2, 0, 2,
    ...          np.zeros((2, 2), dtype=bool), value, best)
    >>> value[:, 0].tolist(), best[:, 0].tolist()
    ([0.5, 1.0], [0, 0])
    """
    indptr, indices = _unsigned(indptr), _unsigned(indices)
    if w.shape[1] == 1:
        _cell_max_one(indptr, indices, data, np.ascontiguousarray(w[:, 0]), m, lo, hi,
                      blocked, value, best)
    else:
        _cell_max_many(indptr, indices, data, np.ascontiguousarray(w), m, lo, hi, blocked,
                       value, best)


def _unsigned(index: np.ndarray) -> np.ndarray:
    """The same (non-negative) CSR index array viewed as unsigned: numba then indexes
    without the negative-index wrap-around test (measured 2.3x faster)."""
    if index.dtype.kind == "u":
        return index
    return index.view(np.uint32 if index.dtype.itemsize == 4 else np.uint64)
