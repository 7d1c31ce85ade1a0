"""Labelling soundness of a spec's grid (DESIGN §3), re-derived independently.

A proposition that occurs with both polarities in the negation normal form of the
formula must be *aligned*: every cell lies inside its region or is interior-disjoint
from it, otherwise no sound label exists for the straddling cell.  Polarities are read
by a small recursive-descent reader of the formula grammar written for the checker;
it tracks only signs, since temporal operators do not change polarity.
"""

from __future__ import annotations

import re
from fractions import Fraction
from itertools import product

from nsverify.checker.inputs import Grid

__all__ = ["aligned_problems", "polarities"]

_TOKEN = re.compile(r"\s*(<->|->|\||&|!|\(|\)|\[[0-9]+,[0-9]+\]|[XFGUR](?![a-z0-9_])|"
                    r"true(?![a-z0-9_])|false(?![a-z0-9_])|[a-z_][a-z0-9_]*)")


class _Reader:
    def __init__(self, text: str) -> None:
        self.tokens, pos = [], 0
        while pos < len(text.rstrip()):
            match = _TOKEN.match(text, pos)
            if not match:
                raise ValueError(f"unexpected text at column {pos + 1} of {text!r}")
            self.tokens.append(match.group(1))
            pos = match.end()
        self.i = 0
        self.found: dict[str, set[bool]] = {}

    def peek(self) -> str | None:
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def take(self) -> str:
        token = self.peek()
        if token is None:
            raise ValueError("the formula ends too early")
        self.i += 1
        return token

    def iff(self, pol: frozenset[bool]) -> None:
        start = self.i
        self.imp(pol)
        if self.peek() == "<->":
            self.i = start
            both = frozenset({True, False})
            self.imp(both)
            while self.peek() == "<->":
                self.take()
                self.imp(both)

    def imp(self, pol: frozenset[bool]) -> None:
        start = self.i
        self.or_(pol)
        if self.peek() == "->":
            self.i = start
            self.or_(frozenset(not p for p in pol))
            self.take()
            self.imp(pol)

    def or_(self, pol: frozenset[bool]) -> None:
        self.and_(pol)
        while self.peek() in ("|", "&"):
            self.take()
            self.and_(pol)

    def and_(self, pol: frozenset[bool]) -> None:
        self.unary(pol)
        while self.peek() in ("U", "R"):
            self.take()
            if (self.peek() or "").startswith("["):
                self.take()
            self.unary(pol)

    def unary(self, pol: frozenset[bool]) -> None:
        token = self.take()
        if token == "!":
            self.unary(frozenset(not p for p in pol))
        elif token in ("X", "F", "G"):
            if (self.peek() or "").startswith("["):
                self.take()
            self.unary(pol)
        elif token == "(":
            self.iff(pol)
            if self.take() != ")":
                raise ValueError("unbalanced parentheses")
        elif token not in ("true", "false"):
            self.found.setdefault(token, set()).update(pol)


def polarities(formula: str) -> dict[str, set[bool]]:
    """Proposition -> the polarities (True = positive) it occurs with.

    >>> sorted((k, sorted(v)) for k, v in polarities("F goal & G[0,3] !obs").items())
    [('goal', [True]), ('obs', [False])]
    >>> polarities("(a -> b) <-> c")["a"] == {True, False}
    True
    """
    reader = _Reader(formula)
    reader.iff(frozenset({True}))
    if reader.peek() is not None:
        raise ValueError(f"unexpected {reader.peek()!r} in {formula!r}")
    return reader.found


Corner = list[Fraction]


def _inside_union(lo: Corner, hi: Corner, boxes: list[tuple[Corner, Corner]]) -> bool:
    cuts = []
    for d in range(len(lo)):
        inner = {v for b in boxes for v in (b[0][d], b[1][d]) if lo[d] < v < hi[d]}
        cuts.append(sorted({lo[d], hi[d], *inner}))
    for index in product(*(range(len(c) - 1) for c in cuts)):
        plo = [cuts[d][i] for d, i in enumerate(index)]
        phi = [cuts[d][i + 1] for d, i in enumerate(index)]
        if not any(all(b[0][d] <= plo[d] and phi[d] <= b[1][d] for d in range(len(lo)))
                   for b in boxes):
            return False
    return True


def _meets(lo: Corner, hi: Corner, box: tuple[Corner, Corner]) -> bool:
    return all(box[0][d] < hi[d] and box[1][d] > lo[d] for d in range(len(lo)))


def aligned_problems(grid: Grid, formula: str,
                     regions: dict[str, list[tuple[list[float], list[float]]]]) -> list[str]:
    """Problems that make the labelling unsound; empty means sound."""
    try:
        pol = polarities(formula)
    except ValueError as exc:
        return [f"cannot read the formula: {exc}"]
    problems = [f"proposition {p!r} is not defined" for p in pol if p not in regions]
    for name, signs in sorted(pol.items()):
        if signs != {True, False} or name not in regions:
            continue
        boxes = [([Fraction(v) for v in lo], [Fraction(v) for v in hi]) for lo, hi in regions[name]]
        for q in range(grid.size):
            flo, fhi = grid.box(q)
            lo, hi = [Fraction(v) for v in flo], [Fraction(v) for v in fhi]
            touching = [b for b in boxes if _meets(lo, hi, b)]
            if touching and not _inside_union(lo, hi, touching):
                problems.append(f"cell {q} straddles the boundary of {name!r}, which occurs "
                                "with both polarities")
                break
    return problems
