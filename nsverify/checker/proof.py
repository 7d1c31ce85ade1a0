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

import math
from operator import neg
from typing import Any

from nsverify.checker.entries import Box, Rejected
from nsverify.checker.exact import RationalError, parse_ratio
from nsverify.checker.network import Affine, ExactNetwork, dot

__all__ = ["check_proof"]


Row = tuple[tuple[int, ...], int, int]  # A x <= b as (coeffs, bound, den): A = coeffs/den


def _faces(q: Box) -> list[Row]:
    """The box's constraints, ids ``0 .. 2n-1``: ``2d`` is ``x_d >= lower_d``, written
    ``-x_d <= -lower_d``, and ``2d+1`` is ``x_d <= upper_d``."""
    n, rows = len(q.lower), []
    for cid in range(2 * n):
        d, face = cid // 2, (q.lower if cid % 2 == 0 else q.upper)[cid // 2]
        sign = -1 if cid % 2 == 0 else 1
        unit = tuple(sign * face.denominator * int(i == d) for i in range(n))
        rows.append((unit, sign * face.numerator, face.denominator))
    return rows


def _row(cid: Any, bits: str, pre: list[Affine], faces: list[Row]) -> Row:
    """Constraint ``cid`` on the path ``bits``, exactly as the format defines it."""
    if isinstance(cid, bool) or not isinstance(cid, int) or cid < 0 or \
            cid >= len(faces) + len(bits):  # a JSON integer: true/false are not ids
        raise Rejected(f"proof: constraint id {cid!r} is not a box face or a neuron "
                       f"decided before neuron {len(bits)}")
    if cid < len(faces):
        return faces[cid]
    f = pre[cid - len(faces)]
    if bits[cid - len(faces)] == "1":  # f >= 0 is -f <= 0
        return tuple(map(neg, f.coeffs)), f.const, 1 << f.scale
    return f.coeffs, -f.const, 1 << f.scale


def _multipliers(farkas: Any, depth: int) -> list[tuple[Any, int, int]]:
    """The node's (constraint id, p, q) with λ = p/q >= 0."""
    out = []
    for item in farkas:
        if not isinstance(item, list) or len(item) != 2:
            raise Rejected("proof: a Farkas multiplier must be [id, \"p/q\"]")
        try:
            p, q = parse_ratio(item[1])
        except RationalError as exc:
            raise Rejected(f"proof: {exc}") from None
        if p < 0:
            raise Rejected(f"proof: negative Farkas multiplier {p}/{q} at neuron {depth}")
        out.append((item[0], p, q))
    return out


def _check_fix(net: ExactNetwork, faces: list[Row], node: dict[str, Any], bits: str) -> None:
    """``Σ λ_k A_k = -σ a`` and ``σ c - Σ λ_k b_k >= 0`` for neuron j's pre-activation
    ``(a·x + c) / 2^s``, all multiplied by one common denominator M (integers only)."""
    bit, farkas = node.get("fix"), node.get("farkas")
    if bit not in ("0", "1") or not isinstance(farkas, list):
        raise Rejected(f"proof: malformed fix node at depth {len(bits)}")
    pre = net.pre(bits)
    g, sign = pre[len(bits)], (1 if bit == "1" else -1)
    terms = [(_row(cid, bits, pre, faces), p, qd) for cid, p, qd in _multipliers(farkas,
                                                                             len(bits))]
    m = math.lcm(1 << g.scale, *(qd * row[2] for row, _, qd in terms))
    factors = [p * (m // (qd * den)) for (_, _, den), p, qd in terms]
    rows = [coeffs for (coeffs, _, _), _, _ in terms]
    total = [dot(factors, column) for column in zip(*rows, strict=True)] if rows else \
        [0] * len(g.coeffs)
    bound = dot(factors, [b for (_, b, _), _, _ in terms])
    unit = m >> g.scale
    if total != [-sign * a * unit for a in g.coeffs] or sign * g.const * unit - bound < 0:
        raise Rejected(f"proof: the Farkas certificate for neuron {len(bits)} = {bit} on the "
                       f"path {bits or '(root)'} does not prove its sign")


def check_proof(proof: Any, net: ExactNetwork, q: Box, claimed: set[str]) -> int:
    """Verify the tree; return the number of leaves, or raise Rejected with the reason."""
    leaves, faces = 0, _faces(q)
    stack: list[tuple[Any, str]] = [(proof, "")]
    while stack:
        node, bits = stack.pop()
        if not isinstance(node, dict):
            raise Rejected(f"proof: node at depth {len(bits)} is not an object")
        if len(bits) == net.hidden:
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
            _check_fix(net, faces, node, bits)
            stack.append((node.get("then"), bits + str(node["fix"])))
    return leaves
