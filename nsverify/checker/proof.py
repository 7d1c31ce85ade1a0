"""Verifying a split-tree completeness proof in rational arithmetic (no solver).

A node at depth j stands for the polytope "q and the signs fixed on the path".  It is

* ``{"fix": b, "farkas": [[id, "p/q"], ...], "then": node}``: the multipliers λ >= 0
  satisfy ``Σ λ_k A_k = -σ a`` and ``σ c - Σ λ_k b_k >= 0`` for neuron j's
  pre-activation ``a·x + c`` (σ = +1 if b is "1", else -1), where ``A_k x <= b_k`` are
  the node's constraints -- so ``σ (a·x + c) >= 0`` on the whole node (Farkas);
* ``{"split": [node_1, node_0]}``: the two halves ``a·x + c >= 0`` and ``<= 0``;
* ``{"leaf": pattern}`` at depth h: the path's bits, which must be a claimed region.

Constraint ids: ``2d`` is ``x_d >= lower_d``, ``2d+1`` is ``x_d <= upper_d``, ``2n+k`` is
neuron k's sign on the path (k < j; a fixed sign was proved, a split sign is assumed).
The root is q and every step keeps the union of the children equal to the node, so the
leaves' closures -- each inside its pattern's closure -- cover q.
"""

from __future__ import annotations

from fractions import Fraction
from typing import Any

import numpy as np

from nsverify.checker.entries import Box, Rejected
from nsverify.checker.exact import RationalError, parse_rational
from nsverify.checker.network import Affine, pattern_map

__all__ = ["check_proof"]


class _Context:
    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]], q: Box, n: int) -> None:
        self.layers, self.q, self.n = layers, q, n
        self.hidden = sum(int(np.atleast_2d(w).shape[0]) for w, _ in layers[:-1])
        self.cache: dict[str, list[Affine]] = {}

    def pre(self, bits: str) -> list[Affine]:
        key = bits.ljust(self.hidden, "0")
        if key not in self.cache:
            self.cache[key] = pattern_map(self.layers, key, self.n).pre
        return self.cache[key]

    def row(self, cid: Any, bits: str, pre: list[Affine]) -> tuple[list[Fraction], Fraction]:
        n = self.n
        if not isinstance(cid, int) or cid < 0 or cid >= 2 * n + len(bits):
            raise Rejected(f"proof: constraint id {cid!r} is not a box face or a neuron "
                           f"decided before neuron {len(bits)}")
        if cid < 2 * n:
            d = cid // 2
            unit = [Fraction(int(i == d)) for i in range(n)]
            if cid % 2 == 0:
                return [-v for v in unit], -self.q.lower[d]
            return unit, self.q.upper[d]
        a, c = pre[cid - 2 * n]
        return ([-v for v in a], c) if bits[cid - 2 * n] == "1" else (list(a), -c)


def _check_fix(ctx: _Context, node: dict[str, Any], bits: str) -> None:
    bit, farkas = node.get("fix"), node.get("farkas")
    if bit not in ("0", "1") or not isinstance(farkas, list):
        raise Rejected(f"proof: malformed fix node at depth {len(bits)}")
    pre = ctx.pre(bits)
    a, c = pre[len(bits)]
    sign = 1 if bit == "1" else -1
    total = [Fraction(0)] * ctx.n
    bound = Fraction(0)
    for item in farkas:
        if not isinstance(item, list) or len(item) != 2:
            raise Rejected("proof: a Farkas multiplier must be [id, \"p/q\"]")
        try:
            lam = parse_rational(item[1])
        except RationalError as exc:
            raise Rejected(f"proof: {exc}") from None
        if lam < 0:
            raise Rejected(f"proof: negative Farkas multiplier {lam} at neuron {len(bits)}")
        row, b = ctx.row(item[0], bits, pre)
        total = [t + lam * r for t, r in zip(total, row, strict=True)]
        bound += lam * b
    if total != [-sign * v for v in a] or sign * c - bound < 0:
        raise Rejected(f"proof: the Farkas certificate for neuron {len(bits)} = {bit} on the "
                       f"path {bits or '(root)'} does not prove its sign")


def check_proof(proof: Any, layers: list[tuple[np.ndarray, np.ndarray]], q: Box, n: int,
                claimed: set[str]) -> int:
    """Verify the tree; return the number of leaves, or raise Rejected with the reason."""
    ctx = _Context(layers, q, n)
    leaves = 0
    stack: list[tuple[Any, str]] = [(proof, "")]
    while stack:
        node, bits = stack.pop()
        if not isinstance(node, dict):
            raise Rejected(f"proof: node at depth {len(bits)} is not an object")
        if len(bits) == ctx.hidden:
            if node.get("leaf") != bits or bits not in claimed:
                raise Rejected(f"proof: the leaf for pattern {bits} is missing or is not a "
                               "claimed region")
            leaves += 1
        elif "split" in node:
            kids = node["split"]
            if not isinstance(kids, list) or len(kids) != 2:
                raise Rejected(f"proof: a split at depth {len(bits)} needs two children")
            stack += [(kids[0], bits + "1"), (kids[1], bits + "0")]
        else:
            _check_fix(ctx, node, bits)
            stack.append((node.get("then"), bits + str(node["fix"])))
    return leaves
