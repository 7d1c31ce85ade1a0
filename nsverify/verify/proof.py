"""Split-tree completeness proofs (docs/formats.md, "proof"), built from the enumerator's decisions.

The tree mirrors the enumeration: a node is the polytope "q and the signs decided on
the path"; at depth j it either *fixes* neuron j -- with exact Farkas multipliers
proving ``σ·(a·x + c) >= 0`` on the node (σ = +1 for "1", -1 for "0") -- or *splits*
it into both signs.  At depth h every leaf names its pattern.  Constraint ids: ``2d``
is ``x_d >= lower_d``, ``2d+1`` is ``x_d <= upper_d``, and ``2n + k`` is neuron k's
decided sign on the path.  The checker verifies the tree in rational arithmetic with no
solver: leaves' closures then cover q.

Multipliers come from the vertex where ``σ·g`` is smallest: a subset of n constraints
tight there is solved exactly for ``λ``; if no subset gives ``λ >= 0`` (a degenerate
vertex), the entry gets no proof and the checker falls back to z3.
"""

from __future__ import annotations

from fractions import Fraction
from itertools import combinations
from typing import Any

import numpy as np

from nsverify.nn.network import ReluNetwork
from nsverify.verify.exact import exact_preactivations

__all__ = ["build_proof"]

Affine = tuple[list[Fraction], Fraction]


def _row(cid: int, n: int, lower: list[Fraction], upper: list[Fraction], pre: list[Affine],
         bits: str) -> tuple[list[Fraction], Fraction]:
    """Constraint ``A·x <= b`` for a constraint id on the current path."""
    if cid < 2 * n:
        d = cid // 2
        unit = [Fraction(int(i == d)) for i in range(n)]
        if cid % 2 == 0:
            return [-v for v in unit], -lower[d]
        return unit, upper[d]
    k = cid - 2 * n
    a, c = pre[k]
    if bits[k] == "1":
        return [-v for v in a], c
    return list(a), -c


def _solve(columns: list[list[Fraction]], rhs: list[Fraction]) -> list[Fraction] | None:
    """Solve M λ = rhs where M has the given columns (square), exactly; None if singular."""
    n = len(rhs)
    m = [[columns[j][i] for j in range(n)] + [rhs[i]] for i in range(n)]
    for col in range(n):
        pivot = next((r for r in range(col, n) if m[r][col] != 0), None)
        if pivot is None:
            return None
        m[col], m[pivot] = m[pivot], m[col]
        for r in range(n):
            if r != col and m[r][col] != 0:
                f = m[r][col] / m[col][col]
                m[r] = [x - f * y for x, y in zip(m[r], m[col], strict=True)]
    return [m[i][n] / m[i][i] for i in range(n)]


def _farkas(sign: int, g: Affine, node: dict[str, Any], n: int, rows: Any) -> list[
        list[Any]] | None:
    a, c = g
    target = [-sign * v for v in a]
    if not any(target):
        return [] if sign * c >= 0 else None
    values = sign * np.asarray(node["values"])
    for v in np.argsort(values)[:6]:
        tight = sorted(node["tight"][int(v)])
        for subset in combinations(tight, n):
            cons = [rows(cid) for cid in subset]
            lam = _solve([row for row, _ in cons], target)
            if lam is None or any(x < 0 for x in lam):
                continue
            if sign * c - sum((x * b for x, (_, b) in zip(lam, cons, strict=True)),
                              Fraction(0)) >= 0:
                return [[cid, f"{x.numerator}/{x.denominator}"]
                        for cid, x in zip(subset, lam, strict=True) if x]
    return None


def build_proof(net: ReluNetwork, tree: dict[str, Any], lower: np.ndarray,
                upper: np.ndarray) -> dict[str, Any] | None:
    """The JSON proof tree for a recorded enumeration, or None if a fix has no certificate."""
    n = net.inputs
    lo = [Fraction(float(v)) for v in lower]
    hi = [Fraction(float(v)) for v in upper]
    hidden = sum(net.hidden)
    cache: dict[str, list[Affine]] = {}

    def pre_for(bits: str) -> list[Affine]:
        key = bits.ljust(hidden, "0")
        if key not in cache:
            cache[key] = exact_preactivations(net, key)
        return cache[key]

    def walk(node: dict[str, Any], bits: str) -> dict[str, Any] | None:
        if "leaf" in node:
            return {"leaf": node["leaf"]}
        if "split" in node:
            one, zero = (walk(child, bits + b) for child, b in zip(node["split"], "10",
                                                                   strict=True))
            return None if one is None or zero is None else {"split": [one, zero]}
        pre = pre_for(bits)
        bit = node["fix"]
        lam = _farkas(1 if bit == "1" else -1, pre[len(bits)], node, n,
                      lambda cid: _row(cid, n, lo, hi, pre, bits))
        if lam is None:
            return None
        rest = walk(node["then"], bits + bit)
        return None if rest is None else {"fix": bit, "farkas": lam, "then": rest}

    return walk(tree, "")
