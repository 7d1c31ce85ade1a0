"""Checking one certificate entry: each claim has a small function named for it.

An entry of a network NN_(q,P) is verified when all of these hold exactly:

1. the entry is well formed (pattern lengths, K and witness shapes, "p/q" rationals);
2. every claimed region's witness lies strictly inside q;
3. at the witness every neuron has the claimed sign strictly ("1": > 0; "0": < 0, or
   its pre-activation is identically 0 on the region) -- so the region is nonempty and
   open;
4. K recomputed from the pattern equals the claimed K;
5. K lies in the closed box P;
6. the closures of the claimed regions cover q: by the entry's split-tree proof,
   checked in rational arithmetic (:mod:`nsverify.checker.proof`), or else by z3 in
   linear real arithmetic ("x in q and x outside every closure" is UNSAT);
7. lipschitz² · I - K'K'ᵀ is positive semidefinite for every region;
8. the float64 evaluation of the network at every point of the closed cell q is within
   ``ERROR_LIMIT`` (2^-31, half the runtime's tolerance) of its exact value, and no
   intermediate can overflow (:mod:`nsverify.checker.floating`).

On a closure the network *is* the region's affine map (a ReLU at 0 gives 0 either way),
so 4-6 prove that on q the network is piecewise affine with every piece in P, and 8
that what a float64 runtime computes is that value up to ``ERROR_LIMIT``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from fractions import Fraction
from operator import mul
from typing import Any

import numpy as np

from nsverify.checker.exact import Ratio, RationalError, is_psd, parse_rational, parse_ratios
from nsverify.checker.floating import ERROR_LIMIT, OVERFLOW_LIMIT, cell_error_bound
from nsverify.checker.network import Affine, ExactNetwork, dot

__all__ = ["EntryVerdict", "Rejected", "check_entry"]

CERTIFIED_STATUSES = ("certified", "projected-and-certified")


class Rejected(Exception):
    """A claim of the entry does not hold; the message says which and why."""


@dataclass(frozen=True)
class EntryVerdict:
    q: int
    P: int
    verified: bool
    reason: str
    seconds_exact: float = 0.0
    seconds_z3: float = 0.0


@dataclass(frozen=True)
class Box:
    lower: list[Fraction]
    upper: list[Fraction]

    def ratios(self) -> tuple[list[Ratio], list[Ratio]]:
        """The bounds as (numerator, denominator) pairs, for integer comparisons."""
        return ([(v.numerator, v.denominator) for v in self.lower],
                [(v.numerator, v.denominator) for v in self.upper])


_REGION_KEYS = frozenset({"pattern", "witness", "K"})


def _check_shape(region: Any, hidden: int, m: int, n: int, i: int) -> tuple[
        str, list[Ratio], list[list[Ratio]]]:
    if not isinstance(region, dict) or region.keys() != _REGION_KEYS:
        raise Rejected(f"region {i} must have exactly the keys pattern, witness, K")
    pattern = region["pattern"]
    # strip("01") leaves a character exactly when the string has one other than 0 and 1
    if not isinstance(pattern, str) or len(pattern) != hidden or pattern.strip("01"):
        raise Rejected(f"region {i}: pattern must be {hidden} characters 0/1, got {pattern!r}")
    witness = _rationals(region["witness"], n, i, "witness")
    rows = region["K"]
    if not isinstance(rows, list) or len(rows) != m:
        raise Rejected(f"region {i}: K must have {m} rows")
    return pattern, witness, [_rationals(r, n + 1, i, "K row") for r in rows]


def _rationals(values: Any, length: int, i: int, what: str) -> list[Ratio]:
    """Region ``i``'s list ``what`` of exactly ``length`` "p/q" rationals."""
    if not isinstance(values, list) or len(values) != length:
        raise Rejected(f"region {i} {what} must be a list of {length} rationals")
    try:
        return parse_ratios(values)
    except RationalError as exc:
        raise Rejected(f"region {i} {what}: {exc}") from None


def _check_witness_inside(witness: list[Ratio], q: Box, pattern: str,
                          bounds: tuple[list[Ratio], list[Ratio]]) -> None:
    """``bounds`` is ``q.ratios()``."""
    for d, ((p, den), (lp, lq), (hp, hq)) in enumerate(zip(witness, *bounds, strict=True)):
        if not lp * den < p * lq or not p * hq < hp * den:
            raise Rejected(f"region {pattern}: witness coordinate {d} = {Fraction(p, den)} is "
                           f"not strictly inside q's [{q.lower[d]}, {q.upper[d]}]")


def _check_pattern_at_witness(pre: list[Affine], witness: list[Ratio],
                              pattern: str) -> None:
    den = math.lcm(*(q for _, q in witness))  # the witness is nums / den (Point.of_ratios)
    nums = [p * (den // q) for p, q in witness]
    for j, (f, bit) in enumerate(zip(pre, pattern, strict=True)):
        if len(f.coeffs) != len(nums):
            raise ValueError(f"neuron {j} has {len(f.coeffs)} inputs, the witness {len(nums)}")
        total = sum(map(mul, f.coeffs, nums)) + f.const * den  # f at the point, times den
        sign = (total > 0) - (total < 0)
        if bit == "1" and sign <= 0:
            raise Rejected(f"region {pattern}: neuron {j} has pre-activation "
                           f"{_value(f, witness)} <= 0 at the witness but the pattern says "
                           "active")
        if bit == "0" and sign >= 0 and not f.is_zero():
            raise Rejected(f"region {pattern}: neuron {j} has pre-activation "
                           f"{_value(f, witness)} >= 0 at the witness but the pattern says "
                           "inactive")


def _value(f: Affine, x: list[Ratio]) -> Fraction:
    """The exact value, for messages only."""
    return sum((f.coefficient(d) * Fraction(*v) for d, v in enumerate(x)),
               f.coefficient(len(x)))


def _top(f: Affine, d: int) -> int:
    return f.const if d == len(f.coeffs) else f.coeffs[d]


def _check_K(out: list[Affine], claimed: list[list[Ratio]], pattern: str) -> None:
    for r, (mine, theirs) in enumerate(zip(out, claimed, strict=True)):
        scale, tops = mine.scale, (*mine.coeffs, mine.const)
        for d, ((p, den), top) in enumerate(zip(theirs, tops, strict=True)):
            if p << scale != top * den:
                raise Rejected(f"region {pattern}: K[{r}][{d}] is {mine.coefficient(d)} for the "
                               f"stored weights, the certificate claims {Fraction(p, den)}")


def _check_K_in_P(out: list[Affine], p: Box, pattern: str,
                  bounds: tuple[list[Ratio], list[Ratio]]) -> None:
    """``bounds`` is ``p.ratios()``."""
    entries = [(f, d) for f in out for d in range(len(f.coeffs) + 1)]
    for idx, ((f, d), (lp, lq), (hp, hq)) in enumerate(zip(entries, *bounds, strict=True)):
        top = _top(f, d)
        below = top * lq < lp << f.scale
        above = top * hq > hp << f.scale
        if below or above:
            lo, hi = p.lower[idx], p.upper[idx]
            v = f.coefficient(d)
            gap = lo - v if below else v - hi
            raise Rejected(f"region {pattern}: K entry {idx} = {float(v)!r} is "
                           f"{'below' if below else 'above'} P's [{float(lo)!r}, "
                           f"{float(hi)!r}] by {float(gap):.3e} (exact)")


def _check_lipschitz(claim: Any, outs: list[list[Affine]]) -> None:
    """bound² · I - K'K'ᵀ is PSD for every region: with K' = Kz / 2^s and bound = a/b,
    exactly when a² 4^s I - b² Kz Kzᵀ is (integers)."""
    try:
        bound = parse_rational(claim)
    except RationalError as exc:
        raise Rejected(f"lipschitz: {exc}") from None
    a, b = bound.numerator, bound.denominator
    for out in outs:
        gram = [[dot(fi.coeffs, fj.coeffs) for fj in out] for fi in out]
        top = (a * a) << (2 * out[0].scale) if out else 0
        if len(out) == 1:
            fine = bound >= 0 and top >= b * b * gram[0][0]
        else:
            fine = bound >= 0 and is_psd([[Fraction((top if i == j else 0) - b * b * g)
                                           for j, g in enumerate(row)]
                                          for i, row in enumerate(gram)])
        if not fine:
            norm2 = max(Fraction(gram[i][i], 1 << (2 * out[0].scale)) for i in range(len(out)))
            raise Rejected(f"lipschitz {float(bound)!r} is below ||K'||_2 of a region "
                           f"(its largest squared row norm alone is {float(norm2)!r})")


def _check_coverage(claims: list[Claim], q: Box, n: int) -> None:
    import z3

    solver = z3.SolverFor("QF_LRA")
    xs = [z3.Real(f"x{d}") for d in range(n)]
    for x, lo, hi in zip(xs, q.lower, q.upper, strict=True):
        solver.add(x >= z3.Q(lo.numerator, lo.denominator), x <= z3.Q(hi.numerator, hi.denominator))

    def expr(f: Affine) -> Any:  # scaled by 2^scale: the sign is what matters
        terms = [z3.RealVal(a) * x for a, x in zip(f.coeffs, xs, strict=True) if a]
        return z3.Sum(*terms, z3.RealVal(f.const)) if terms else z3.RealVal(f.const)

    for pattern, pre, _ in claims:
        outside = [expr(f) < 0 if bit == "1" else expr(f) > 0
                   for f, bit in zip(pre, pattern, strict=True)]
        solver.add(z3.Or(*outside) if outside else z3.BoolVal(False))
    result = solver.check()
    if result == z3.sat:
        model = solver.model()
        point = [str(model.eval(x, model_completion=True)) for x in xs]
        raise Rejected(f"the claimed regions do not cover q: the point {point} lies in no "
                       "region's closure")
    if result != z3.unsat:
        raise Rejected(f"z3 could not decide coverage ({result}); nothing is certified")


def _check_float_evaluation(layers: list[tuple[np.ndarray, np.ndarray]], q: Box) -> None:
    """On the closed cell q, float64 NN(x) is within ERROR_LIMIT of the exact NN(x)."""
    err, sizes = cell_error_bound(layers, [float(v) for v in q.lower],
                                  [float(v) for v in q.upper])
    for layer, size in enumerate(sizes):
        if not size <= OVERFLOW_LIMIT:
            raise Rejected(f"float64 evaluation on q can overflow: layer {layer}'s "
                           f"|W| |h| + |b| is bounded only by {size:.3g} (above a quarter "
                           f"of the largest float, {OVERFLOW_LIMIT:.3g})")
    worst = float(np.max(err))
    if not worst <= ERROR_LIMIT:
        raise Rejected(f"float64 evaluation on q cannot be bounded within {ERROR_LIMIT:.3g} "
                       f"of the exact value: the forward error bound is {worst:.3g} "
                       "(catastrophic cancellation or huge weights)")


Claim = tuple[str, list[Affine], list[Affine]]  # pattern, pre-activations, outputs


def _check_regions(entry: dict[str, Any], net: ExactNetwork, q: Box, p: Box, m: int,
                   n: int) -> list[Claim]:
    regions = entry.get("regions")
    if not isinstance(regions, list) or not regions:
        raise Rejected("the entry claims no regions")
    claims, seen = [], set()
    q_bounds, p_bounds = q.ratios(), p.ratios()
    for i, region in enumerate(regions):
        pattern, witness, k = _check_shape(region, net.hidden, m, n, i)
        if pattern in seen:
            raise Rejected(f"region {pattern} is claimed twice")
        seen.add(pattern)
        _check_witness_inside(witness, q, pattern, q_bounds)
        pre, out = net.pre(pattern), net.output(pattern)
        _check_pattern_at_witness(pre, witness, pattern)
        _check_K(out, k, pattern)
        _check_K_in_P(out, p, pattern, p_bounds)
        claims.append((pattern, pre, out))
    return claims


def check_entry(entry: dict[str, Any], layers: list[tuple[np.ndarray, np.ndarray]],
                q: Box, p: Box, m: int, n: int, use_z3: bool = False) -> EntryVerdict:
    """Verify one entry against its network's stored weights; never raises for a bad claim.

    Coverage is proved by the entry's split-tree proof when it has one (no solver), else
    by z3; ``use_z3`` runs z3 as well, as a cross-check.
    """
    qn, pn = entry["q"], entry["P"]  # JSON integers: the reader checked the structure
    status = entry.get("status")
    if status not in CERTIFIED_STATUSES:
        reason = entry.get("reason") or "no reason given"
        return EntryVerdict(qn, pn, False, f"the producer did not certify it (status "
                                            f"{status!r}: {reason})")
    start = time.perf_counter()
    try:
        net = ExactNetwork(layers, n)
        claims = _check_regions(entry, net, q, p, m, n)
        _check_lipschitz(entry.get("lipschitz"), [out for _, _, out in claims])
        if "proof" in entry:
            from nsverify.checker.proof import check_proof

            check_proof(entry["proof"], net, q, {pattern for pattern, _, _ in claims})
            how = "the split-tree proof (exact Farkas certificates)"
        _check_float_evaluation(layers, q)
        middle = time.perf_counter()
        if "proof" not in entry or use_z3:
            _check_coverage(claims, q, n)
            how = "z3" if "proof" not in entry else f"{how} and by z3"
    except Rejected as exc:
        return EntryVerdict(qn, pn, False, str(exc), time.perf_counter() - start)
    end = time.perf_counter()
    return EntryVerdict(qn, pn, True, f"{len(claims)} regions: witnesses, patterns, K in P "
                                      "and Lipschitz checked exactly; coverage of q proved "
                                      f"by {how}; float64 evaluation within "
                                      f"{ERROR_LIMIT:.3g}", middle - start, end - middle)
