"""The network on one activation pattern, exactly, in integer arithmetic.

Every float64 is an integer times a power of two (``float.as_integer_ratio``), so a
layer is ``W = Wz / 2^s`` with an integer matrix ``Wz``.  An affine function of x is kept
as integers over one power of two, ``(coeffs · x + const) / 2^scale`` (:class:`Affine`);
composing layers multiplies integer matrices and adds exponents, and nothing rounds.
The values are exactly the rationals of the stored float weights.

:class:`ExactNetwork` converts a network's layers to integers once and caches the input
map of every layer per prefix of decided bits, so the regions and the proof nodes of
one entry share that work.

>>> import numpy as np
>>> net = ExactNetwork([(np.array([[0.5, -1.0]]), np.array([0.25])),
...                     (np.array([[3.0]]), np.array([0.5]))], n=2)
>>> net.pre("")[0]  # (2 x0 - 4 x1 + 1) / 4: the hidden neuron's pre-activation
Affine(coeffs=(2, -4), const=1, scale=2)
>>> net.output("1")  # 3 * (0.5 x0 - x1 + 0.25) + 0.5 = 1.5 x0 - 3 x1 + 1.25
[Affine(coeffs=(6, -12), const=5, scale=2)]
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

__all__ = ["Affine", "ExactNetwork", "Point", "dot"]


def dot(a: Sequence[int], b: Sequence[int]) -> int:
    """The exact dot product of two integer vectors of the same length."""
    if len(a) != len(b):
        raise ValueError(f"dot product of vectors of lengths {len(a)} and {len(b)}")
    return sum(map(operator.mul, a, b))


@dataclass(frozen=True)
class Affine:
    """``(coeffs · x + const) / 2**scale``, exactly."""

    coeffs: tuple[int, ...]
    const: int
    scale: int

    def coefficient(self, d: int) -> Fraction:
        """Entry d of ``[coeffs | const] / 2**scale`` as a Fraction (d = n: the constant)."""
        top = self.const if d == len(self.coeffs) else self.coeffs[d]
        return Fraction(top, 1 << self.scale)

    def sign_at(self, x: Point) -> int:
        """-1, 0 or +1: the sign of the function at the point x (exact)."""
        total = dot(self.coeffs, x.nums) + self.const * x.den
        return (total > 0) - (total < 0)

    def is_zero(self) -> bool:
        return self.const == 0 and not any(self.coeffs)


@dataclass(frozen=True)
class Point:
    """A rational point as integers over one common denominator: ``nums / den``."""

    nums: tuple[int, ...]
    den: int

    @classmethod
    def of(cls, coords: list[Fraction]) -> Point:
        return cls.of_ratios([(v.numerator, v.denominator) for v in coords])

    @classmethod
    def of_ratios(cls, coords: list[tuple[int, int]]) -> Point:
        """From (p, q) pairs with q > 0."""
        den = math.lcm(*(q for _, q in coords))
        return cls(tuple(p * (den // q) for p, q in coords), den)


def _dyadic(values: np.ndarray) -> tuple[list[list[int]], int]:
    """Integers Z and an exponent s with values == Z / 2**s (values 2-D)."""
    ratios = [[float(v).as_integer_ratio() for v in row] for row in values]
    s = max((d.bit_length() - 1 for row in ratios for _, d in row), default=0)
    return [[num << (s - (d.bit_length() - 1)) for num, d in row] for row in ratios], s


def _common_scale(scale: int, s: int, t: int) -> tuple[int, int, int]:
    """For ``W = Wz / 2^s`` applied to a map over ``2^scale`` plus ``b = bz / 2^t``: the
    result's exponent and the left shifts that bring ``Wz · map`` and ``bz`` to it."""
    new = max(scale + s, t)
    return new, new - scale - s, new - t


Layer = tuple[list[list[int]], int, list[int], int]  # Wz, s, bz, t: W = Wz/2^s, b = bz/2^t
State = tuple[list[list[int]], list[int], int]  # h = (A x + c) / 2^scale


class ExactNetwork:
    """The integer form of a float ReLU network (ReLU on all but the last layer)."""

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]], n: int) -> None:
        self.n = n
        self.layers: list[Layer] = []
        for w, b in layers:
            wz, s = _dyadic(np.atleast_2d(w))
            (bz,), t = _dyadic(np.atleast_2d(b))
            self.layers.append((wz, s, bz, t))
        self.widths = [len(layer[0]) for layer in self.layers[:-1]]
        self.hidden = sum(self.widths)
        self._states: dict[str, State] = {"": ([[int(i == j) for j in range(n)]
                                                for i in range(n)], [0] * n, 0)}
        self._pre: dict[str, list[Affine]] = {}
        self._output_terms: dict[str, tuple[list[tuple[list[list[int]], int]], int]] = {}

    def _apply(self, index: int, state: State) -> list[Affine]:
        """Layer ``index``'s pre-activations given its input map ``state``."""
        wz, s, bz, t = self.layers[index]
        a, c, scale = state
        new, up, ub = _common_scale(scale, s, t)
        cols = list(zip(*a, strict=True))
        out = []
        for row, bv in zip(wz, bz, strict=True):
            coeffs = tuple(dot(row, col) << up for col in cols)
            const = (dot(row, c) << up) + (bv << ub)
            out.append(Affine(coeffs, const, new))
        return out

    def _state(self, bits: str) -> State:
        """The input map of the layer after the whole layers decided by ``bits``."""
        if bits not in self._states:
            layer = self._layer_of(len(bits)) - 1
            start = sum(self.widths[:layer])
            pre = self._layer_pre(bits[:start])
            on = [b == "1" for b in bits[start:]]
            self._states[bits] = ([list(f.coeffs) if keep else [0] * self.n
                                   for f, keep in zip(pre, on, strict=True)],
                                  [f.const if keep else 0 for f, keep in zip(pre, on,
                                                                               strict=True)],
                                  pre[0].scale if pre else 0)
        return self._states[bits]

    def _layer_of(self, offset: int) -> int:
        """The layer whose first neuron has global index ``offset`` (or the output)."""
        total = 0
        for index, width in enumerate(self.widths):
            if total == offset:
                return index
            total += width
        if total == offset:
            return len(self.widths)
        raise ValueError(f"{offset} is not the start of a layer")

    def _layer_pre(self, bits: str) -> list[Affine]:
        """Pre-activations of the layer that starts at neuron ``len(bits)``."""
        if bits not in self._pre:
            self._pre[bits] = self._apply(self._layer_of(len(bits)), self._state(bits))
        return self._pre[bits]

    def pre(self, bits: str) -> list[Affine]:
        """Pre-activations of every neuron whose earlier layers ``bits`` decides: all
        hidden neurons for a full pattern; for a shorter prefix, those up to the end of
        the layer the prefix is in."""
        out, start = [], 0
        for width in self.widths:
            if start > len(bits):
                break
            out += self._layer_pre(bits[:start])
            start += width
        return out

    def output(self, pattern: str) -> list[Affine]:
        """The output map ``[K' | b']`` on the full ``pattern``, one Affine per output: the
        sum, over the last hidden layer's active neurons, of their terms (see
        :meth:`_terms`) -- the same integers as applying the layer to the masked map."""
        if len(pattern) != self.hidden or pattern.strip("01"):  # a character not 0 or 1
            raise ValueError(f"{pattern!r:.80} is not a pattern of {self.hidden} bits 0/1")
        if not self.widths:
            return self._apply(0, self._state(""))
        start = self.hidden - self.widths[-1]
        rows, scale = self._terms(pattern[:start])
        on = [j for j, bit in enumerate(pattern[start:]) if bit == "1"]
        out = []
        for terms, bias in rows:
            totals = [sum(v) for v in zip(*(terms[j] for j in on), strict=True)] if on \
                else [0] * (self.n + 1)
            out.append(Affine(tuple(totals[:-1]), totals[-1] + bias, scale))
        return out

    def _terms(self, prefix: str) -> tuple[list[tuple[list[list[int]], int]], int]:
        """Per output row r: ``w_rj [a_j | c_j]`` for each neuron j of the last hidden
        layer (whose pre-activations ``prefix`` decides) and the bias, all over one power
        of two, which is returned too."""
        if prefix not in self._output_terms:
            wz, s, bz, t = self.layers[-1]
            pre = self._layer_pre(prefix)
            new, up, ub = _common_scale(pre[0].scale if pre else 0, s, t)
            self._output_terms[prefix] = ([([[(w * a) << up for a in (*f.coeffs, f.const)]
                                             for w, f in zip(row, pre, strict=True)], b << ub)
                                           for row, b in zip(wz, bz, strict=True)], new)
        return self._output_terms[prefix]
