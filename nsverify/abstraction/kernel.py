"""Cell masses of a diagonal Gaussian: the rows of t̂(· | q, P).

For a mean μ and per-axis σ, the mass of cell q' is the product over axes of
``Φ((u - μ)/σ) - Φ((l - μ)/σ)`` (computed on the tail that keeps precision).  On each
axis only a window of ``2h + 1`` cells around the mean is evaluated; on a periodic axis
the window wraps, which sums the wrapped copies of the density.

The outer product over axes is built one axis at a time, keeping only partial products
``>= truncation`` (later factors are <= 1, so nothing dropped could come back above the
threshold).  Every bit of mass that is not stored is accounted for, per row, as

* *outside*: ``1 - Π_d S_d``, with ``S_d`` the mass of axis d inside X (1 if periodic);
* *truncated*: mass of dropped partial products and of cells outside a window, each
  times the full in-X mass of the axes not yet expanded.

``lost = outside + truncated`` is computed independently of the stored entries, so
``stored + lost = 1`` is a real consistency check (tested to 1e-12).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr, ndtri

__all__ = ["KernelOptions", "RowBlock", "gaussian_rows", "interval_mass", "window_half_width"]


@dataclass(frozen=True)
class KernelOptions:
    """Numerical options of the abstraction (recorded in every artifact they shape)."""

    truncation: float = 1e-6
    rows_per_chunk: int = 16384

    def to_dict(self) -> dict[str, float | int]:
        return {"truncation": self.truncation, "rows_per_chunk": self.rows_per_chunk}


@dataclass(frozen=True, eq=False)
class RowBlock:
    """Entries of a block of rows: ``row`` (local index), ``col``, ``mass``; per-row loss."""

    row: np.ndarray
    col: np.ndarray
    mass: np.ndarray
    outside: np.ndarray
    truncated: np.ndarray


def interval_mass(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``Φ(b) - Φ(a)`` for ``a <= b``, evaluated on the side of 0 that avoids cancellation.

    >>> float(interval_mass(np.array(10.0), np.array(11.0))) > 0
    True
    """
    upper_tail = a > 0
    return np.where(upper_tail, ndtr(-a) - ndtr(-b), ndtr(b) - ndtr(a))  # type: ignore[no-any-return]


def _consecutive_masses(t: np.ndarray) -> np.ndarray:
    """Masses between consecutive standardised boundaries ``t`` [R, W+1] (increasing).

    One ``ndtr`` per boundary: ``c = Φ(-|t|)`` is the small tail, exact in both tails;
    a cell entirely above 0 is ``c_k - c_{k+1}``, entirely below ``c_{k+1} - c_k``, and
    one that straddles 0 is ``1 - c_k - c_{k+1}`` (no cancellation there).
    """
    c = ndtr(-np.abs(t))
    lo, hi = t[:, :-1], t[:, 1:]
    c_lo, c_hi = c[:, :-1], c[:, 1:]
    return np.where(lo >= 0, c_lo - c_hi, np.where(hi <= 0, c_hi - c_lo, 1.0 - c_lo - c_hi))


def window_half_width(sigma: float, width: float, truncation: float,
                      cells: int | None = None, periodic: bool = False) -> int:
    """Cells each side of the mean's cell so that the far tail is below ``truncation``,
    at most ``cells`` on a non-periodic axis and ``64 * cells`` (64 turns each way) on a
    periodic one, so a huge noise (even σ = 1e300) gives a window the grid bounds, not
    an overflow or a vast array.  Mass the capped window misses -- in-X cells beyond it
    when the mean lies far outside X, further wrapped copies -- is counted as lost
    (failure) like any truncated mass: conservative, it can only lower V̂."""
    radius = float(-ndtri(max(min(truncation, 0.25) / 2, 1e-300)))
    with np.errstate(over="ignore"):
        cover = radius * sigma / width
    limit = np.iinfo(np.int32).max if cells is None else cells * (64 if periodic else 1)
    if not np.isfinite(cover) or cover >= limit:
        return max(1, int(limit))
    return max(1, int(np.ceil(cover)))


def _axis(mu: np.ndarray, sigma: float, lower: float, upper: float, cells: int,
          periodic: bool, h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Window columns [R, W] (-1 outside X), masses [R, W] and in-X mass S [R] of one axis."""
    width = (upper - lower) / cells
    center = np.floor((mu - lower) / width).astype(np.int64)
    j = center[:, None] + np.arange(-h, h + 2)[None, :]
    with np.errstate(over="ignore"):  # a subnormal σ: ±inf, whose masses are exact 0/1
        mass = _consecutive_masses((lower + j * width - mu[:, None]) / sigma)
    j = j[:, :-1]
    if periodic:
        return np.mod(j, cells), mass, np.ones(len(mu))
    inside = (j >= 0) & (j < cells)
    with np.errstate(over="ignore"):
        in_x = interval_mass((lower - mu) / sigma, (upper - mu) / sigma)
    return np.where(inside, j, -1), np.where(inside, mass, 0.0), in_x


def _compact(cols: np.ndarray, mass: np.ndarray, in_x: np.ndarray, truncation: float) -> tuple[
        np.ndarray, np.ndarray, np.ndarray]:
    """Keep only window slots that can survive the threshold (a child never exceeds its
    slot's mass), packed left and padded to a common width with zero-mass slots.

    Returns the compact columns and masses and, per row, the in-X mass that no child can
    keep: slots below the threshold plus the in-X mass outside the window.
    """
    big = (mass >= truncation) & (mass > 0) & (cols >= 0)
    rank = np.cumsum(big, axis=1) - 1
    width = max(1, int(rank[:, -1].max(initial=-1)) + 1)
    rows, slots = np.nonzero(big)
    c = np.full((len(cols), width), -1, dtype=cols.dtype)
    m = np.zeros((len(cols), width))
    c[rows, rank[rows, slots]] = cols[rows, slots]
    m[rows, rank[rows, slots]] = mass[rows, slots]
    small = np.where(big, 0.0, mass).sum(axis=1)
    gap = np.maximum(in_x - mass.sum(axis=1), 0.0)
    return c, m, small + gap


def _compact_axis(mu: np.ndarray, sigma: float, lower: float, upper: float, cells: int,
                  periodic: bool, h: int, truncation: float) -> tuple[
        np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_axis` then :func:`_compact`, once per distinct mean (Dubins x/y means do
    not depend on the partition, so a chunk has few distinct values there).  Returns the
    compact columns and masses, the unreachable mass, and the in-X mass S."""
    values, inverse = np.unique(mu, return_inverse=True)
    if 2 * len(values) > len(mu):
        values, inverse = mu, np.arange(len(mu))
    cols, mass, in_x = _axis(values, sigma, lower, upper, cells, periodic, h)
    cols_c, mass_c, unreachable = _compact(cols, mass, in_x, truncation)
    return cols_c[inverse], mass_c[inverse], unreachable[inverse], in_x[inverse]


def gaussian_rows(means: np.ndarray, sigma: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                  cells: tuple[int, ...], periodic: tuple[bool, ...], halves: tuple[int, ...],
                  truncation: float, compiled: bool = False) -> RowBlock:
    """The stored entries and the lost mass of the rows with the given means [R, n]
    (``compiled``: the compiled expansion, the same arrays bit for bit)."""
    n_rows, n = means.shape
    axes = [_compact_axis(means[:, d], float(sigma[d]), float(lower[d]), float(upper[d]),
                          cells[d], periodic[d], halves[d], truncation) for d in range(n)]
    rest = np.ones((n + 1, n_rows))  # rest[d] = Π_{d' >= d} S_d'
    for d in range(n - 1, -1, -1):
        rest[d] = rest[d + 1] * axes[d][3]
    truncated = np.zeros(n_rows)
    row, col, mass = np.arange(n_rows), np.zeros(n_rows, dtype=np.int64), np.ones(n_rows)
    for d, (cols_c, mass_c, unreachable, _) in enumerate(axes):
        parents = np.bincount(row, weights=mass, minlength=n_rows)
        row_before = row
        row, col, mass, dropped = _expand(row, col, mass, cols_c, mass_c, cells[d], truncation,
                                          compiled)
        lost_here = np.bincount(row_before, weights=dropped, minlength=n_rows)
        truncated += (lost_here + parents * unreachable) * rest[d + 1]
    return RowBlock(row=row, col=col, mass=mass, outside=1.0 - rest[0], truncated=truncated)


def _expand(row: np.ndarray, col: np.ndarray, mass: np.ndarray, cols_d: np.ndarray,
            mass_d: np.ndarray, cells_d: int, truncation: float, compiled: bool = False
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Multiply the partial products by one more axis; return the kept entries and, per
    parent entry, the mass of its children dropped below the threshold.  ``compiled``
    runs :func:`nsverify.abstraction.compiled.expand`, the same arrays bit for bit
    (tested), in about half the time, after numba's start-up (about 0.6 s a process)."""
    if compiled:
        from nsverify.abstraction.compiled import expand

        return expand(row, col, mass, cols_d, mass_d, cells_d, truncation)
    children = mass_d[row]  # a fresh [E, W] gather, scaled in place
    children *= mass[:, None]
    keep = children >= truncation
    if truncation <= 0:
        keep &= children > 0
    dropped = np.where(keep, 0.0, children).sum(axis=1)
    flat = np.flatnonzero(keep)  # row-major: the order of np.nonzero(keep)
    width = keep.shape[1]
    parent = flat // width
    parent_row = row[parent]
    new_col = col[parent] * cells_d + cols_d.ravel()[parent_row * width + (flat - parent * width)]
    return parent_row, new_col, children.ravel()[flat], dropped
