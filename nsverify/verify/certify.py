"""Producing certificates (docs/formats.md): enumerate, check exactly, project, record.

For each library entry NN_(q,P): enumerate its regions on cell q, compute every
region's ``K`` exactly (rationals from the float weights), and compare with the closed
box P exactly.  If some region is outside and projection is requested, the LP of
:mod:`nsverify.verify.projection` proposes a new output layer, and the exact check is
repeated on it.  Statuses:

``certified``                 every region's K is in P as the network stands;
``projected-and-certified``   after projection (the entry's network was replaced);
``violates``                  some region is outside P (no projection, or it did not help);
``infeasible``                no output layer can put every region in P;
``error``                     something failed (the reason says what).

A certificate is a claim: the independent checker (``nsverify.checker``) re-derives it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from nsverify import __version__
from nsverify.artifacts import canonical_json, write_atomic
from nsverify.artifacts.strict import MAX_DEPTH
from nsverify.nn.network import ReluNetwork
from nsverify.verify.exact import ExactK, IntegerNetwork, Matrix, exact_K
from nsverify.verify.projection import MARGINS, LPStatus, project
from nsverify.verify.proof import build_proof
from nsverify.verify.regions import Region, enumerate_regions

__all__ = ["CERTIFICATE_FORMAT", "EntryResult", "certificate_bytes", "certify_entry",
           "exact_K", "projector", "rational", "write_certificate"]

CERTIFICATE_FORMAT = "nsverify-certificate/1"


def rational(value: Fraction | float | int) -> str:
    """The "p/q" spelling of an exact rational (floats convert exactly).

    >>> rational(0.5), rational(-3), rational(-0.0)
    ('1/2', '-3/1', '0/1')
    """
    if type(value) is float:  # lowest terms, denominator > 0: what Fraction(value) holds
        num, den = value.as_integer_ratio()
        return f"{num}/{den}"
    f = Fraction(value)
    return f"{f.numerator}/{f.denominator}"


def _exact(a: np.ndarray) -> Matrix:
    return [[Fraction(float(v)) for v in row] for row in np.atleast_2d(a)]


class _Box:
    """The closed box P exactly: ``lo``/``hi`` as Fractions, and as integer pairs for
    fast comparisons."""

    def __init__(self, lower: np.ndarray, upper: np.ndarray) -> None:
        self.lo, self.hi = _exact(lower), _exact(upper)
        self._lo = [[(v.numerator, v.denominator) for v in row] for row in self.lo]
        self._hi = [[(v.numerator, v.denominator) for v in row] for row in self.hi]

    def holds(self, k: ExactK) -> bool:
        """Whether every entry of K lies in the box (exact: integer cross-multiplication)."""
        s = k.scale
        return all(lp << s <= z * lq and z * hq <= hp << s
                   for row, lrow, hrow in zip(k.rows, self._lo, self._hi, strict=True)
                   for z, (lp, lq), (hp, hq) in zip(row, lrow, hrow, strict=True))

    def entry_holds(self, k: ExactK, r: int, d: int) -> bool:
        z, (lp, lq), (hp, hq) = k.rows[r][d], self._lo[r][d], self._hi[r][d]
        return lp << k.scale <= z * lq and z * hq <= hp << k.scale

    def violation(self, k: ExactK) -> Fraction:
        """How far K lies outside the box (0 if inside), in the max norm."""
        if self.holds(k):
            return Fraction(0)
        worst = Fraction(0)
        for kr, lr, hr in zip(k.fractions(), self.lo, self.hi, strict=True):
            for v, a, b in zip(kr, lr, hr, strict=True):
                worst = max(worst, a - v, v - b)
        return worst


def _clearly_outside(ks: Sequence[np.ndarray], lo: np.ndarray, hi: np.ndarray) -> bool:
    """Float says some K misses P by far more than any rounding error (no exact step needed
    to know that a repair is required; certification is always exact)."""
    scale = 1e-9 * (1.0 + np.abs(np.concatenate([lo.ravel(), hi.ravel()])).max())
    return any(float(np.max(np.maximum(lo - k, k - hi))) > scale for k in ks)


def _lipschitz_bound(ks: Sequence[ExactK], n: int) -> Fraction:
    """A rational L with L >= ||K'||_2 for every region (checked exactly for m = 1)."""
    best = Fraction(0)
    for k in ks:
        prime = np.array([row[:n] for row in k.floats()])
        sumsq = sum(v * v for row in k.rows for v in row[:n])  # ||K'||_F^2 = sumsq / 4^scale
        spectral = float(np.linalg.norm(prime, 2)) if prime.size else 0.0
        guess = math.nextafter(spectral * (1 + 1e-9), math.inf) if spectral else 0.0
        if sumsq and not guess:
            guess = math.nextafter(0.0, 1.0)
        exact = Fraction(guess)
        if len(k.rows) == 1:
            p, q = guess.as_integer_ratio()
            if (p * p) << (2 * k.scale) < sumsq * q * q:  # guess^2 < ||K'||_F^2
                frob2 = Fraction(sumsq, 1 << (2 * k.scale))
                while exact * exact < frob2:
                    exact *= Fraction(1 + 2**-40)
        best = max(best, exact)
    return best


@dataclass(frozen=True, eq=False)
class EntryResult:
    """The certificate entry of one network, and its new output layer if projected."""

    record: dict[str, Any]
    new_weight: np.ndarray | None = None
    new_bias: np.ndarray | None = None
    regions: int = 0


def _region_records(net: ReluNetwork, regions: Sequence[Region],
                    ks: list[ExactK] | None = None) -> tuple[list[dict[str, Any]], list[ExactK]]:
    """Certificate records of the regions; ``ks`` are their exact K when already known."""
    if ks is None:
        exact = IntegerNetwork(net)
        ks = [exact.output(r.pattern) for r in regions]
    records = [{"pattern": r.pattern, "witness": [rational(float(v)) for v in r.witness],
                "K": k.texts()} for r, k in zip(regions, ks, strict=True)]
    return records, ks


def _entry(q: int, p: int, status: str, records: list[dict[str, Any]], ks: Sequence[ExactK],
           n: int, objective: float | None, reason: str | None) -> dict[str, Any]:
    return {"q": q, "P": p, "status": status, "regions": records,
            "lipschitz": rational(_lipschitz_bound(ks, n)) if ks else "0/1",
            "projection_objective": objective, "reason": reason}


def certify_entry(net: ReluNetwork, q: int, p: int, q_lower: np.ndarray, q_upper: np.ndarray,
                  p_lower: np.ndarray, p_upper: np.ndarray, do_project: bool,
                  projection: str = "lp", timings: dict[str, float] | None = None) -> EntryResult:
    """Enumerate, check exactly, and (optionally) project one library entry; certified
    entries carry a split-tree completeness proof when one can be built.  ``projection``
    picks the backend that proposes the new output layer: ``"lp"`` (Prop. 2, HiGHS) or
    ``"qp"`` (Euclidean, cvxpy + Clarabel); the exact check is the same.

    ``timings``: seconds are added to its ``"enumerate"``, ``"project"`` (the backend's
    proposals), ``"certify"`` (the exact checks and the record, without the proposals)
    and ``"proof"`` (building and checking the split-tree proof) -- for benchmarks."""
    clock = time.perf_counter
    start = clock()
    tree: dict[str, Any] = {}
    regions = enumerate_regions(net, q_lower, q_upper, tree)
    enumerated = clock()
    spent = [0.0]

    def solve(*args: Any) -> Any:  # the backend, timed
        begin = clock()
        try:
            return projector(projection)(*args)
        finally:
            spent[0] += clock() - begin
    result = _certify(net, q, p, regions, q_lower, q_upper, p_lower, p_upper, do_project,
                      projection, solve if timings is not None else None)
    certified = clock()
    if result.record["status"] in ("certified", "projected-and-certified") and \
            2 * sum(net.hidden) + 8 <= MAX_DEPTH:  # the proof must stay readable JSON
        proof = build_proof(net, tree, q_lower, q_upper)
        if proof is not None and _proof_checks(net, proof, q_lower, q_upper, regions):
            result.record["proof"] = proof
    if timings is not None:
        for key, seconds in (("enumerate", enumerated - start), ("project", spent[0]),
                             ("certify", certified - enumerated - spent[0]),
                             ("proof", clock() - certified)):
            timings[key] = timings.get(key, 0.0) + seconds
    return result


def _proof_checks(net: ReluNetwork, proof: dict[str, Any], q_lower: np.ndarray,
                  q_upper: np.ndarray, regions: Sequence[Region]) -> bool:
    """Run the checker's own proof verifier on a fresh proof, so that a proof the checker
    would refuse is never shipped (the entry then falls back to z3, never to rejection)."""
    from nsverify.checker.entries import Box, Rejected
    from nsverify.checker.network import ExactNetwork
    from nsverify.checker.proof import check_proof

    box = Box([Fraction(float(v)) for v in q_lower], [Fraction(float(v)) for v in q_upper])
    exact = ExactNetwork(list(zip(net.weights, net.biases, strict=True)), net.inputs)
    try:
        check_proof(proof, exact, box, {r.pattern for r in regions})
    except Rejected:
        return False
    return True


def _certify(net: ReluNetwork, q: int, p: int, regions: Sequence[Region], q_lower: np.ndarray,
             q_upper: np.ndarray, p_lower: np.ndarray, p_upper: np.ndarray,
             do_project: bool, projection: str = "lp",
             solve: Callable[..., Any] | None = None) -> EntryResult:
    box = _Box(p_lower, p_upper)
    if do_project and _clearly_outside([r.K for r in regions], p_lower, p_upper):
        gaps = [float(np.max(np.maximum(p_lower - r.K, r.K - p_upper))) for r in regions]
        why = (f"{sum(g > 0 for g in gaps)} region(s) outside P by up to {max(gaps):.3e} "
               "(max norm, float)")
        return _projected(net, q, p, regions, box, p_lower, p_upper, why, projection, solve)
    records, ks = _region_records(net, regions)
    worst = max((box.violation(k) for k in ks), default=Fraction(0))
    if worst == 0:
        return EntryResult(_entry(q, p, "certified", records, ks, net.inputs, None, None),
                           regions=len(regions))
    outside = [r.pattern for r, k in zip(regions, ks, strict=True) if not box.holds(k)]
    why = f"{len(outside)} region(s) outside P by up to {float(worst):.3e} (max norm)"
    if not do_project:
        return EntryResult(_entry(q, p, "violates", records, ks, net.inputs, None, why),
                           regions=len(regions))
    return _projected(net, q, p, regions, box, p_lower, p_upper, why, projection, solve)


def _violated_weights(regions: Sequence[Region], ks: Sequence[ExactK],
                      box: _Box) -> set[tuple[int, int]]:
    """Output weights (r, j) feeding a K' entry that misses P."""
    n = regions[0].hidden_A.shape[1] if regions else 0
    found = set()
    for region, k in zip(regions, ks, strict=True):
        for r in range(len(k.rows)):
            for d in range(n):
                if not box.entry_holds(k, r, d):
                    found |= {(r, int(j)) for j in np.flatnonzero(region.hidden_A[:, d])}
    return found


def _pinned_plan(weight: np.ndarray, regions: Sequence[Region], ks: Sequence[ExactK],
                 box: _Box) -> list[tuple[float, set[tuple[int, int]]]]:
    """After a closed-box solution misses P by rounding: the weights it set to 0 are
    likely forced to 0 (a K' entry on a face at 0); pin them exactly and shrink the
    box again for the rest, then try pinning the weights behind the missed entries."""
    zeros = {(int(r), int(j)) for r, j in zip(*np.nonzero(weight == 0.0), strict=True)}
    plan = [(m, zeros) for m in MARGINS[:-1]] if zeros else []
    more = zeros | _violated_weights(regions, ks, box)
    if more != zeros:
        plan += [(m, more) for m in MARGINS]
    return plan


def projector(name: str) -> Any:
    """The projection backend ``"lp"`` or ``"qp"`` (same signature as ``project``)."""
    if name == "qp":
        from nsverify.verify.projection_qp import project_qp

        return project_qp
    if name != "lp":
        raise ValueError(f"unknown projection backend {name!r} (use 'lp' or 'qp')")
    return project


def _attempts(net: ReluNetwork, regions: Sequence[Region], box: _Box,
              p_lower: np.ndarray, p_upper: np.ndarray,
              projection: str = "lp",
              solve: Callable[..., Any] | None = None) -> tuple[Any, list[ExactK], str | None]:
    """Margins in turn, then the closed box with more and more weights pinned to 0.

    Returns the projection (None if none passes), the exact K of a passing one, and the
    last failure."""
    solve = solve or projector(projection)
    plan: list[tuple[float, set[tuple[int, int]]]] = [(m, set()) for m in MARGINS]
    last = None
    # A larger margin shrinks every box row's right-hand side (hi - m(hi - lo) and
    # -(lo + m(hi - lo)) are monotone in m, in float too) and changes nothing else, so
    # its LP's feasible set lies inside the smaller margin's: once the LP says
    # "infeasible" at a margin, it is at every larger one with the same pinned weights,
    # and those attempts (which would only `continue`) are not solved.
    infeasible: dict[frozenset[tuple[int, int]], float] = {}
    while plan:
        margin, zero = plan.pop(0)
        pinned = frozenset(zero)
        if projection == "lp" and margin >= infeasible.get(pinned, math.inf) and margin > 0:
            continue
        proj = solve(net, regions, p_lower, p_upper, margin, sorted(zero))
        if proj.status is LPStatus.INFEASIBLE:
            if margin == 0 and not zero:
                return proj, [], None
            infeasible[pinned] = min(margin, infeasible.get(pinned, math.inf))
            continue
        if proj.status is not LPStatus.OPTIMAL or proj.weight is None or proj.bias is None:
            last = f"projection {projection} status {proj.status.value} (margin {margin})"
            continue
        fixed = net.with_output_layer(proj.weight, proj.bias)
        floats = [proj.weight @ np.hstack([r.hidden_A, r.hidden_c[:, None]])
                  + np.hstack([np.zeros((len(proj.bias), r.hidden_A.shape[1])),
                               proj.bias[:, None]]) for r in regions]
        if _clearly_outside(floats, p_lower, p_upper):
            last = f"the projected layer (margin {margin}) misses P in floating point"
            continue
        exact = IntegerNetwork(fixed)
        ks = [exact.output(r.pattern) for r in regions]
        worst = max((box.violation(k) for k in ks), default=Fraction(0))
        if worst == 0:
            return proj, ks, None
        last = (f"the projected layer (margin {margin}, {len(zero)} weights pinned to 0) "
                f"still misses P by {float(worst):.3e} in exact arithmetic")
        if margin == 0 and not zero:
            plan = _pinned_plan(proj.weight, regions, ks, box) + plan
    return None, [], last


def _projected(net: ReluNetwork, q: int, p: int, regions: Sequence[Region], box: _Box,
               p_lower: np.ndarray, p_upper: np.ndarray, why: str,
               projection: str = "lp", solve: Callable[..., Any] | None = None) -> EntryResult:
    n = net.inputs
    proj, fixed_ks, failure = _attempts(net, regions, box, p_lower, p_upper, projection, solve)
    if proj is not None and proj.status is LPStatus.INFEASIBLE:
        records, ks = _region_records(net, regions)
        return EntryResult(_entry(q, p, "infeasible", records, ks, n, None,
                                  f"{why}; {proj.reason}"), regions=len(regions))
    if proj is None:
        records, ks = _region_records(net, regions)
        return EntryResult(_entry(q, p, "violates", records, ks, n, None, f"{why}; {failure}"),
                           regions=len(regions))
    fixed = net.with_output_layer(proj.weight, proj.bias)
    records, ks = _region_records(fixed, regions, fixed_ks)
    return EntryResult(_entry(q, p, "projected-and-certified", records, ks, n, proj.objective,
                              why), proj.weight, proj.bias, len(regions))


def certificate_bytes(entries: Iterable[dict[str, Any]], library_sha256: str,
                      grids_sha256: str, options: dict[str, Any]) -> bytes:
    """The canonical certificate: it binds the library and its grids, never a task."""
    doc = {"format": CERTIFICATE_FORMAT, "library_sha256": library_sha256,
           "grids_sha256": grids_sha256,
           "producer": {"version": __version__, "options": options,
                        "solver": "scipy.optimize.linprog (HiGHS)"},
           "entries": sorted(entries, key=lambda e: (e["q"], e["P"]))}
    return canonical_json(doc)


def write_certificate(path: str, entries: Iterable[dict[str, Any]], library_sha256: str,
                      grids_sha256: str, options: dict[str, Any]) -> None:
    write_atomic(path, certificate_bytes(entries, library_sha256, grids_sha256, options))
