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
from nsverify.verify.exact import IntegerNetwork

__all__ = ["build_proof"]

# A constraint A x <= b as integers over one positive denominator: A = coeffs / den,
# b = bound / den.
Row = tuple[list[int], int, int]
Pre = tuple[list[int], int, int]  # a neuron's pre-activation (za · x + zc) / 2^scale


def _faces(lower: list[Fraction], upper: list[Fraction]) -> list[Row]:
    """Constraint ids ``0 .. 2n-1``: ``2d`` is ``-x_d <= -lower_d``, ``2d+1`` is
    ``x_d <= upper_d``."""
    n, rows = len(lower), []
    for cid in range(2 * n):
        d, sign = cid // 2, (-1 if cid % 2 == 0 else 1)
        face = (lower if cid % 2 == 0 else upper)[d]
        rows.append(([sign * face.denominator * int(i == d) for i in range(n)],
                     sign * face.numerator, face.denominator))
    return rows


def _row(cid: int, faces: list[Row], pre: list[Pre], bits: str) -> Row:
    """Constraint ``cid`` on the current path: a box face, or neuron k's decided sign
    (``"1"``: ``-a·x <= c``; ``"0"``: ``a·x <= -c``)."""
    if cid < len(faces):
        return faces[cid]
    k = cid - len(faces)
    za, zc, scale = pre[k]
    if bits[k] == "1":
        return [-v for v in za], zc, 1 << scale
    return list(za), -zc, 1 << scale


def _det(matrix: list[list[int]]) -> int:
    """The determinant of a square integer matrix (Bareiss, exact)."""
    a = [row[:] for row in matrix]
    n, sign, prev = len(a), 1, 1
    for k in range(n - 1):
        if a[k][k] == 0:
            swap = next((r for r in range(k + 1, n) if a[r][k] != 0), None)
            if swap is None:
                return 0
            a[k], a[swap] = a[swap], a[k]
            sign = -sign
        for i in range(k + 1, n):
            for j in range(k + 1, n):
                a[i][j] = (a[i][j] * a[k][k] - a[i][k] * a[k][j]) // prev
        prev = a[k][k]
    return sign * a[-1][-1] if n else 1


def _solve(rows: list[Row], target: list[int], scale: int) -> list[Fraction] | None:
    """λ with ``Σ_k λ_k A_k = target / 2^scale`` for the n constraints ``rows``
    (Cramer's rule in integers: with μ_k = λ_k / den_k, ``C μ = target / 2^scale`` for
    the integer columns C_k = coeffs_k); None if the constraints are dependent."""
    columns = [coeffs for coeffs, _, _ in rows]
    matrix = [list(r) for r in zip(*columns, strict=True)]
    det = _det(matrix)
    if det == 0:
        return None
    out = []
    for k, (_, _, den) in enumerate(rows):
        replaced = [[*row[:k], t, *row[k + 1:]] for row, t in zip(matrix, target, strict=True)]
        out.append(Fraction(_det(replaced) * den, det << scale))
    return out


def _farkas(sign: int, g: Pre, node: dict[str, Any], n: int, row: Any) -> list[
        list[Any]] | None:
    """Multipliers proving ``sign · g >= 0`` on the node, from the vertices where
    ``sign · g`` is smallest; None if none of their tight subsets gives λ >= 0."""
    za, zc, scale = g
    target = [-sign * v for v in za]
    if not any(target):
        return [] if sign * zc >= 0 else None
    values = sign * np.asarray(node["values"])
    for v in np.argsort(values)[:6]:
        tight = sorted(node["tight"][int(v)])
        for subset in combinations(tight, n):
            cons = [row(cid) for cid in subset]
            lam = _solve(cons, target, scale)
            if lam is None or any(x < 0 for x in lam):
                continue
            # sign c - Σ λ_k b_k >= 0, with λ_k b_k = λ_k bound_k / den_k
            slack = Fraction(sign * zc, 1 << scale) - sum(
                (x * Fraction(bound, den) for x, (_, bound, den) in zip(lam, cons,
                                                                         strict=True)),
                Fraction(0))
            if slack >= 0:
                return [[cid, f"{x.numerator}/{x.denominator}"]
                        for cid, x in zip(subset, lam, strict=True) if x]
    return None


def build_proof(net: ReluNetwork, tree: dict[str, Any], lower: np.ndarray,
                upper: np.ndarray) -> dict[str, Any] | None:
    """The JSON proof tree for a recorded enumeration, or None if a fix has no certificate."""
    n = net.inputs
    faces = _faces([Fraction(float(v)) for v in lower], [Fraction(float(v)) for v in upper])
    exact = IntegerNetwork(net)
    layer_of = [i for i, width in enumerate(net.hidden) for _ in range(width)]
    cache: dict[str, list[Pre]] = {}

    def pre_for(bits: str) -> list[Pre]:
        """Pre-activations of every neuron up to the end of neuron len(bits)'s layer;
        they depend only on the bits of the earlier layers."""
        layer = layer_of[len(bits)]
        key = bits[:exact.starts[layer]]
        if key not in cache:
            cache[key] = [(row, const, scale) for i in range(layer + 1)
                          for za, zc, scale in [exact.layer_map(i, key)]
                          for row, const in zip(za, zc, strict=True)]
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
                      lambda cid: _row(cid, faces, pre, bits))
        if lam is None:
            return None
        rest = walk(node["then"], bits + bit)
        return None if rest is None else {"fix": bit, "farkas": lam, "then": rest}

    return walk(tree, "")
