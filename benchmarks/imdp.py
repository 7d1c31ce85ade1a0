"""IMDP benchmark (issue 21): the 2-D robot at 40 x 40 cells and 20 x 20 input partitions.

x' = x + 10 u + N(0, 0.75 I), X = [-10, 10]^2, reach [5, 7]^2 avoid [-2, 2]^2 ("!obs U
goal"), H = 10; controller rows [K' | b'] with K' in [-1e-9, 1e-9] (one cell) and b' in
20 cells per input; a library of constant networks (one hidden ReLU, output weights 0,
output bias the partition's centre) on every (cell, partition): 640,000 actions.

Side by side, in one process:

* nsverify's producer (:mod:`nsverify.imdp`): rows from the certificate document, the
  per-axis interval tables and the automata (build), then ``robust_plan`` (solve);
* a plain vectorised numpy joint-interval IMDP of the same construction written here
  (:class:`Plain`): per row and axis the transition intervals (no deduplication), per
  target cell the product of the per-axis bounds, one sink of value 0 for everything
  outside X (the sum of the joint entries with an index outside X), the greedy
  O-minimisation over the joint entries sorted by value (no nesting);
* the trusted checker's re-derivation (``check_imdp`` on the robust policy, the
  producer's values as claims).

The library: ``check-library`` on 640,000 networks would take far longer than the
IMDP itself, so the 400 networks (one per partition) are certified on cell 0 by
``check-library`` and re-verified by the trusted certificate checker (timed and
reported); the certificate document of the 640,000 pairs repeats each network's
certified regions on every cell.  That is exact: the network is constant, so its one
region's map K = [0 0 | c] is the same on every cell (the IMDP checker re-derives the
mean boxes from these K claims).

Run:  python benchmarks/imdp.py [--repeats 3] [--cells 40] [--parts 20]
"""

from __future__ import annotations

import os

THREADS = "2"  # set before numpy loads: both implementations run on the same 2 cores
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_name] = THREADS

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from scipy.special import ndtr  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))

from harness import emit, ratio  # noqa: E402

TAU = 2.0 ** -30  # RUNTIME_TOLERANCE: the mean box is widened by τ Σ|B| = 10 τ
CHUNK = 2048  # rows per block of the plain solver (about 26 MB per joint array)
SPEC = """name = "robot2d-{cells}x{cells}-{parts}x{parts}"
[state_space]
lower = [-10.0, -10.0]
upper = [10.0, 10.0]
cells = [{cells}, {cells}]
[controller_space]
lower = [[-1e-9, -1e-9, -1.0], [-1e-9, -1e-9, -1.0]]
upper = [[1e-9, 1e-9, 1.0], [1e-9, 1e-9, 1.0]]
cells = [[1, 1, {parts}], [1, 1, {parts}]]
[dynamics]
model = "integrator"
params = {{ B = [[10.0, 0.0], [0.0, 10.0]] }}
noise_std = [0.8660254037844386, 0.8660254037844386]
[propositions]
goal = [{{ lower = [5.0, 5.0], upper = [7.0, 7.0] }}]
obs = [{{ lower = [-2.0, -2.0], upper = [2.0, 2.0] }}]
[task]
formula = "!obs U goal"
horizon = 10
initial = [{{ lower = [-10.0, -10.0], upper = [10.0, 10.0] }}]
probability = 0.5
"""
# IntervalMDP.jl / IntervalMDPAbstractions.jl: what the anchor is (see the notes).
ANCHOR_CONFIG = ("Zinoex/IntervalMDPAbstractions.jl examples/compare_imdp_approaches.jl "
                 "(robot_2d_reachavoid: state_split (40, 40), input_split (21, 21)) and "
                 "examples/systems/robot_2d.jl (time_horizon 10, sparse "
                 "OrthogonalIMDPTarget, w_variance 0.75, B = 10 I)")
ANCHOR_PAPER = ("F. B. Mathiesen, S. Haesaert, L. Laurenti, 'Scalable control synthesis for "
                "stochastic systems via structural IMDP abstractions', HSCC 2025, "
                "arXiv:2411.11803")


# ------------------------------------------------------------------ the library


@dataclass(frozen=True, eq=False)
class Library:
    """The certificate document of every pair, its pairs, and the cell-0 check."""

    doc: dict[str, Any]
    pairs: dict[int, list[int]]
    entries_checked: int
    seconds_check: float


def build_library(folder: Path, spec: Path, task: Any) -> Library:
    """One constant network per partition on cell 0, certified by ``check-library`` and
    re-verified by the trusted checker; its regions repeated on every cell."""
    from nsverify.checker import check_certificate
    from nsverify.cli import main
    from nsverify.nn import constant_library, save_library

    ctrl, grid = task.controller_grid, task.state_grid
    m = ctrl.n_partitions
    pairs, nets = constant_library(grid, ctrl, (1,), [(0, p) for p in range(m)])
    save_library(folder / "raw", grid, ctrl, pairs, nets, task.sha256)
    lib = folder / "raw"
    if main(["check-library", str(lib), "--spec", str(spec), "--workers", "2"]) != 0:
        raise SystemExit("check-library did not certify the constant networks")
    start = time.perf_counter()
    report = check_certificate(lib / "certificate.json", lib, spec)
    seconds = time.perf_counter() - start
    if not report.verified:
        raise SystemExit(f"the trusted checker rejected the cell-0 library: "
                         f"{report.failures()[:3]}")
    import json

    cell0 = json.loads((lib / "certificate.json").read_text())["entries"]
    regions = {e["P"]: e["regions"] for e in cell0}
    doc = {"entries": [{"q": q, "P": p, "status": "certified", "regions": regions[p]}
                       for q in range(grid.n_cells) for p in range(m)]}
    return Library(doc, {q: list(range(m)) for q in range(grid.n_cells)}, len(cell0),
                   seconds)


# ------------------------------------------------------------------ nsverify


@dataclass(frozen=True, eq=False)
class Ours:
    imdp: Any
    bounds: Any
    lower: np.ndarray  # free cells
    upper: np.ndarray
    build: float
    solve: float


def ours(task: Any, library: Library, progress: Callable[[int], None] | None = None) -> Ours:
    from nsverify.imdp import build_imdp, certificate_rows, initial_bounds, robust_plan

    start = time.perf_counter()
    imdp = build_imdp(task, certificate_rows(task, library.doc, library.pairs))
    built = time.perf_counter()
    bounds = robust_plan(imdp, progress)
    solved = time.perf_counter()
    lower, upper = initial_bounds(imdp, bounds, free_cells(task))
    return Ours(imdp, bounds, lower, upper, built - start, solved - built)


def free_cells(task: Any) -> np.ndarray:
    """The cells outside goal and obstacle (sound labels; the regions are aligned)."""
    q = np.arange(task.state_grid.n_cells)
    return q[[not task.labelling.letter(c) for c in q]]


# ------------------------------------------------------------------ the plain IMDP


def _axis_rows(edges: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """[R, c + 2] per-row intervals on one axis: each cell (min at an end of [lo, hi],
    max at the clipped centre), then below X and above X (monotone in the mean)."""
    c = len(edges) - 1
    low, high = np.empty((len(lo), c + 2)), np.empty((len(lo), c + 2))
    centre = (edges[:-1] + edges[1:]) / 2
    for start in range(0, len(lo), 1 << 15):
        part = slice(start, start + (1 << 15))
        a, b = lo[part, None], hi[part, None]
        at_a = np.diff(ndtr((edges[None, :] - a) / sigma), axis=1)
        at_b = np.diff(ndtr((edges[None, :] - b) / sigma), axis=1)
        mid = np.clip(centre[None, :], a, b)
        top = ndtr((edges[None, 1:] - mid) / sigma) - ndtr((edges[None, :-1] - mid) / sigma)
        low[part, :c] = np.minimum(at_a, at_b)
        high[part, :c] = np.maximum(np.maximum(at_a, at_b), top)
        low[part, c] = ndtr((edges[0] - b[:, 0]) / sigma)
        high[part, c] = ndtr((edges[0] - a[:, 0]) / sigma)
        low[part, c + 1] = ndtr((a[:, 0] - edges[-1]) / sigma)
        high[part, c + 1] = ndtr((b[:, 0] - edges[-1]) / sigma)
    return low, high


def _closed_form(delta: np.ndarray, low: np.ndarray, high: np.ndarray,
                 optimistic: bool) -> np.ndarray:
    """``Σ_j Δ_j mass_j`` per row, entries sorted by value along the last axis:
    ``mass_j = max(L_{>=j}, 1 - U_{<j})`` (O-min) or ``min(U_{>=j}, 1 - L_{<j})`` (O-max),
    from the inclusive prefix sums (``L_{>=j} = ΣL - L_{<=j} + l_j``).  ``low`` and
    ``high`` are overwritten."""
    total_low, total_high = low.sum(axis=1, keepdims=True), high.sum(axis=1, keepdims=True)
    inc_low, inc_high = np.cumsum(low, axis=1), np.cumsum(high, axis=1)
    if optimistic:  # U_{>=j} = ΣU - U_{<=j} + u_j ; 1 - L_{<j} = 1 - L_{<=j} + l_j
        high += total_high - inc_high
        low += 1.0 - inc_low
        mass = np.minimum(high, low, out=high)
    else:  # L_{>=j} ; 1 - U_{<j}
        low += total_low - inc_low
        high += 1.0 - inc_high
        mass = np.maximum(low, high, out=low)
    np.clip(mass, 0.0, 1.0, out=mass)
    mass *= delta
    return mass.sum(axis=1)  # type: ignore[no-any-return]


class Plain:
    """The standard joint-interval IMDP of the robot with constant inputs, in numpy.

    Rows r = q M + p; per row and axis the intervals of its mean box (no deduplication:
    every row computes its own); the joint interval of target cell (i, j) is
    ``[l0_i l1_j, u0_i u1_j]``; the sink (value 0) takes the sum of the joint entries
    with an index outside X.  Storing the joint rows would take 2 x 640,000 x 1,601 x
    8 B = 16 GB, so every Bellman step forms them block by block from the per-axis
    factors.  The values are the same for every row of a step, so they are sorted once
    per step (sorting each row's copy would only repeat the same permutation)."""

    def __init__(self, task: Any) -> None:
        grid, ctrl = task.state_grid, task.controller_grid
        self.cells, self.m, self.horizon = grid.cells, ctrl.n_partitions, task.horizon
        n = grid.n_cells
        b = ctrl.all_centers()[:, :, -1]  # [M, 2]: the constant input of each partition
        xl, xu = grid.cell_bounds(np.arange(n))
        q = np.repeat(np.arange(n), self.m)
        p = np.tile(np.arange(self.m), n)
        self.axes = []
        for d in range(2):
            lo = xl[q, d] + 10.0 * b[p, d] - 10.0 * TAU
            hi = xu[q, d] + 10.0 * b[p, d] + 10.0 * TAU
            self.axes.append(_axis_rows(grid.edges[d], lo, hi,
                                        float(task.dynamics.noise_std[d])))
        sound = [task.labelling.letter(c) for c in range(n)]
        dual = [task.dual_labelling.letter(c) for c in range(n)]
        self.goal = np.array(["goal" in x for x in sound])
        self.obs = np.array(["obs" in x and "goal" not in x for x in sound])
        self.maybe_goal = np.array(["goal" in x for x in dual])  # the dual labels (§5)

    def _joint(self, rows: slice | np.ndarray, side: int) -> np.ndarray:
        """[r, N + 1]: the joint bounds (side 0 lower, 1 upper) of the rows, cells in C
        order, then the sink."""
        a, b = self.axes[0][side][rows], self.axes[1][side][rows]
        c0, c1 = self.cells
        inside = (a[:, :c0, None] * b[:, None, :c1]).reshape(len(a), -1)
        sink = a.sum(axis=1) * b.sum(axis=1) - a[:, :c0].sum(axis=1) * b[:, :c1].sum(axis=1)
        return np.concatenate([inside, np.maximum(sink, 0.0)[:, None]], axis=1)

    def _values(self, rows: slice | np.ndarray, w: np.ndarray, optimistic: bool) -> np.ndarray:
        """O-min (O-max) per row of the successor values w [N] (the sink: 0)."""
        entries = np.r_[w, 0.0]
        order = np.argsort(entries, kind="stable")
        delta = np.diff(entries[order], prepend=0.0)
        return _closed_form(delta[None, :], self._joint(rows, 0)[:, order],
                            self._joint(rows, 1)[:, order], optimistic)

    def _fixed(self, value: np.ndarray) -> np.ndarray:
        """Lower bound: 1 where the sound labels accept, 0 where the runtime stops."""
        return np.where(self.goal, 1.0, np.where(self.obs, 0.0, value))

    def _fixed_upper(self, value: np.ndarray) -> np.ndarray:
        """Upper bound: 1 where the dual labels may accept; else 0 where the runtime
        stops (its automaton, on the sound labels, dies or accepts)."""
        return np.where(self.maybe_goal, 1.0, np.where(self.obs | self.goal, 0.0, value))

    def robust(self, progress: Callable[[int], None] | None = None) -> tuple[
            np.ndarray, np.ndarray]:
        """Lower values V_0 [N] and the policy [H, N] (max of the lower bound, lowest
        partition on ties)."""
        n = int(np.prod(self.cells))
        value = self._fixed(np.zeros(n))
        policy = np.zeros((self.horizon, n), dtype=np.int64)
        cells_per = max(1, CHUNK // self.m)
        for k in range(self.horizon - 1, -1, -1):
            new = np.zeros(n)
            for q0 in range(0, n, cells_per):
                q1 = min(n, q0 + cells_per)
                rows = slice(q0 * self.m, q1 * self.m)
                v = self._values(rows, value, False).reshape(q1 - q0, self.m)
                policy[k, q0:q1] = np.argmax(v, axis=1)
                new[q0:q1] = v.max(axis=1)
            value = self._fixed(new)
            if progress is not None:
                progress(1)
        return value, policy

    def upper(self, policy: np.ndarray) -> np.ndarray:
        """Upper values U_0 [N] of a fixed policy [H, N] (O-maximisation)."""
        n = int(np.prod(self.cells))
        value = self._fixed_upper(np.zeros(n))
        for k in range(self.horizon - 1, -1, -1):
            rows = np.arange(n) * self.m + policy[k]
            value = self._fixed_upper(np.concatenate([
                self._values(rows[i:i + CHUNK], value, True) for i in range(0, n, CHUNK)]))
        return value


@dataclass(frozen=True, eq=False)
class PlainResult:
    lower: np.ndarray  # free cells
    upper: np.ndarray
    build: float
    solve: float


def plain(task: Any, progress: Callable[[int], None] | None = None) -> PlainResult:
    start = time.perf_counter()
    imdp = Plain(task)
    built = time.perf_counter()
    lower, policy = imdp.robust(progress)
    upper = imdp.upper(policy)
    solved = time.perf_counter()
    free = free_cells(task)
    low, high = closed_cells(task, lower, upper, free)
    return PlainResult(low, high, built - start, solved - built)


def closed_cells(task: Any, lower: np.ndarray, upper: np.ndarray, cells: np.ndarray) -> tuple[
        np.ndarray, np.ndarray]:
    """Per-cell values [N] made bounds for every point of each closed cell of ``cells``:
    the least (largest) over the cells its box meets (``StateGrid.closed_cells``: a point
    on an upper face starts in the next cell) -- the rule of ``initial_bounds`` and of the
    checker."""
    meets = [task.state_grid.closed_cells(q) for q in cells.tolist()]
    return (np.array([lower[m].min() for m in meets]),
            np.array([upper[m].max() for m in meets]))


# ------------------------------------------------------------------ the checker


@dataclass(frozen=True, eq=False)
class Checked:
    report: Any
    seconds: float


def checker(task: Any, spec: Path, library: Library, result: Ours) -> Checked:
    """``check_imdp`` of the robust policy with the producer's values as claims (what
    :func:`nsverify.commands.proved.prove` runs)."""
    from nsverify.checker.imdp import check_imdp
    from nsverify.checker.inputs import read_spec
    from nsverify.planning.product import task_dfa

    dfa = task_dfa(task)
    start = time.perf_counter()
    report = check_imdp(read_spec(spec), library.doc, library.pairs, result.bounds.policy,
                        np.asarray(dfa.delta), list(dfa.letters), dfa.accepting,
                        int(dfa.initial), labels=task.labelling.cell_letter,
                        claimed_lower=result.bounds.lower, claimed_upper=result.bounds.upper)
    return Checked(report, time.perf_counter() - start)


# ------------------------------------------------------------------ the run


def validate_plain() -> tuple[float, float]:
    """The plain IMDP against the independent joint IMDP of tests/imdp_reference.py on
    the robot at 20 x 20 cells and 5 x 5 partitions: the largest |difference| of the
    robust lower bound V_0 and of the upper bound U_0 of the plain's robust policy."""
    from nsverify.spec import loads_task
    from tests.imdp_reference import (
        joint_imdp,
        reference_evaluate,
        reference_initial,
        reference_robust,
    )

    task = loads_task(SPEC.format(cells=20, parts=5))
    centres = task.controller_grid.all_centers()
    actions = [(q, p, centres[p]) for q in range(task.state_grid.n_cells)
               for p in range(task.controller_grid.n_partitions)]
    joint = joint_imdp(task, actions)
    q = np.arange(task.state_grid.n_cells)
    mine = Plain(task)
    lower, policy = mine.robust()
    _, ref = reference_robust(joint)
    full = np.repeat(policy[:, :, None], len(joint.delta), axis=2)
    ref_low, ref_up = reference_evaluate(joint, np.where(joint.accepting, -1, full))
    _, ref_upper = reference_initial(joint, ref_low, ref_up, 0, q)
    start = joint.delta[0, joint.sound[q]]
    return (float(np.max(np.abs(lower - ref[0, q, start]))),
            float(np.max(np.abs(mine.upper(policy) - ref_upper))))


def _stats(times: list[float]) -> str:
    return f"{min(times):.2f} / {statistics.median(times):.2f}"


def _timed(repeats: int, description: str, steps: int,
           run: Callable[[Callable[[int], None]], Any]) -> list[Any]:
    from rich.progress import Progress

    out = []
    with Progress() as bar:
        task = bar.add_task(description, total=repeats * steps)
        for _ in range(repeats):
            out.append(run(lambda k: bar.advance(task, k)))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cells", type=int, default=40)
    parser.add_argument("--parts", type=int, default=20)
    args = parser.parse_args()
    from nsverify.spec import load_task

    agreement = validate_plain()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        spec = folder / "robot.toml"
        spec.write_text(SPEC.format(cells=args.cells, parts=args.parts))
        task = load_task(spec)
        library = build_library(folder, spec, task)
        h = task.horizon
        mine = _timed(args.repeats, "nsverify producer", 2 * h,
                      lambda step: ours(task, library, step))
        theirs = _timed(args.repeats, "plain joint IMDP", h, lambda step: plain(task, step))
        checks = _timed(args.repeats, "trusted checker", 1,
                        lambda step: (checker(task, spec, library, mine[-1]), step(1))[0])
    rows, notes, ok = _report(args, task, library, mine, theirs, checks, agreement)
    emit("imdp", f"IMDP of the 2-D robot, {args.cells} x {args.cells} cells, {args.parts} x "
                 f"{args.parts} partitions of constant networks, H = {task.horizon}",
         ("what", "build s (min / median)", "solve s (min / median)", "total s (median)",
          "lower (min..max, free cells)", "upper (min..max, free cells)", "note"), rows,
         notes, repeats=args.repeats,
         threads=f"OMP_NUM_THREADS = OPENBLAS_NUM_THREADS = MKL_NUM_THREADS = {THREADS} "
                 "(numpy's element-wise work and sorts are single-threaded)")
    return 0 if ok else 1


def _range(values: np.ndarray, digits: int = 6) -> str:
    return f"{values.min():.{digits}f}..{values.max():.{digits}f}"


def _report(args: Any, task: Any, library: Library, mine: list[Ours],
            theirs: list[PlainResult], checks: list[Checked],
            agreement: tuple[float, float]) -> tuple[list[tuple[str, ...]], list[str], bool]:
    o, p, c = mine[-1], theirs[-1], checks[-1].report
    ours_total = statistics.median([r.build + r.solve for r in mine])
    plain_total = statistics.median([r.build + r.solve for r in theirs])
    check_total = statistics.median([r.seconds for r in checks])
    tighter = bool(np.all(o.lower >= p.lower - 1e-6))
    free = free_cells(task)
    proved = {b.q: b for b in c.bounds}
    low = np.array([proved[q].lower for q in free.tolist()])
    high = np.array([proved[q].upper for q in free.tolist()])
    fast, ratio_goal, check_goal = ours_total <= 30, plain_total >= 3 * ours_total, \
        check_total <= 5 * ours_total
    rows = [
        ("nsverify producer", _stats([r.build for r in mine]), _stats([r.solve for r in mine]),
         f"{ours_total:.2f}", _range(o.lower), _range(o.upper),
         f"{len(o.imdp.rows):,} rows; goal <= 30 s: {'met' if fast else 'MISSED'}"),
        ("plain joint IMDP (numpy)", _stats([r.build for r in theirs]),
         _stats([r.solve for r in theirs]), f"{plain_total:.2f}", _range(p.lower),
         _range(p.upper), f"plain / nsverify {ratio(plain_total, ours_total)} (goal >= 3x: "
         f"{'met' if ratio_goal else 'MISSED'})"),
        ("trusted checker (check_imdp)", "", _stats([r.seconds for r in checks]),
         f"{check_total:.2f}", _range(low), _range(high),
         f"checker / producer {ratio(check_total, ours_total)} (goal <= 5x: "
         f"{'met' if check_goal else 'MISSED'}); verified: {c.verified}"),
    ]
    notes = [
        f"nsverify lower >= plain lower (to 1e-6) on all {len(free):,} free cells: "
        f"{'yes' if tighter else 'NO'}; largest gain "
        f"{float(np.max(o.lower - p.lower)):.3g}; plain upper - ours in "
        f"[{float(np.min(p.upper - o.upper)):.3g}, {float(np.max(p.upper - o.upper)):.3g}] "
        "(each upper bound is of its own robust policy)",
        f"the plain IMDP reproduces tests/imdp_reference.py's joint IMDP on the robot at 20 "
        f"x 20 cells / 5 x 5 partitions: max |difference| {agreement[0]:.2g} (robust lower "
        f"V_0), {agreement[1]:.2g} (upper U_0 of the plain's robust policy)",
        f"checker: {c.rows:,} rows, proved rounding {c.rounding_lower:.2g} (lower), "
        f"{c.rounding_upper:.2g} (upper); problems: {len(c.problems)}",
        f"library: {library.entries_checked} constant networks certified on cell 0 by "
        f"check-library and re-verified by the trusted certificate checker in "
        f"{library.seconds_check:.2f} s; their regions repeated on all "
        f"{task.state_grid.n_cells:,} cells ({len(library.doc['entries']):,} entries; exact "
        "for a constant network: see the module docstring)",
        "what the ratio measures: the plain IMDP is the joint construction written "
        "directly -- dense rows over all cells and the sink, no truncation window, one "
        "row per (cell, partition) -- while nsverify keeps per-axis intervals, shares "
        "them between rows, truncates at the noise's window and nests the O-min axis by "
        "axis; a sparse joint implementation (IntervalMDP.jl's) would close much of "
        "the gap, so the ratio is not a claim against such tools",
        f"times: {args.repeats} runs each, min / median; build = rows from the certificate "
        "document, per-axis interval tables, automata (nsverify) or the per-row per-axis "
        "intervals (plain); solve = robust lower bound over H steps and the upper bound of "
        "the robust policy",
        f"anchor (IntervalMDP.jl, not run here: Julia is not installed): the same robot is "
        f"{ANCHOR_CONFIG}; its published CPU figures are in {ANCHOR_PAPER}; the stored "
        "copies this benchmark could read held the configuration, not the table, so no "
        "number is quoted",
    ]
    return rows, notes, tighter and c.verified


if __name__ == "__main__":
    sys.exit(main())
