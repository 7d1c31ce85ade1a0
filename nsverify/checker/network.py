"""The network on one activation pattern, exactly: every neuron's pre-activation as an
affine function of x, and the output map ``[K' | b']``.

Floats are turned into integers over a common power of two per layer
(``float.as_integer_ratio``), so composing layers is integer arithmetic; the results are
the exact rationals of the float weights.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

__all__ = ["Affine", "PatternMap", "pattern_map"]

Affine = tuple[list[Fraction], Fraction]  # coefficients over x, constant


@dataclass(frozen=True)
class PatternMap:
    pre: list[Affine]  # one per hidden neuron, layer after layer
    K: list[list[Fraction]]  # m rows of n + 1 entries


def _scaled(values: np.ndarray) -> tuple[list[list[int]], int]:
    """Integers Z and exponent s with values == Z / 2**s (values 2-D)."""
    ratios = [[float(v).as_integer_ratio() for v in row] for row in values]
    s = max((d.bit_length() - 1 for row in ratios for _, d in row), default=0)
    return [[num << (s - (d.bit_length() - 1)) for num, d in row] for row in ratios], s


def _as_affine(coeffs: list[int], const: int, scale: int) -> Affine:
    den = 1 << scale
    return [Fraction(c, den) for c in coeffs], Fraction(const, den)


def pattern_map(layers: list[tuple[np.ndarray, np.ndarray]], pattern: str, n: int) -> PatternMap:
    """Pre-activations and output map of the network on ``pattern`` (exact)."""
    a = [[int(i == j) for j in range(n)] for i in range(n)]
    c = [0] * n
    scale, bit = 0, 0
    pre: list[Affine] = []
    for index, (w, b) in enumerate(layers):
        wz, s = _scaled(np.atleast_2d(w))
        (bz,), t = _scaled(np.atleast_2d(b))
        new = max(scale + s, t)
        up, ub = new - scale - s, new - t
        za = [[sum(row[k] * a[k][d] for k in range(len(a))) << up for d in range(n)] for row in wz]
        zc = [(sum(row[k] * c[k] for k in range(len(c))) << up) + (bv << ub)
              for row, bv in zip(wz, bz, strict=True)]
        if index == len(layers) - 1:
            K = [[*coef, const] for coef, const in
                 (_as_affine(r, v, new) for r, v in zip(za, zc, strict=True))]
            return PatternMap(pre, K)
        pre += [_as_affine(r, v, new) for r, v in zip(za, zc, strict=True)]
        on = [pattern[bit + r] == "1" for r in range(len(wz))]
        bit += len(wz)
        a = [row if on[r] else [0] * n for r, row in enumerate(za)]
        c = [v if on[r] else 0 for r, v in enumerate(zc)]
        scale = new
    raise ValueError("a network needs at least one layer")
