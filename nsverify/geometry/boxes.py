"""Axis-aligned boxes and the exact set relations labelling needs.

A :class:`Box` is closed: ``{x : lower <= x <= upper}``.  Cells of a grid are compared
with regions (unions of boxes) in two ways, both exact in floating point because they
only compare coordinates:

* :func:`inside_union` -- is a cell contained in a union of boxes?  The cell is cut by
  every box face that crosses it and each piece is tested, so a cell covered by two
  boxes together (but by neither alone) is recognised.
* :func:`interior_meets` -- does the open interior of a cell meet a closed box?

>>> cell = Box((0.0, 0.0), (1.0, 1.0))
>>> halves = [Box((0.0, 0.0), (0.5, 1.0)), Box((0.5, 0.0), (1.0, 1.0))]
>>> inside_union(cell, halves), inside_union(cell, halves[:1])
(True, False)
>>> interior_meets(cell, Box((1.0, 0.0), (2.0, 1.0)))
False
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import product

import numpy as np

__all__ = ["Box", "inside_union", "interior_meets"]


@dataclass(frozen=True)
class Box:
    """A closed axis-aligned box."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]

    @property
    def dim(self) -> int:
        return len(self.lower)

    def contains_box(self, other: Box) -> bool:
        return all(a <= c and d <= b for a, b, c, d in
                   zip(self.lower, self.upper, other.lower, other.upper, strict=True))

    def contains_points(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask of the rows of ``points`` [k, n] that lie in the box."""
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        return np.all((points >= lo) & (points <= hi), axis=-1)  # type: ignore[no-any-return]


def interior_meets(cell: Box, region: Box) -> bool:
    """Whether the open interior of ``cell`` intersects the closed ``region``."""
    return all(r_lo < c_hi and r_hi > c_lo for c_lo, c_hi, r_lo, r_hi in
               zip(cell.lower, cell.upper, region.lower, region.upper, strict=True))


def inside_union(cell: Box, regions: Sequence[Box]) -> bool:
    """Whether the closed ``cell`` is contained in the union of the closed ``regions``."""
    if any(r.contains_box(cell) for r in regions):
        return True
    touching = [r for r in regions if interior_meets(cell, r)]
    if not touching:
        return False
    cuts = []
    for d in range(cell.dim):
        inner = {v for r in touching for v in (r.lower[d], r.upper[d])
                 if cell.lower[d] < v < cell.upper[d]}
        cuts.append(sorted({cell.lower[d], cell.upper[d], *inner}))
    return all(_piece_covered(cell, cuts, index, touching)
               for index in product(*(range(len(c) - 1) for c in cuts)))


def _piece_covered(cell: Box, cuts: list[list[float]], index: tuple[int, ...],
                   regions: Sequence[Box]) -> bool:
    """A piece between consecutive cuts is covered iff one region contains it."""
    piece = Box(tuple(cuts[d][i] for d, i in enumerate(index)),
                tuple(cuts[d][i + 1] for d, i in enumerate(index)))
    return any(r.contains_box(piece) for r in regions)
