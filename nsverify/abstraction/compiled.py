"""The kernel's axis expansion compiled with numba (``nogil``), bit for bit numpy's.

:func:`expand` returns what :func:`nsverify.abstraction.kernel._expand` computes in
numpy -- the same products ``mass_d[row, s] * mass[e]``, the kept children in row-major
order, and each parent's dropped mass summed in numpy's pairwise order -- in about half
the time and without the [E, W] temporaries.  No ``fastmath``: nothing is reordered or
contracted.  Imported only for large models (numba's start-up costs about 0.6 s).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["expand"]


def expand(row: np.ndarray, col: np.ndarray, mass: np.ndarray, cols_d: np.ndarray,
           mass_d: np.ndarray, cells_d: int, truncation: float) -> tuple[
        np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The kept children (parent row, column, mass) and each parent's dropped mass, in
    two passes: count and sum the dropped mass, then fill."""
    if mass.dtype != np.float64 or mass_d.dtype != np.float64:
        raise TypeError("the compiled expansion computes float64 masses only")
    counts = np.zeros(len(row), dtype=np.int64)
    dropped = np.empty(len(row))
    _count_children(row, mass, np.ascontiguousarray(mass_d), truncation, counts, dropped)
    starts = np.zeros(len(row) + 1, dtype=np.int64)
    np.cumsum(counts, out=starts[1:])
    total = int(starts[-1])
    parent_row = np.empty(total, dtype=row.dtype)  # numpy's result types, as in _expand
    new_col = np.empty(total, dtype=np.result_type(col, cols_d))
    new_mass = np.empty(total)
    _fill_children(row, col, mass, np.ascontiguousarray(cols_d),
                   np.ascontiguousarray(mass_d), cells_d, truncation, starts, parent_row,
                   new_col, new_mass)
    return parent_row, new_col, new_mass, dropped


@njit(nogil=True, cache=True, inline="always")
def _kept(child: float, truncation: float) -> bool:  # pragma: no cover (compiled)
    return child >= truncation and (truncation > 0 or child > 0)


@njit(nogil=True, cache=True, inline="always")
def _block_sum(a: np.ndarray, lo: int, n: int) -> float:  # pragma: no cover (compiled)
    """numpy's pairwise sum of ``a[lo:lo+n]`` for n <= 128: plain below 8 terms, else
    eight running sums, combined as a balanced tree, then the remainder."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - n % 8:
        r0, r1, r2, r3 = r0 + a[lo + i], r1 + a[lo + i + 1], r2 + a[lo + i + 2], r3 + a[lo + i + 3]
        r4, r5, r6, r7 = r4 + a[lo + i + 4], r5 + a[lo + i + 5], r6 + a[lo + i + 6], \
            r7 + a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return 0.0 + res  # numpy's reduction starts from +0.0: a sum of -0.0s is +0.0


@njit(nogil=True, cache=True)
def _pairwise(a: np.ndarray, lo: int, n: int) -> float:  # pragma: no cover (compiled)
    """numpy's pairwise sum of ``a[lo:lo+n]`` (``np.add.reduce`` on a contiguous row):
    above 128 terms, the sum of the two halves (the first a multiple of 8 long), here
    with an explicit stack (a negative length marks "add the last two sums")."""
    if n <= 128:
        return _block_sum(a, lo, n)
    segments = np.empty((256, 2), dtype=np.int64)
    sums = np.empty(128)
    segments[0, 0], segments[0, 1] = lo, n
    top, count = 1, 0
    while top:
        top -= 1
        start, length = segments[top, 0], segments[top, 1]
        if length < 0:
            count -= 1
            sums[count - 1] += sums[count]
        elif length <= 128:
            sums[count] = _block_sum(a, start, length)
            count += 1
        else:
            half = length // 2 - (length // 2) % 8
            segments[top, 0], segments[top, 1] = 0, -1
            segments[top + 1, 0], segments[top + 1, 1] = start + half, length - half
            segments[top + 2, 0], segments[top + 2, 1] = start, half
            top += 3
    return sums[0]


@njit(nogil=True, cache=True)
def _count_children(row: np.ndarray, mass: np.ndarray, mass_d: np.ndarray, truncation: float,
                    counts: np.ndarray, dropped: np.ndarray) -> None:  # pragma: no cover
    width = mass_d.shape[1]
    gone = np.empty(width)
    for e in range(len(row)):
        kept = 0
        for s in range(width):
            child = mass_d[row[e], s] * mass[e]
            if _kept(child, truncation):
                kept += 1
                gone[s] = 0.0
            else:
                gone[s] = child
        counts[e] = kept
        dropped[e] = _block_sum(gone, 0, width) if width <= 128 else _pairwise(gone, 0, width)


@njit(nogil=True, cache=True)
def _fill_children(row: np.ndarray, col: np.ndarray, mass: np.ndarray, cols_d: np.ndarray,
                   mass_d: np.ndarray, cells_d: int, truncation: float, starts: np.ndarray,
                   parent_row: np.ndarray, new_col: np.ndarray,
                   new_mass: np.ndarray) -> None:  # pragma: no cover (compiled)
    width = mass_d.shape[1]
    for e in range(len(row)):
        at = starts[e]
        for s in range(width):
            child = mass_d[row[e], s] * mass[e]
            if _kept(child, truncation):
                parent_row[at] = row[e]
                new_col[at] = col[e] * cells_d + cols_d[row[e], s]
                new_mass[at] = child
                at += 1
