"""The producer as it was before the integer and direct-HiGHS rewrite (commit 32e902d):
exact K, violations and Lipschitz bounds in Fractions, proofs by Fraction elimination,
projection LPs built row by row and solved by ``scipy.optimize.linprog`` -- kept verbatim
(merged into one module) as the reference that tests compare the producer against: the
certificate records and the repaired output layers must be the same bit for bit.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from fractions import Fraction
from itertools import combinations
from typing import Any

import numpy as np

from nsverify.artifacts.strict import MAX_DEPTH
from nsverify.nn.network import ReluNetwork
from nsverify.verify.regions import Region, enumerate_regions

__all__ = ["certify_entry"]


# ---- nsverify/verify/exact.py at 32e902d ----
Matrix = list[list[Fraction]]


def dyadic(values: np.ndarray) -> tuple[list[list[int]], int]:
    """Integers ``Z`` and an exponent ``s`` with ``values == Z / 2**s`` exactly."""
    rows = np.atleast_2d(np.asarray(values, dtype=np.float64))
    ratios = [[float(v).as_integer_ratio() for v in row] for row in rows]
    s = max((den.bit_length() - 1 for row in ratios for _, den in row), default=0)
    return [[num << (s - (den.bit_length() - 1)) for num, den in row] for row in ratios], s


def _matmul(w: list[list[int]], a: list[list[int]]) -> list[list[int]]:
    cols = list(zip(*a, strict=True)) if a else []
    return [[sum(x * y for x, y in zip(row, col, strict=True)) for col in cols] for row in w]


def _layer_maps(net: ReluNetwork, pattern: str) -> Iterator[tuple[list[list[int]], list[int], int]]:
    """For each layer, its pre-activation map ``(za x + zc) / 2**scale`` in integers, with
    the ReLUs of earlier layers set by ``pattern``."""
    n = net.inputs
    a = [[int(i == j) for j in range(n)] for i in range(n)]
    c = [0] * n
    scale, bit = 0, 0
    for w, b in zip(net.weights, net.biases, strict=True):
        wz, s = dyadic(w)
        (bz,), t = dyadic(b[None, :])
        new = max(scale + s, t)
        za = [[v << (new - scale - s) for v in row] for row in _matmul(wz, a)]
        zc = [(sum(x * y for x, y in zip(row, c, strict=True)) << (new - scale - s))
              + (bv << (new - t)) for row, bv in zip(wz, bz, strict=True)]
        yield za, zc, new
        if bit + len(wz) <= len(pattern):
            on = [pattern[bit + r] == "1" for r in range(len(wz))]
            a = [row if on[r] else [0] * n for r, row in enumerate(za)]
            c = [v if on[r] else 0 for r, v in enumerate(zc)]
        bit += len(wz)
        scale = new


def exact_K(net: ReluNetwork, pattern: str) -> Matrix:
    """``[K' | b']`` of ``net`` on the region with ``pattern``, exactly."""
    *_, (za, zc, scale) = _layer_maps(net, pattern)
    den = 1 << scale
    return [[Fraction(v, den) for v in row] + [Fraction(cv, den)]
            for row, cv in zip(za, zc, strict=True)]


def exact_preactivations(net: ReluNetwork, pattern: str) -> list[tuple[list[Fraction],
                                                                        Fraction]]:
    """Every hidden neuron's pre-activation ``a·x + c`` on ``pattern`` (exact).

    A neuron's pre-activation depends only on the bits of earlier layers, so a pattern
    padded with arbitrary bits after some layer gives the right maps up to that layer.
    """
    out: list[tuple[list[Fraction], Fraction]] = []
    for za, zc, scale in list(_layer_maps(net, pattern))[:-1]:
        den = 1 << scale
        out += [([Fraction(v, den) for v in row], Fraction(cv, den))
                for row, cv in zip(za, zc, strict=True)]
    return out


# ---- nsverify/verify/projection.py at 32e902d ----
MARGINS = (1e-6, 1e-4, 1e-2, 0.0)


class LPStatus(enum.Enum):
    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    UNBOUNDED = "unbounded"
    ITERATION_LIMIT = "iteration_limit"
    NUMERICAL = "numerical"
    SOLVER_ERROR = "solver_error"


_HIGHS_STATUS = {0: LPStatus.OPTIMAL, 1: LPStatus.ITERATION_LIMIT, 2: LPStatus.INFEASIBLE,
                 3: LPStatus.UNBOUNDED, 4: LPStatus.NUMERICAL}


@dataclass(frozen=True, eq=False)
class Projection:
    status: LPStatus
    weight: np.ndarray | None
    bias: np.ndarray | None
    objective: float | None
    margin: float
    reason: str | None = None


@dataclass(frozen=True)
class _Layout:
    m: int
    h: int

    @property
    def size(self) -> int:
        return 2 * self.m * self.h + 2 * self.m + 1

    def w(self, r: int, j: int) -> int:
        return r * self.h + j

    def b(self, r: int) -> int:
        return self.m * self.h + r

    def s(self, r: int, j: int) -> int:
        return self.m * self.h + self.m + r * self.h + j

    def v(self, r: int) -> int:
        return 2 * self.m * self.h + self.m + r

    @property
    def t(self) -> int:
        return self.size - 1


def _abs_rows(lay: _Layout, w: np.ndarray, b: np.ndarray) -> tuple[list[np.ndarray], list[float]]:
    rows, rhs = [], []
    for r in range(lay.m):
        for j in range(lay.h):
            for sign in (1.0, -1.0):
                row = np.zeros(lay.size)
                row[lay.w(r, j)], row[lay.s(r, j)] = sign, -1.0
                rows.append(row)
                rhs.append(sign * w[r, j])
        for sign in (1.0, -1.0):
            row = np.zeros(lay.size)
            row[lay.b(r)], row[lay.v(r)] = sign, -1.0
            rows.append(row)
            rhs.append(sign * b[r])
    return rows, rhs


def _vertex_rows(lay: _Layout, regions: Sequence[Region]) -> tuple[list[np.ndarray], list[float]]:
    hs = np.unique(np.vstack([r.hidden(r.vertices) for r in regions]).round(15), axis=0)
    rows = []
    for h in hs:
        row = np.zeros(lay.size)
        for r in range(lay.m):
            row[[lay.s(r, j) for j in range(lay.h)]] = h
            row[lay.v(r)] = 1.0
        row[lay.t] = -1.0
        rows.append(row)
    return rows, [0.0] * len(rows)


def _entry_coefficients(lay: _Layout, region: Region, r: int, d: int, n: int) -> np.ndarray:
    """Coefficients of K̂_i[r, d] in the LP variables."""
    row = np.zeros(lay.size)
    idx = [lay.w(r, j) for j in range(lay.h)]
    if d < n:
        row[idx] = region.hidden_A[:, d]
    else:
        row[idx] = region.hidden_c
        row[lay.b(r)] = 1.0
    return row


def _box_rows(lay: _Layout, regions: Sequence[Region], lo: np.ndarray, hi: np.ndarray,
              margin: float, pinned: Sequence[int]) -> tuple[list[np.ndarray], list[float],
                                                             str | None]:
    n = lo.shape[1] - 1
    pad = margin * (hi - lo)
    rows, rhs = [], []
    for region in regions:
        for r in range(lay.m):
            for d in range(n + 1):
                coef = _entry_coefficients(lay, region, r, d, n)
                coef[list(pinned)] = 0.0
                if not np.any(coef):
                    if not lo[r, d] <= 0.0 <= hi[r, d]:
                        return [], [], (f"region {region.pattern} has K[{r}][{d}] = 0 whatever "
                                        f"the output layer, outside [{lo[r, d]}, {hi[r, d]}]")
                    continue
                rows += [coef, -coef]
                rhs += [hi[r, d] - pad[r, d], -(lo[r, d] + pad[r, d])]
    return rows, rhs, None


def _solve(a_ub: np.ndarray, b_ub: np.ndarray, size: int,
           zero: Sequence[int] = ()) -> tuple[LPStatus, np.ndarray | None]:
    from scipy.optimize import linprog

    cost = np.zeros(size)
    cost[-1] = 1.0
    bounds: list[tuple[float | None, float | None]] = [(None, None)] * size
    for k in zero:
        bounds[k] = (0.0, 0.0)
    try:
        res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs",
                      options={"primal_feasibility_tolerance": 1e-10,
                               "dual_feasibility_tolerance": 1e-10})
    except (ValueError, RuntimeError):
        return LPStatus.SOLVER_ERROR, None
    status = _HIGHS_STATUS.get(res.status, LPStatus.SOLVER_ERROR)
    return status, (res.x if status is LPStatus.OPTIMAL else None)


def _infeasible_regions(net: ReluNetwork, regions: Sequence[Region], lo: np.ndarray,
                        hi: np.ndarray) -> str:
    alone = [r.pattern for r in regions
             if _attempt(net, [r], lo, hi, 0.0).status is LPStatus.INFEASIBLE]
    if alone:
        return f"infeasible: no output layer puts region(s) {alone} inside P"
    return f"infeasible: no output layer puts all {len(regions)} regions inside P together"


def _attempt(net: ReluNetwork, regions: Sequence[Region], lo: np.ndarray, hi: np.ndarray,
             margin: float, zero: Sequence[tuple[int, int]] = ()) -> Projection:
    w, b = net.weights[-1], net.biases[-1]
    lay = _Layout(w.shape[0], w.shape[1])
    fixed = [lay.w(r, j) for r, j in zero]
    box, box_rhs, constant_violation = _box_rows(lay, regions, lo, hi, margin, fixed)
    if constant_violation:
        return Projection(LPStatus.INFEASIBLE, None, None, None, margin, constant_violation)
    rows, rhs = _abs_rows(lay, w, b)
    vrows, vrhs = _vertex_rows(lay, regions)
    status, x = _solve(np.array(rows + vrows + box), np.array(rhs + vrhs + box_rhs), lay.size,
                       fixed)
    if x is None:
        return Projection(status, None, None, None, margin, f"LP status {status.value}")
    weight = x[: lay.m * lay.h].reshape(lay.m, lay.h)
    bias = x[lay.m * lay.h: lay.m * lay.h + lay.m]
    return Projection(status, weight, bias, float(x[lay.t]), margin)


def _snap(weight: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Exact zeros for entries the LP drove to (numerically) zero."""
    tiny = 1e-12 * max(1.0, float(np.abs(reference).max()))
    return np.where(np.abs(weight) <= tiny, 0.0, weight)


def project(net: ReluNetwork, regions: Sequence[Region], lo: np.ndarray,
            hi: np.ndarray, margin: float = MARGINS[0],
            zero: Sequence[tuple[int, int]] = ()) -> Projection:
    """Project the output layer of ``net`` so that every region's K lies in [lo, hi]
    shrunk by ``margin`` (relative to each side of the box; 0 = the closed box).

    ``zero`` lists output weights ``(r, j)`` forced to be exactly 0: where the feasible
    layers all put some K entry on a face of P (a lower-dimensional feasible set), a
    float solution generally misses the face by rounding, while zero weights hit it
    exactly when the face is at 0 (as it is for partitions that split K at 0).
    """
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    result = _attempt(net, regions, lo, hi, margin, zero)
    if result.status is LPStatus.INFEASIBLE and margin == 0.0:
        reason = result.reason if result.reason and "whatever" in result.reason else \
            _infeasible_regions(net, regions, lo, hi)
        return Projection(LPStatus.INFEASIBLE, None, None, None, 0.0, reason)
    if result.status is not LPStatus.OPTIMAL or result.weight is None:
        return result
    weight = _snap(result.weight, net.weights[-1]) if margin == 0.0 else result.weight
    return Projection(LPStatus.OPTIMAL, weight, result.bias, result.objective, margin)


# ---- nsverify/verify/proof.py at 32e902d ----
Affine = tuple[list[Fraction], Fraction]


def _row(cid: int, n: int, lower: list[Fraction], upper: list[Fraction], pre: list[Affine],
         bits: str) -> tuple[list[Fraction], Fraction]:
    """Constraint ``A·x <= b`` for a constraint id on the current path."""
    if cid < 2 * n:
        d = cid // 2
        unit = [Fraction(int(i == d)) for i in range(n)]
        if cid % 2 == 0:
            return [-v for v in unit], -lower[d]
        return unit, upper[d]
    k = cid - 2 * n
    a, c = pre[k]
    if bits[k] == "1":
        return [-v for v in a], c
    return list(a), -c


def _solve_exact(columns: list[list[Fraction]], rhs: list[Fraction]) -> list[Fraction] | None:
    """Solve M λ = rhs where M has the given columns (square), exactly; None if singular."""
    n = len(rhs)
    m = [[columns[j][i] for j in range(n)] + [rhs[i]] for i in range(n)]
    for col in range(n):
        pivot = next((r for r in range(col, n) if m[r][col] != 0), None)
        if pivot is None:
            return None
        m[col], m[pivot] = m[pivot], m[col]
        for r in range(n):
            if r != col and m[r][col] != 0:
                f = m[r][col] / m[col][col]
                m[r] = [x - f * y for x, y in zip(m[r], m[col], strict=True)]
    return [m[i][n] / m[i][i] for i in range(n)]


def _farkas(sign: int, g: Affine, node: dict[str, Any], n: int, rows: Any) -> list[
        list[Any]] | None:
    a, c = g
    target = [-sign * v for v in a]
    if not any(target):
        return [] if sign * c >= 0 else None
    values = sign * np.asarray(node["values"])
    for v in np.argsort(values)[:6]:
        tight = sorted(node["tight"][int(v)])
        for subset in combinations(tight, n):
            cons = [rows(cid) for cid in subset]
            lam = _solve_exact([row for row, _ in cons], target)
            if lam is None or any(x < 0 for x in lam):
                continue
            if sign * c - sum((x * b for x, (_, b) in zip(lam, cons, strict=True)),
                              Fraction(0)) >= 0:
                return [[cid, f"{x.numerator}/{x.denominator}"]
                        for cid, x in zip(subset, lam, strict=True) if x]
    return None


def build_proof(net: ReluNetwork, tree: dict[str, Any], lower: np.ndarray,
                upper: np.ndarray) -> dict[str, Any] | None:
    """The JSON proof tree for a recorded enumeration, or None if a fix has no certificate."""
    n = net.inputs
    lo = [Fraction(float(v)) for v in lower]
    hi = [Fraction(float(v)) for v in upper]
    hidden = sum(net.hidden)
    cache: dict[str, list[Affine]] = {}

    def pre_for(bits: str) -> list[Affine]:
        key = bits.ljust(hidden, "0")
        if key not in cache:
            cache[key] = exact_preactivations(net, key)
        return cache[key]

    def walk(node: dict[str, Any], bits: str) -> dict[str, Any] | None:
        if "leaf" in node:
            return {"leaf": node["leaf"]}
        if "split" in node:
            one, zero = (walk(child, bits + b) for child, b in zip(node["split"], "10",
                                                                   strict=True))
            return None if one is None or zero is None else {"split": [one, zero]}
        pre = pre_for(bits)
        bit = node["fix"]
        lam = _farkas(1 if bit == "1" else -1, pre[len(bits)], node, n,
                      lambda cid: _row(cid, n, lo, hi, pre, bits))
        if lam is None:
            return None
        rest = walk(node["then"], bits + bit)
        return None if rest is None else {"fix": bit, "farkas": lam, "then": rest}

    return walk(tree, "")


# ---- nsverify/verify/certify.py at 32e902d ----

CERTIFICATE_FORMAT = "nsverify-certificate/1"


def rational(value: Fraction | float | int) -> str:
    """The "p/q" spelling of an exact rational (floats convert exactly).

    >>> rational(0.5), rational(-3)
    ('1/2', '-3/1')
    """
    f = Fraction(value)
    return f"{f.numerator}/{f.denominator}"


def _exact(a: np.ndarray) -> Matrix:
    return [[Fraction(float(v)) for v in row] for row in np.atleast_2d(a)]


def _violation(k: Matrix, lo: Matrix, hi: Matrix) -> Fraction:
    """How far K lies outside [lo, hi] (0 if inside), in the max norm."""
    worst = Fraction(0)
    for kr, lr, hr in zip(k, lo, hi, strict=True):
        for v, a, b in zip(kr, lr, hr, strict=True):
            worst = max(worst, a - v, v - b)
    return worst


def _clearly_outside(ks: Sequence[np.ndarray], lo: np.ndarray, hi: np.ndarray) -> bool:
    """Float says some K misses P by far more than any rounding error (no exact step needed
    to know that a repair is required; certification is always exact)."""
    scale = 1e-9 * (1.0 + np.abs(np.concatenate([lo.ravel(), hi.ravel()])).max())
    return any(float(np.max(np.maximum(lo - k, k - hi))) > scale for k in ks)


def _lipschitz_bound(ks: Sequence[Matrix], n: int) -> Fraction:
    """A rational L with L >= ||K'||_2 for every region (checked exactly for m = 1)."""
    best = Fraction(0)
    for k in ks:
        prime = np.array([[float(v) for v in row[:n]] for row in k])
        frob2 = sum((v * v for row in k for v in row[:n]), Fraction(0))
        spectral = float(np.linalg.norm(prime, 2)) if prime.size else 0.0
        guess = Fraction(math.nextafter(spectral * (1 + 1e-9), math.inf)) if spectral else \
            Fraction(0)
        if frob2 and not guess:
            guess = Fraction(math.nextafter(0.0, 1.0))
        if len(k) == 1:
            while guess * guess < frob2:
                guess *= Fraction(1 + 2**-40)
        best = max(best, guess)
    return best


@dataclass(frozen=True, eq=False)
class EntryResult:
    """The certificate entry of one network, and its new output layer if projected."""

    record: dict[str, Any]
    new_weight: np.ndarray | None = None
    new_bias: np.ndarray | None = None
    regions: int = 0


def _region_records(net: ReluNetwork, regions: Sequence[Region],
                    ks: list[Matrix] | None = None) -> tuple[list[dict[str, Any]], list[Matrix]]:
    """Certificate records of the regions; ``ks`` are their exact K when already known."""
    if ks is None:
        ks = [exact_K(net, r.pattern) for r in regions]
    records = [{"pattern": r.pattern, "witness": [rational(float(v)) for v in r.witness],
                "K": [[rational(v) for v in row] for row in k]} for r, k in zip(regions, ks,
                                                                                 strict=True)]
    return records, ks


def _entry(q: int, p: int, status: str, records: list[dict[str, Any]], ks: Sequence[Matrix],
           n: int, objective: float | None, reason: str | None) -> dict[str, Any]:
    return {"q": q, "P": p, "status": status, "regions": records,
            "lipschitz": rational(_lipschitz_bound(ks, n)) if ks else "0/1",
            "projection_objective": objective, "reason": reason}


def certify_entry(net: ReluNetwork, q: int, p: int, q_lower: np.ndarray, q_upper: np.ndarray,
                  p_lower: np.ndarray, p_upper: np.ndarray, do_project: bool,
                  projection: str = "lp") -> EntryResult:
    """Enumerate, check exactly, and (optionally) project one library entry; certified
    entries carry a split-tree completeness proof when one can be built.  ``projection``
    picks the backend that proposes the new output layer: ``"lp"`` (Prop. 2, HiGHS) or
    ``"qp"`` (Euclidean, cvxpy + Clarabel); the exact check is the same."""
    tree: dict[str, Any] = {}
    regions = enumerate_regions(net, q_lower, q_upper, tree)
    result = _certify(net, q, p, regions, q_lower, q_upper, p_lower, p_upper, do_project,
                      projection)
    if result.record["status"] in ("certified", "projected-and-certified") and \
            2 * sum(net.hidden) + 8 <= MAX_DEPTH:  # the proof must stay readable JSON
        proof = build_proof(net, tree, q_lower, q_upper)
        if proof is not None and _proof_checks(net, proof, q_lower, q_upper, regions):
            result.record["proof"] = proof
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
             do_project: bool, projection: str = "lp") -> EntryResult:
    lo, hi = _exact(p_lower), _exact(p_upper)
    if do_project and _clearly_outside([r.K for r in regions], p_lower, p_upper):
        gaps = [float(np.max(np.maximum(p_lower - r.K, r.K - p_upper))) for r in regions]
        why = (f"{sum(g > 0 for g in gaps)} region(s) outside P by up to {max(gaps):.3e} "
               "(max norm, float)")
        return _projected(net, q, p, regions, lo, hi, p_lower, p_upper, why, projection)
    records, ks = _region_records(net, regions)
    worst = max((_violation(k, lo, hi) for k in ks), default=Fraction(0))
    if worst == 0:
        return EntryResult(_entry(q, p, "certified", records, ks, net.inputs, None, None),
                           regions=len(regions))
    outside = [r.pattern for r, k in zip(regions, ks, strict=True) if _violation(k, lo, hi) > 0]
    why = f"{len(outside)} region(s) outside P by up to {float(worst):.3e} (max norm)"
    if not do_project:
        return EntryResult(_entry(q, p, "violates", records, ks, net.inputs, None, why),
                           regions=len(regions))
    return _projected(net, q, p, regions, lo, hi, p_lower, p_upper, why, projection)


def _violated_weights(regions: Sequence[Region], ks: Sequence[Matrix], lo: Matrix,
                      hi: Matrix) -> set[tuple[int, int]]:
    """Output weights (r, j) feeding a K' entry that misses P."""
    n = regions[0].hidden_A.shape[1] if regions else 0
    found = set()
    for region, k in zip(regions, ks, strict=True):
        for r, row in enumerate(k):
            for d in range(n):
                if not lo[r][d] <= row[d] <= hi[r][d]:
                    found |= {(r, int(j)) for j in np.flatnonzero(region.hidden_A[:, d])}
    return found


def _pinned_plan(weight: np.ndarray, regions: Sequence[Region], ks: Sequence[Matrix],
                 lo: Matrix, hi: Matrix) -> list[tuple[float, set[tuple[int, int]]]]:
    """After a closed-box solution misses P by rounding: the weights it set to 0 are
    likely forced to 0 (a K' entry on a face at 0); pin them exactly and shrink the
    box again for the rest, then try pinning the weights behind the missed entries."""
    zeros = {(int(r), int(j)) for r, j in zip(*np.nonzero(weight == 0.0), strict=True)}
    plan = [(m, zeros) for m in MARGINS[:-1]] if zeros else []
    more = zeros | _violated_weights(regions, ks, lo, hi)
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


def _attempts(net: ReluNetwork, regions: Sequence[Region], lo: Matrix, hi: Matrix,
              p_lower: np.ndarray, p_upper: np.ndarray,
              projection: str = "lp") -> tuple[Any, list[Matrix], str | None]:
    """Margins in turn, then the closed box with more and more weights pinned to 0.

    Returns the projection (None if none passes), the exact K of a passing one, and the
    last failure."""
    solve = projector(projection)
    plan: list[tuple[float, set[tuple[int, int]]]] = [(m, set()) for m in MARGINS]
    last = None
    while plan:
        margin, zero = plan.pop(0)
        proj = solve(net, regions, p_lower, p_upper, margin, sorted(zero))
        if proj.status is LPStatus.INFEASIBLE:
            if margin == 0 and not zero:
                return proj, [], None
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
        ks = [exact_K(fixed, r.pattern) for r in regions]
        worst = max((_violation(k, lo, hi) for k in ks), default=Fraction(0))
        if worst == 0:
            return proj, ks, None
        last = (f"the projected layer (margin {margin}, {len(zero)} weights pinned to 0) "
                f"still misses P by {float(worst):.3e} in exact arithmetic")
        if margin == 0 and not zero:
            plan = _pinned_plan(proj.weight, regions, ks, lo, hi) + plan
    return None, [], last


def _projected(net: ReluNetwork, q: int, p: int, regions: Sequence[Region], lo: Matrix,
               hi: Matrix, p_lower: np.ndarray, p_upper: np.ndarray, why: str,
               projection: str = "lp") -> EntryResult:
    n = net.inputs
    proj, fixed_ks, failure = _attempts(net, regions, lo, hi, p_lower, p_upper, projection)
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
