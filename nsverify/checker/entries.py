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
7. lipschitz² · I - K'K'ᵀ is positive semidefinite for every region.

On a closure the network *is* the region's affine map (a ReLU at 0 gives 0 either way),
so 4-6 prove that on q the network is piecewise affine with every piece in P.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from nsverify.checker.exact import RationalError, is_psd, parse_rational
from nsverify.checker.network import Affine, PatternMap, pattern_map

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


def _value(f: Affine, x: list[Fraction]) -> Fraction:
    coeffs, const = f
    return sum((a * b for a, b in zip(coeffs, x, strict=True)), const)


def _rationals(values: Any, length: int, what: str) -> list[Fraction]:
    if not isinstance(values, list) or len(values) != length:
        raise Rejected(f"{what} must be a list of {length} rationals")
    try:
        return [parse_rational(v) for v in values]
    except RationalError as exc:
        raise Rejected(f"{what}: {exc}") from None


def _check_shape(region: Any, hidden: int, m: int, n: int, i: int) -> tuple[
        str, list[Fraction], list[list[Fraction]]]:
    if not isinstance(region, dict) or set(region) != {"pattern", "witness", "K"}:
        raise Rejected(f"region {i} must have exactly the keys pattern, witness, K")
    pattern = region["pattern"]
    if not isinstance(pattern, str) or len(pattern) != hidden or set(pattern) - {"0", "1"}:
        raise Rejected(f"region {i}: pattern must be {hidden} characters 0/1, got {pattern!r}")
    witness = _rationals(region["witness"], n, f"region {i} witness")
    rows = region["K"]
    if not isinstance(rows, list) or len(rows) != m:
        raise Rejected(f"region {i}: K must have {m} rows")
    return pattern, witness, [_rationals(r, n + 1, f"region {i} K row") for r in rows]


def _check_witness_inside(witness: list[Fraction], q: Box, pattern: str) -> None:
    for d, (v, lo, hi) in enumerate(zip(witness, q.lower, q.upper, strict=True)):
        if not lo < v < hi:
            raise Rejected(f"region {pattern}: witness coordinate {d} = {v} is not strictly "
                           f"inside q's [{lo}, {hi}]")


def _check_pattern_at_witness(pm: PatternMap, witness: list[Fraction], pattern: str) -> None:
    for j, (f, bit) in enumerate(zip(pm.pre, pattern, strict=True)):
        v = _value(f, witness)
        zero_on_region = not any(f[0]) and f[1] == 0
        if bit == "1" and not v > 0:
            raise Rejected(f"region {pattern}: neuron {j} has pre-activation {v} <= 0 at the "
                           "witness but the pattern says active")
        if bit == "0" and not (v < 0 or zero_on_region):
            raise Rejected(f"region {pattern}: neuron {j} has pre-activation {v} >= 0 at the "
                           "witness but the pattern says inactive")


def _check_K(pm: PatternMap, claimed: list[list[Fraction]], pattern: str) -> None:
    for r, (mine, theirs) in enumerate(zip(pm.K, claimed, strict=True)):
        for d, (a, b) in enumerate(zip(mine, theirs, strict=True)):
            if a != b:
                raise Rejected(f"region {pattern}: K[{r}][{d}] is {a} for the stored weights, "
                               f"the certificate claims {b}")


def _check_K_in_P(k: list[list[Fraction]], p: Box, pattern: str) -> None:
    flat = [v for row in k for v in row]
    for idx, (v, lo, hi) in enumerate(zip(flat, p.lower, p.upper, strict=True)):
        if not lo <= v <= hi:
            side = "below" if v < lo else "above"
            gap = lo - v if v < lo else v - hi
            raise Rejected(f"region {pattern}: K entry {idx} = {float(v)!r} is {side} P's "
                           f"[{float(lo)!r}, {float(hi)!r}] by {float(gap):.3e} (exact)")


def _check_lipschitz(claim: Any, ks: list[list[list[Fraction]]], n: int) -> None:
    try:
        bound = parse_rational(claim)
    except RationalError as exc:
        raise Rejected(f"lipschitz: {exc}") from None
    for k in ks:
        prime = [row[:n] for row in k]
        gram = [[sum((a * b for a, b in zip(ri, rj, strict=True)), Fraction(0)) for rj in prime]
                for ri in prime]
        target = [[(bound * bound if i == j else Fraction(0)) - gram[i][j]
                   for j in range(len(gram))] for i in range(len(gram))]
        if bound < 0 or not is_psd(target):
            norm2 = max(gram[i][i] for i in range(len(gram))) if gram else Fraction(0)
            raise Rejected(f"lipschitz {float(bound)!r} is below ||K'||_2 of a region "
                           f"(its largest squared row norm alone is {float(norm2)!r})")


def _check_coverage(pms: list[tuple[str, PatternMap]], q: Box, n: int) -> None:
    import z3

    solver = z3.SolverFor("QF_LRA")
    xs = [z3.Real(f"x{d}") for d in range(n)]
    for x, lo, hi in zip(xs, q.lower, q.upper, strict=True):
        solver.add(x >= z3.Q(lo.numerator, lo.denominator), x <= z3.Q(hi.numerator, hi.denominator))

    def expr(f: Affine) -> Any:
        terms = [z3.Q(a.numerator, a.denominator) * x for a, x in zip(f[0], xs, strict=True) if a]
        return z3.Sum(*terms, z3.Q(f[1].numerator, f[1].denominator)) if terms else \
            z3.Q(f[1].numerator, f[1].denominator)

    for pattern, pm in pms:
        outside = [expr(f) < 0 if bit == "1" else expr(f) > 0
                   for f, bit in zip(pm.pre, pattern, strict=True)]
        solver.add(z3.Or(*outside) if outside else z3.BoolVal(False))
    result = solver.check()
    if result == z3.sat:
        model = solver.model()
        point = [str(model.eval(x, model_completion=True)) for x in xs]
        raise Rejected(f"the claimed regions do not cover q: the point {point} lies in no "
                       "region's closure")
    if result != z3.unsat:
        raise Rejected(f"z3 could not decide coverage ({result}); nothing is certified")


def _check_regions(entry: dict[str, Any], layers: list[tuple[np.ndarray, np.ndarray]],
                   q: Box, p: Box, m: int, n: int) -> list[tuple[str, PatternMap]]:
    regions = entry.get("regions")
    if not isinstance(regions, list) or not regions:
        raise Rejected("the entry claims no regions")
    hidden = sum(int(np.atleast_2d(w).shape[0]) for w, _ in layers[:-1])
    pms, seen = [], set()
    for i, region in enumerate(regions):
        pattern, witness, k = _check_shape(region, hidden, m, n, i)
        if pattern in seen:
            raise Rejected(f"region {pattern} is claimed twice")
        seen.add(pattern)
        _check_witness_inside(witness, q, pattern)
        pm = pattern_map(layers, pattern, n)
        _check_pattern_at_witness(pm, witness, pattern)
        _check_K(pm, k, pattern)
        _check_K_in_P(pm.K, p, pattern)
        pms.append((pattern, pm))
    return pms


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
        pms = _check_regions(entry, layers, q, p, m, n)
        _check_lipschitz(entry.get("lipschitz"), [pm.K for _, pm in pms], n)
        if "proof" in entry:
            from nsverify.checker.proof import check_proof

            check_proof(entry["proof"], layers, q, n, {pattern for pattern, _ in pms})
            how = "the split-tree proof (exact Farkas certificates)"
        middle = time.perf_counter()
        if "proof" not in entry or use_z3:
            _check_coverage(pms, q, n)
            how = "z3" if "proof" not in entry else f"{how} and by z3"
    except Rejected as exc:
        return EntryVerdict(qn, pn, False, str(exc), time.perf_counter() - start)
    end = time.perf_counter()
    return EntryVerdict(qn, pn, True, f"{len(pms)} regions: witnesses, patterns, K in P and "
                                      f"Lipschitz checked exactly; coverage of q proved by {how}",
                        middle - start, end - middle)
