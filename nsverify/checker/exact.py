"""Exact rational arithmetic for the checker: parsing, dyadic floats, PSD, square roots.

Nothing here rounds.  A float64 is the rational ``m / 2^e`` it denotes; a certificate's
rationals are strings ``"p/q"`` (``q > 0``) and nothing else is accepted.
"""

from __future__ import annotations

import math
import re
from fractions import Fraction

__all__ = ["MAX_DIGITS", "RationalError", "is_psd", "parse_rational", "sqrt_upper"]

_RATIONAL = re.compile(r"-?[0-9]+/[1-9][0-9]*")
MAX_DIGITS = 4000


class RationalError(ValueError):
    """A string that is not a rational in "p/q" form."""


def parse_rational(text: object) -> Fraction:
    """The rational a "p/q" string denotes.

    >>> parse_rational("-6/4")
    Fraction(-3, 2)
    >>> parse_rational("0.5")
    Traceback (most recent call last):
    ...
    nsverify.checker.exact.RationalError: '0.5' is not a rational of the form "p/q"
    """
    if not isinstance(text, str) or not _RATIONAL.fullmatch(text):
        raise RationalError(f"{text!r:.80} is not a rational of the form \"p/q\"")
    num, den = text.split("/")
    if max(len(num.lstrip("-")), len(den)) > MAX_DIGITS:
        raise RationalError(f"a rational with {max(len(num), len(den)):,} digits is longer "
                            f"than the {MAX_DIGITS:,} digits the format allows")
    return Fraction(int(num), int(den))


def is_psd(matrix: list[list[Fraction]]) -> bool:
    """Whether a symmetric rational matrix is positive semidefinite (exact LDLᵀ with
    symmetric pivoting on the remaining diagonal; a zero pivot needs a zero column).

    >>> is_psd([[Fraction(1), Fraction(1)], [Fraction(1), Fraction(1)]])
    True
    >>> is_psd([[Fraction(1), Fraction(2)], [Fraction(2), Fraction(1)]])
    False
    """
    a = [row[:] for row in matrix]
    n = len(a)
    remaining = list(range(n))
    while remaining:
        k = max(remaining, key=lambda i: a[i][i])
        pivot = a[k][k]
        if pivot < 0:
            return False
        remaining.remove(k)
        if pivot == 0:
            if any(a[k][j] != 0 for j in remaining):
                return False
            continue
        for i in remaining:
            factor = a[i][k] / pivot
            for j in remaining:
                a[i][j] -= factor * a[k][j]
    return True


def sqrt_upper(value: Fraction) -> Fraction:
    """A rational ``r >= sqrt(value)`` within about one part in 2^50 (checked exactly).

    >>> sqrt_upper(Fraction(2)) ** 2 >= 2
    True
    """
    if value < 0:
        raise ValueError("negative square root")
    guess = Fraction(math.sqrt(float(value)))
    while guess * guess < value:
        guess = guess * (1 + Fraction(1, 2**50)) + Fraction(1, 2**1074)
    return guess
