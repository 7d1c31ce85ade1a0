"""Exact affine maps of a ReLU network on an activation pattern, in integer arithmetic.

Every float64 is an integer times a power of two, so a layer is ``W = Wz / 2^s`` with
an integer matrix ``Wz``.  Composing layers multiplies integer matrices and adds
exponents; one :class:`fractions.Fraction` per entry is built only at the end.  This is
the same exact value as rational arithmetic on ``Fraction(float)`` weights, about 20x
faster.

>>> from nsverify.nn import ReluNetwork
>>> net = ReluNetwork.from_layers([([[0.5, -1.0]], [0.25]), ([[3.0]], [0.1])])
>>> [[str(v) for v in row] for row in exact_K(net, "1")]
[['3/2', '-3', '30624477466119373/36028797018963968']]
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from nsverify.nn.network import ReluNetwork

__all__ = ["ExactK", "IntegerNetwork", "Matrix", "dyadic", "exact_K", "exact_preactivations",
           "layer_maps"]

Matrix = list[list[Fraction]]
IntMap = tuple[list[list[int]], list[int], int]  # (za x + zc) / 2**scale, one row per neuron


def dyadic(values: np.ndarray) -> tuple[list[list[int]], int]:
    """Integers ``Z`` and an exponent ``s`` with ``values == Z / 2**s`` exactly."""
    rows = np.atleast_2d(np.asarray(values, dtype=np.float64))
    ratios = [[float(v).as_integer_ratio() for v in row] for row in rows]
    s = max((den.bit_length() - 1 for row in ratios for _, den in row), default=0)
    return [[num << (s - (den.bit_length() - 1)) for num, den in row] for row in ratios], s


def _matmul(w: list[list[int]], a: list[list[int]]) -> list[list[int]]:
    cols = list(zip(*a, strict=True)) if a else []
    return [[sum(x * y for x, y in zip(row, col, strict=True)) for col in cols] for row in w]


def _apply(layer: tuple[list[list[int]], int, list[int], int], a: list[list[int]],
           c: list[int], scale: int) -> IntMap:
    """A layer ``W = wz / 2^s``, ``b = bz / 2^t`` applied to the map ``(a x + c) / 2^scale``."""
    wz, s, bz, t = layer
    new = max(scale + s, t)
    za = [[v << (new - scale - s) for v in row] for row in _matmul(wz, a)]
    zc = [(sum(x * y for x, y in zip(row, c, strict=True)) << (new - scale - s))
          + (bv << (new - t)) for row, bv in zip(wz, bz, strict=True)]
    return za, zc, new


def layer_maps(net: ReluNetwork,
               pattern: str) -> Iterator[tuple[list[list[int]], list[int], int]]:
    """For each layer, its pre-activation map ``(za x + zc) / 2**scale`` in integers, with
    the ReLUs of earlier layers set by ``pattern``."""
    n = net.inputs
    a = [[int(i == j) for j in range(n)] for i in range(n)]
    c = [0] * n
    scale, bit = 0, 0
    for w, b in zip(net.weights, net.biases, strict=True):
        wz, s = dyadic(w)
        (bz,), t = dyadic(b[None, :])
        za, zc, new = _apply((wz, s, bz, t), a, c, scale)
        yield za, zc, new
        if bit + len(wz) <= len(pattern):
            on = [pattern[bit + r] == "1" for r in range(len(wz))]
            a = [row if on[r] else [0] * n for r, row in enumerate(za)]
            c = [v if on[r] else 0 for r, v in enumerate(zc)]
        bit += len(wz)
        scale = new


def _text(z: int, scale: int) -> str:
    """``z / 2**scale`` as a reduced "p/q" (what ``Fraction`` prints, without building one)."""
    if z == 0:
        return "0/1"
    shift = min((z & -z).bit_length() - 1, scale)
    return f"{z >> shift}/{1 << (scale - shift)}"


@dataclass(frozen=True)
class ExactK:
    """``[K' | b']`` of one region exactly: ``rows / 2**scale`` (integers, unreduced)."""

    rows: list[list[int]]
    scale: int

    def fractions(self) -> Matrix:
        den = 1 << self.scale
        return [[Fraction(v, den) for v in row] for row in self.rows]

    def texts(self) -> list[list[str]]:
        """Every entry as a reduced "p/q" string (as ``Fraction`` spells it)."""
        return [[_text(v, self.scale) for v in row] for row in self.rows]

    def floats(self) -> list[list[float]]:
        """Every entry rounded to the nearest float (int / int is correctly rounded)."""
        den = 1 << self.scale
        return [[v / den for v in row] for row in self.rows]


class IntegerNetwork:
    """A network's layers as integers over powers of two, converted once, and the maps of
    its layers per prefix of decided bits, each computed once (the regions of one entry
    share them).  The values are those of :func:`layer_maps`."""

    def __init__(self, net: ReluNetwork) -> None:
        self.n = net.inputs
        self.widths = net.hidden
        self.hidden = sum(self.widths)
        self.starts = [sum(self.widths[:i]) for i in range(len(self.widths) + 1)]
        self.layers = []
        for w, b in zip(net.weights, net.biases, strict=True):
            wz, s = dyadic(w)
            (bz,), t = dyadic(b[None, :])
            self.layers.append((wz, s, bz, t))
        self._maps: dict[str, IntMap] = {}

    def layer_map(self, index: int, bits: str) -> IntMap:
        """The pre-activation map of layer ``index`` when the neurons of the layers before
        it have the signs ``bits[:starts[index]]``."""
        key = bits[:self.starts[index]]
        found = self._maps.get(key)
        if found is None:
            if index == 0:
                a = [[int(i == j) for j in range(self.n)] for i in range(self.n)]
                found = _apply(self.layers[0], a, [0] * self.n, 0)
            else:
                za, zc, scale = self.layer_map(index - 1, key)
                on = [b == "1" for b in key[self.starts[index - 1]:]]
                found = _apply(self.layers[index],
                               [row if keep else [0] * self.n for row, keep in zip(za, on,
                                                                                  strict=True)],
                               [v if keep else 0 for v, keep in zip(zc, on, strict=True)], scale)
            self._maps[key] = found
        return found

    def output(self, pattern: str) -> ExactK:
        """``[K' | b']`` on the full ``pattern``."""
        if len(pattern) != self.hidden:
            raise ValueError(f"{pattern!r:.80} is not a pattern of {self.hidden} bits")
        za, zc, scale = self.layer_map(len(self.widths), pattern)
        return ExactK([[*row, cv] for row, cv in zip(za, zc, strict=True)], scale)


def exact_K(net: ReluNetwork, pattern: str) -> Matrix:
    """``[K' | b']`` of ``net`` on the region with ``pattern``, exactly."""
    return IntegerNetwork(net).output(pattern).fractions()


def exact_preactivations(net: ReluNetwork, pattern: str) -> list[tuple[list[Fraction],
                                                                        Fraction]]:
    """Every hidden neuron's pre-activation ``a·x + c`` on ``pattern`` (exact).

    A neuron's pre-activation depends only on the bits of earlier layers, so a pattern
    padded with arbitrary bits after some layer gives the right maps up to that layer.
    """
    out: list[tuple[list[Fraction], Fraction]] = []
    for za, zc, scale in list(layer_maps(net, pattern))[:-1]:
        den = 1 << scale
        out += [([Fraction(v, den) for v in row], Fraction(cv, den))
                for row, cv in zip(za, zc, strict=True)]
    return out
