"""Exact rational arithmetic for the checker: parsing, dyadic floats, PSD, square roots.

Nothing here rounds.  A float64 is the rational ``m / 2^e`` it denotes; a certificate's
rationals are strings ``"p/q"`` (``q > 0``) and nothing else is accepted.
"""

from __future__ import annotations

import math
import re
from fractions import Fraction

__all__ = ["MAX_DIGITS", "Ratio", "RationalError", "is_psd", "parse_ratio", "parse_rational",
           "parse_ratios", "sqrt_upper"]

MAX_DIGITS = 4000


class RationalError(ValueError):
    """A string that is not a rational in "p/q" form."""


Ratio = tuple[int, int]  # (p, q) with q > 0, not reduced: the rational p/q


def parse_ratio(text: object) -> Ratio:
    """The integers of a "p/q" string (q > 0), unreduced -- comparisons cross-multiply.

    >>> parse_ratio("-6/4")
    (-6, 4)
    """
    found = _RATIO.fullmatch(text) if isinstance(text, str) else None
    if found is None:
        raise RationalError(_why_not(text))
    return int(found[1]), int(found[2])


def parse_ratios(texts: list[object]) -> list[Ratio]:
    """:func:`parse_ratio` of every string, in one loop (the checker's hot path).

    >>> parse_ratios(["1/2", "-3/1"])
    [(1, 2), (-3, 1)]
    """
    match, out = _RATIO.fullmatch, []
    for text in texts:
        found = match(text) if isinstance(text, str) else None
        if found is None:
            raise RationalError(_why_not(text))
        out.append((int(found[1]), int(found[2])))
    return out


# exactly -?[0-9]+/[1-9][0-9]*, ASCII digits only, at most MAX_DIGITS on each side
_RATIO = re.compile(rf"(-?[0-9]{{1,{MAX_DIGITS}}})/([1-9][0-9]{{0,{MAX_DIGITS - 1}}})")


def _why_not(text: object) -> str:
    """Why ``text`` is not a rational the format allows (for the error message)."""
    num, slash, den = text.partition("/") if isinstance(text, str) else ("", "", "")
    body = num[1:] if num.startswith("-") else num
    if slash and body.isascii() and body.isdigit() and den.isascii() and den.isdigit() \
            and den[0] != "0":
        return (f"a rational with {max(len(body), len(den)):,} digits is longer than the "
                f"{MAX_DIGITS:,} digits the format allows")
    return f"{text!r:.80} is not a rational of the form \"p/q\""


def parse_rational(text: object) -> Fraction:
    """The rational a "p/q" string denotes.

    >>> parse_rational("-6/4")
    Fraction(-3, 2)
    >>> parse_rational("0.5")
    Traceback (most recent call last):
    ...
    nsverify.checker.exact.RationalError: '0.5' is not a rational of the form "p/q"
    """
    return Fraction(*parse_ratio(text))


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
    """A rational ``r >= sqrt(value)`` within about one part in 2^52, in integer
    arithmetic only (no float, so no overflow, underflow or endless refinement):
    ``r = (isqrt(p q 4^k) + 1) / (q 2^k)`` for ``value = p/q``, with ``k`` making
    ``p q 4^k >= 4^53``.

    >>> r = sqrt_upper(Fraction(2)); r * r >= 2 > (r - Fraction(1, 2**50)) ** 2
    True
    >>> sqrt_upper(Fraction(0)), sqrt_upper(Fraction(1, 10**400)) > 0
    (Fraction(0, 1), True)
    """
    if value < 0:
        raise ValueError("negative square root")
    if value == 0:
        return Fraction(0)
    p, q = value.numerator, value.denominator
    k = max(0, (106 - (p * q).bit_length()) // 2 + 1)
    return Fraction(math.isqrt((p * q) << (2 * k)) + 1, q << k)
