"""Enumerating the linear regions of a ReLU network restricted to a box.

A region is an activation pattern whose set meets the box q in a full-dimensional set;
on it the network is the affine map ``K = [K' | b']``.  The enumerator keeps every
piece as its vertex list and, for each vertex, the set of constraints tight there
(box faces ``0..2n-1``; neuron ``k``'s hyperplane is ``2n + k``), stored as a bit mask.
Neurons are processed one at a time, for *all* pieces at once (numpy over the flat
vertex array of every piece; there is no per-piece Python work): on a piece, a neuron's
pre-activation is affine, so its values at the vertices decide it.

* all values ``>= -τ`` and some ``> τ``: the neuron is active on the piece ("1");
* no value ``> τ``: inactive ("0"; this includes a pre-activation that is ~0 on the piece);
* otherwise the piece is cut in two.  New vertices lie on the edges that cross the
  hyperplane; two vertices span an edge iff no third vertex is tight on every
  constraint tight at both (the double-description adjacency test), so no LP is needed.

``τ`` is 1e-13 of the function's scale on q: only pieces thinner than about 1e-13 of
the box could be missed, and regions of width 1e-9 are found.  The result is a claim
for the exact checker, which proves (or refutes) that the regions cover q.

The arithmetic is that of the one-piece-at-a-time enumerator it replaces (the same
values, tolerances, interpolation formula and vertex order), so the regions found are
the same (``tests/test_regions.py`` compares the two on random networks).

>>> from nsverify.nn import ReluNetwork
>>> net = ReluNetwork.from_layers([([[1.0, 0.0], [0.0, 1.0]], [0.0, 0.0]), ([[1.0, 1.0]], [0.0])])
>>> regions = enumerate_regions(net, np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
>>> sorted(r.pattern for r in regions)
['00', '01', '10', '11']
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from nsverify.nn.network import ReluNetwork

__all__ = ["DecisionTree", "Region", "enumerate_regions", "pattern_at"]

RELATIVE_TOLERANCE = 1e-13


class TightSets(Sequence[frozenset[int]]):
    """The tight constraint ids of each vertex, decoded on demand from bit masks [V, W]."""

    def __init__(self, bits: np.ndarray) -> None:
        self.bits = bits

    def __len__(self) -> int:
        return len(self.bits)

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        ids = []
        for w, word in enumerate(self.bits[i].tolist()):
            while word:
                low = word & -word  # the lowest set bit
                ids.append(64 * w + low.bit_length() - 1)
                word ^= low
        return frozenset(ids)


@dataclass(frozen=True, eq=False)
class Region:
    """One linear region of a network on a box."""

    pattern: str
    K: np.ndarray  # [m, n+1]
    hidden_A: np.ndarray  # [h_F, n]: last hidden layer h(x) = A x + c on the region
    hidden_c: np.ndarray  # [h_F]
    witness: np.ndarray  # [n], a point strictly inside the region and q
    vertices: np.ndarray  # [V, n], the vertices of region ∩ q
    tight_bits: np.ndarray  # [V, W] uint64: bit k of a row = constraint k is tight there

    @property
    def tight(self) -> TightSets:
        """The constraint ids tight at each vertex (frozensets)."""
        return TightSets(self.tight_bits)

    def hidden(self, x: np.ndarray) -> np.ndarray:
        return np.maximum(np.atleast_2d(x) @ self.hidden_A.T + self.hidden_c, 0.0)


@dataclass(frozen=True, eq=False)
class DecisionTree:
    """How the enumeration decided every neuron: ``{"fix": bit, "vertices", "tight",
    "values", "then": node}``, ``{"split": [node_if_1, node_if_0]}`` or ``{"leaf": pattern}``.
    The data of each fix (float vertices and their tight constraints, a :class:`TightSets`)
    is what an exact Farkas certificate is built from (:mod:`nsverify.verify.proof`)."""

    root: dict[str, Any]


@dataclass(frozen=True)
class _Pieces:
    """Every piece of the current neuron step, vertices grouped by piece.

    ``x`` [V, n] and ``t`` [V, W] are the vertices and tight masks; piece p owns rows
    ``start[p]:start[p+1]``; ``bits`` [P, h] are the decided neuron bits; ``origin`` [P]
    is the piece's ancestor at the start of the layer (whose input map it shares)."""

    x: np.ndarray
    t: np.ndarray
    start: np.ndarray
    bits: np.ndarray
    origin: np.ndarray


def _box(lower: np.ndarray, upper: np.ndarray, words: int) -> tuple[np.ndarray, np.ndarray]:
    n = len(lower)
    corners = np.array(np.meshgrid(*[[0, 1]] * n, indexing="ij")).reshape(n, -1).T
    verts = np.where(corners == 1, upper, lower).astype(np.float64)
    tight = np.zeros((len(corners), words), dtype=np.uint64)
    for d in range(n):
        _set_bit(tight, 2 * d + corners[:, d])
    return verts, tight


def _set_bit(masks: np.ndarray, cid: np.ndarray | int) -> None:
    """Set constraint ``cid`` (one per row, or one for all rows) in ``masks`` in place."""
    cid = np.broadcast_to(np.asarray(cid, dtype=np.int64), (len(masks),))
    rows = np.arange(len(masks))
    masks[rows, cid // 64] |= np.left_shift(np.uint64(1), (cid % 64).astype(np.uint64))


def _segments(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For groups of the given sizes: each item's group and its rank inside the group."""
    group = np.repeat(np.arange(len(counts)), counts)
    first = np.cumsum(counts) - counts
    return group, np.arange(int(counts.sum())) - first[group]


def _edges(x_t: np.ndarray, start: np.ndarray, pos: np.ndarray, neg: np.ndarray,
           n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (pos, neg) vertex pairs of every piece (all of them cut) that span an edge, in
    the order ``for i in pos: for j in neg`` of each piece; returns (i, j, piece)."""
    counts = np.diff(start)
    cp = np.add.reduceat(pos, start[:-1]).astype(np.int64)
    cn = np.add.reduceat(neg, start[:-1]).astype(np.int64)
    pos_v, neg_v = np.flatnonzero(pos), np.flatnonzero(neg)
    pair_piece, r = _segments(cp * cn)
    first_pos, first_neg = np.cumsum(cp) - cp, np.cumsum(cn) - cn
    ii = pos_v[first_pos[pair_piece] + r // cn[pair_piece]]
    jj = neg_v[first_neg[pair_piece] + r % cn[pair_piece]]
    common = x_t[ii] & x_t[jj]
    keep = np.bitwise_count(common).sum(axis=1, dtype=np.int64) >= n - 1
    ii, jj, pair_piece, common = ii[keep], jj[keep], pair_piece[keep], common[keep]
    # no third vertex k of the piece is tight on every constraint tight at both
    size = counts[pair_piece]
    pair, rank = _segments(size)
    k = start[pair_piece][pair] + rank
    covered = np.all((common[pair] & ~x_t[k]) == 0, axis=1) & (k != ii[pair]) & \
        (k != jj[pair])
    blocked = np.logical_or.reduceat(covered, np.cumsum(size) - size) if len(size) else \
        np.zeros(0, dtype=bool)
    return ii[~blocked], jj[~blocked], pair_piece[~blocked]


def _cut(p: _Pieces, vals: np.ndarray, pos: np.ndarray, neg: np.ndarray, split: np.ndarray,
         bit: int, n: int) -> _Pieces:
    """The pieces after neuron ``bit``: the uncut pieces (in order, unchanged), then the
    two children of each cut piece ("1": value >= 0, then "0": value <= 0).  A child
    lists the piece's vertices strictly on its side, then those on the hyperplane, then
    the new vertices on the crossing edges (the order of the one-piece enumerator)."""
    counts = np.diff(p.start)
    whole, sp = np.flatnonzero(~split), np.flatnonzero(split)
    in_split = np.repeat(split, counts)
    x, t, vals = p.x[in_split], p.t[in_split], vals[in_split]
    pos, neg = pos[in_split], neg[in_split]
    cs = counts[sp]
    start = np.r_[0, np.cumsum(cs)]
    ii, jj, owner = _edges(t, start, pos, neg, n)
    ratio = vals[ii] / (vals[ii] - vals[jj])
    new_x = x[ii] + ratio[:, None] * (x[jj] - x[ii])
    new_t = t[ii] & t[jj]
    _set_bit(new_t, 2 * n + bit)
    zero = ~pos & ~neg
    cp, cn, cz = (np.add.reduceat(m, start[:-1]).astype(np.int64) for m in (pos, neg, zero))
    ce = np.bincount(owner, minlength=len(sp))
    sizes = np.stack([cp + cz + ce, cn + cz + ce], axis=1).ravel()  # child 1, child 0, ...
    child = np.r_[0, np.cumsum(sizes)].reshape(-1)
    base = child[:-1].reshape(-1, 2)  # [S, 2]: first row of each child
    piece = np.repeat(np.arange(len(sp)), cs)
    out_x = np.empty((int(child[-1]), n))
    out_t = np.empty((int(child[-1]), t.shape[1]), dtype=np.uint64)

    def put(mask: np.ndarray, side: int, offset: np.ndarray | None, xs: np.ndarray,
            ts: np.ndarray) -> None:
        before = np.cumsum(mask) - mask
        owners = piece[mask]
        d = base[owners, side] + (before - before[start[:-1]][piece])[mask]
        if offset is not None:
            d += offset[owners]
        out_x[d], out_t[d] = xs, ts

    put(pos, 0, None, x[pos], t[pos])
    put(neg, 1, None, x[neg], t[neg])
    on_t = t[zero]
    _set_bit(on_t, 2 * n + bit)
    put(zero, 0, cp, x[zero], on_t)
    put(zero, 1, cn, x[zero], on_t)
    rank = np.arange(len(owner)) - (np.cumsum(ce) - ce)[owner]
    for side, before in ((0, cp), (1, cn)):
        d = base[owner, side] + before[owner] + cz[owner] + rank
        out_x[d], out_t[d] = new_x, new_t
    kids = np.repeat(sp, 2)
    bits = np.concatenate([p.bits[whole], p.bits[kids]])
    bits[len(whole):, bit] = np.tile(np.array([1, 0], dtype=np.uint8), len(sp))
    keep = ~in_split
    kept = np.cumsum(counts[whole])
    first = int(kept[-1]) if len(kept) else 0
    return _Pieces(np.concatenate([p.x[keep], out_x]), np.concatenate([p.t[keep], out_t]),
                   np.r_[0, kept, first + child[1:]], bits,
                   np.concatenate([p.origin[whole], p.origin[kids]]))


def _record(nodes: list[dict[str, Any]], p: _Pieces, vals: np.ndarray, split: np.ndarray,
            bit: int) -> list[dict[str, Any]]:
    """Write this neuron's decision into every piece's tree node (before the cut); the
    nodes of the pieces after the cut, in their order (see :func:`_cut`)."""
    whole: list[dict[str, Any]] = []
    kids: list[dict[str, Any]] = []
    starts = p.start.tolist()
    for k, (node, cut) in enumerate(zip(nodes, split.tolist(), strict=True)):
        if cut:
            pair: list[dict[str, Any]] = [{}, {}]
            node["split"] = pair
            kids += pair
            continue
        lo, hi = starts[k], starts[k + 1]
        then: dict[str, Any] = {}
        node.update(fix="1" if p.bits[k, bit] else "0", vertices=p.x[lo:hi],
                    tight=TightSets(p.t[lo:hi]), values=vals[lo:hi], then=then)
        whole.append(then)
    return whole + kids


def _neuron(p: _Pieces, row: np.ndarray, const: np.ndarray, scale: float, bit: int, n: int,
            nodes: list[dict[str, Any]] | None) -> tuple[_Pieces, list[dict[str, Any]] | None]:
    """Decide neuron ``bit`` (pre-activation ``row·x + const`` per piece) on every piece,
    cutting the pieces where it changes sign."""
    counts = np.diff(p.start)
    vals = np.einsum("vi,vi->v", p.x, np.repeat(row, counts, axis=0)) + \
        np.repeat(const, counts)
    tol = np.repeat(RELATIVE_TOLERANCE * (np.abs(row).sum(axis=1) * scale + np.abs(const)),
                    counts)
    pos, neg = vals > tol, vals < -tol
    any_pos = np.logical_or.reduceat(pos, p.start[:-1])
    split = any_pos & np.logical_or.reduceat(neg, p.start[:-1])
    p.bits[:, bit] = any_pos
    if nodes is not None:
        nodes = _record(nodes, p, vals, split, bit)
    if split.any():
        p = _cut(p, vals, pos, neg, split, bit, n)
    return p, nodes


def enumerate_regions(net: ReluNetwork, lower: np.ndarray, upper: np.ndarray,
                      tree: dict[str, Any] | None = None) -> list[Region]:
    """All linear regions of ``net`` on the box ``[lower, upper]``, sorted by pattern.

    With ``tree`` (an empty dict), the decisions are recorded into it (see
    :class:`DecisionTree`), for building a split-tree completeness proof.
    """
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    n, h = len(lower), sum(net.hidden)
    words = max(1, -(-(2 * n + h) // 64))
    verts, tight = _box(lower, upper, words)
    scale = float(np.abs(np.vstack([lower, upper])).max()) + 1.0
    p = _Pieces(verts, tight, np.array([0, len(verts)]), np.zeros((1, h), dtype=np.uint8),
                np.zeros(1, dtype=np.int64))
    nodes = None if tree is None else [tree]
    a, c = np.eye(n)[None], np.zeros((1, n))
    offset = 0
    for w, b in zip(net.weights[:-1], net.biases[:-1], strict=True):
        za, zc = w @ a, c @ w.T + b  # [P0, h_l, n], [P0, h_l]: this layer's pre-activations
        for j in range(len(w)):
            p, nodes = _neuron(p, za[p.origin, j], zc[p.origin, j], scale, offset + j, n,
                               nodes)
        mask = p.bits[:, offset:offset + len(w)].astype(np.float64)
        a, c = za[p.origin] * mask[:, :, None], zc[p.origin] * mask
        p = replace(p, origin=np.arange(len(p.bits)))
        offset += len(w)
    return _regions(net, p, a, c, nodes)


def _regions(net: ReluNetwork, p: _Pieces, a: np.ndarray, c: np.ndarray,
             nodes: list[dict[str, Any]] | None) -> list[Region]:
    if len(a) != len(p.bits):  # no hidden layer: one piece, the box
        a, c = np.broadcast_to(a, (len(p.bits), *a.shape[1:])), np.zeros((len(p.bits), a.shape[1]))
    w, b = net.weights[-1], net.biases[-1]
    k = np.concatenate([w @ a, (c @ w.T + b)[:, :, None]], axis=2)
    counts = np.diff(p.start)
    witness = np.add.reduceat(p.x, p.start[:-1], axis=0) / counts[:, None]
    h = p.bits.shape[1]
    patterns = [""] * len(p.bits) if h == 0 else \
        (p.bits + ord("0")).view(f"S{h}").ravel().astype(str).tolist()
    if nodes is not None:
        for node, pattern in zip(nodes, patterns, strict=True):
            node["leaf"] = pattern
    s = p.start.tolist()
    regions = [Region(pattern, k[i], a[i], c[i], witness[i], p.x[s[i]:s[i + 1]],
                      p.t[s[i]:s[i + 1]]) for i, pattern in enumerate(patterns)]
    return sorted(regions, key=lambda r: r.pattern)


def pattern_at(net: ReluNetwork, x: np.ndarray) -> list[str]:
    """The activation pattern ("1" = pre-activation > 0) at each row of ``x``."""
    h = np.atleast_2d(np.asarray(x, dtype=np.float64))
    bits = []
    for w, b in zip(net.weights[:-1], net.biases[:-1], strict=True):
        z = h @ w.T + b
        bits.append(z > 0)
        h = np.maximum(z, 0.0)
    if not bits:
        return [""] * len(h)
    allbits = np.hstack(bits)
    return ["".join("1" if v else "0" for v in row) for row in allbits]
