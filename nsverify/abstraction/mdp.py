"""The finite MDP Σ̂ = (X, X0, P, t̂) of the paper (Step 1 of Alg. 3).

``t̂(q' | q, P)`` is the Gaussian mass of cell q' at mean ``f(z, κ(z)) + μ_g(z, κ(z))``
with ``z = ct(q)`` and ``κ = ct(P)``.  The transitions are one CSR matrix of shape
``(N·M, N)``, row ``q·M + P``, column ``q'``; the mass that leaves X or is dropped by
truncation is *lost* (a failure for the planner), never renormalised.

Alg. 6 builds only some (q, P) pairs: rows that were not requested are empty, have
``lost = 1`` and ``available = False`` (the planner must not select them).
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from nsverify import resources
from nsverify.abstraction.kernel import KernelOptions, gaussian_rows, window_half_width
from nsverify.artifacts import atomic_path
from nsverify.dynamics import build_model, fit_gp
from nsverify.dynamics.gp import GPMean
from nsverify.errors import InputError
from nsverify.geometry import kappa
from nsverify.spec.model import Dynamics, Task

__all__ = ["MDP_FORMAT", "FiniteMDP", "RowChunk", "build_mdp", "load_mdp", "load_model_for",
           "mean_function", "require_rows_fit", "row_block", "save_mdp"]

MDP_FORMAT = "nsverify-mdp/1"
# models of at least this many rows use the compiled expansion: it saves about 0.14 us a
# stored entry, numba's start-up costs about 0.6 s (benchmarks/results/abstraction.md)
COMPILED_ROWS = 2**19
Progress = Callable[[int], None]


@dataclass(frozen=True, eq=False)
class FiniteMDP:
    """Sparse transition matrix (N·M, N), per-row lost mass, and which rows exist."""

    matrix: sp.csr_array
    lost: np.ndarray
    outside: np.ndarray
    available: np.ndarray
    n_cells: int
    n_partitions: int
    spec_sha256: str | None = None  # the spec it was built from (a saved model is bound to it)
    truncation: float | None = None

    @property
    def nnz(self) -> int:
        return int(self.matrix.nnz)

    def row(self, q: int, p: int) -> int:
        return q * self.n_partitions + p

    def restricted(self, partitions: Mapping[int, Sequence[int]]) -> FiniteMDP:
        """The same model with only the rows of ``partitions`` available (the planner
        then never selects another pair)."""
        keep = np.zeros(self.n_cells * self.n_partitions, dtype=bool)
        keep[_requested_rows(self.n_cells, self.n_partitions, partitions)] = True
        return replace(self, available=self.available & keep)


def _requested_rows(n_cells: int, n_parts: int,
                    partitions: Mapping[int, Sequence[int]] | None) -> np.ndarray:
    if partitions is None:
        return np.arange(n_cells * n_parts, dtype=np.int64)
    rows = []
    for q, parts in partitions.items():
        for p in parts:
            if not (0 <= q < n_cells and 0 <= p < n_parts):
                raise InputError(f"partition list entry (q={q}, P={p}) is outside the grids "
                                 f"({n_cells} cells, {n_parts} partitions)")
            rows.append(q * n_parts + p)
    return np.unique(np.asarray(rows, dtype=np.int64))


@dataclass(frozen=True, eq=False)
class KernelMean:
    """The kernel mean ``(x, u) -> f(x, u) + μ_g(x, u)``, as plain picklable data: the
    spec's dynamics table and the fitted GP; the model is built where it is called (so
    chunks of rows can go to worker processes or machines)."""

    dynamics: Dynamics
    n: int
    m: int
    gp: GPMean | None

    def __call__(self, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        out = build_model(self.dynamics, self.n, self.m).f(z, u)
        return out + self.gp(z, u) if self.gp is not None else out


def mean_function(task: Task) -> KernelMean:
    """The kernel mean ``(x, u) -> f(x, u) + μ_g(x, u)`` of a task's dynamics."""
    model = build_model(task.dynamics, task.n, task.m)
    gp = fit_gp(task.dynamics.gp, model) if task.dynamics.gp is not None else None
    return KernelMean(task.dynamics, task.n, task.m, gp)


def _entries_bound(task: Task, halves: tuple[int, ...], truncation: float) -> int:
    """At most this many entries per row: the window, and (stored entries have mass
    ``>= truncation`` and sum to ``<= 1``) ``1 / truncation``."""
    window = math.prod(min(c, 2 * h + 1) for c, h in zip(task.state_grid.cells, halves,
                                                          strict=True))
    if truncation <= 0 or window * truncation <= 1:  # 1/truncation would not bind
        return window
    return min(window, math.floor(1 / truncation))


def _sampled_entries(task: Task, mean: Callable[[np.ndarray, np.ndarray], np.ndarray],
                     halves: tuple[int, ...], truncation: float, count: int) -> float:
    """Stored entries per row, averaged over ``count`` random rows built for real."""
    grid, ctrl = task.state_grid, task.controller_grid
    rng = np.random.default_rng(0)
    z = grid.center(rng.integers(0, math.prod(grid.cells), count))
    u = kappa(z, ctrl.center(rng.integers(0, math.prod(ctrl.flat_cells), count)))
    block = gaussian_rows(mean(z, u), np.asarray(task.dynamics.noise_std),
                          np.asarray(grid.lower), np.asarray(grid.upper), grid.cells,
                          grid.periodic, halves, truncation)
    return len(block.mass) / count


_HINT = "use fewer cells or partitions, a larger --truncation, or a machine with more memory."


def _what(task: Task, rows: int | None) -> str:
    cells, parts = math.prod(task.state_grid.cells), math.prod(task.controller_grid.flat_cells)
    built = "" if rows is None else f" ({rows:,} rows)"
    return (f"{task.path or 'the spec'}: the symbolic model over {cells:,} cells x {parts:,} "
            f"partitions{built}")


def require_rows_fit(task: Task) -> None:
    """Refuse (ResourceError) a task whose model's per-row arrays alone -- allocated for
    every (q, P) pair, whichever rows are built -- cannot fit in memory.  Cheap: commands
    call it before any other work."""
    cells, parts = math.prod(task.state_grid.cells), math.prod(task.controller_grid.flat_cells)
    resources.require(resources.mdp_bytes(task.n, cells, parts, 0, 0, 0), _what(task, None),
                      _HINT)


def _check_memory(task: Task, partitions: Mapping[int, Sequence[int]] | None,
                  mean: Callable[[np.ndarray, np.ndarray], np.ndarray],
                  halves: tuple[int, ...], options: KernelOptions) -> None:
    """Refuse a model whose arrays cannot fit, before allocating them: the per-row arrays
    alone, then with the bound on entries per row, else with the entries measured on a
    sample of rows (as many as fit, at most 64)."""
    grid, ctrl = task.state_grid, task.controller_grid
    cells, parts = math.prod(grid.cells), math.prod(ctrl.flat_cells)
    rows = cells * parts if partitions is None else sum(len(v) for v in partitions.values())
    what, hint = _what(task, rows), _HINT
    chunk = min(rows, options.rows_per_chunk)
    require_rows_fit(task)
    resources.require(resources.mdp_bytes(grid.n, cells, parts, rows, 0, chunk), what, hint)
    bound = _entries_bound(task, halves, options.truncation)
    if resources.mdp_bytes(grid.n, cells, parts, rows, bound, chunk) <= \
            resources.available_bytes():
        return
    sample = resources.mdp_bytes(grid.n, 1, 1, 1, bound, 1)
    resources.require(sample, f"{what}: building one row of up to {bound:,} entries", hint)
    count = max(1, min(64, resources.available_bytes() // (4 * sample)))
    entries = math.ceil(1.25 * _sampled_entries(task, mean, halves, options.truncation,
                                                count)) + 1
    resources.require(resources.mdp_bytes(grid.n, cells, parts, rows, entries, chunk),
                      f"{what} with about {entries:,} entries per row", hint)


@dataclass(frozen=True, eq=False)
class RowChunk:
    """One chunk of rows of t̂: everything a (possibly remote) worker needs to compute it."""

    mean: Callable[[np.ndarray, np.ndarray], np.ndarray]
    z: np.ndarray  # [k, n] cell centres
    u: np.ndarray  # [k, m] centre-controller inputs
    sigma: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    cells: tuple[int, ...]
    periodic: tuple[bool, ...]
    halves: tuple[int, ...]
    truncation: float
    compiled: bool = False  # the compiled expansion (same arrays, bit for bit)


Block = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def row_block(chunk: RowChunk) -> Block:
    """Entries per row, columns, masses, lost and outside mass of one chunk (pure)."""
    block = gaussian_rows(chunk.mean(chunk.z, chunk.u), chunk.sigma, chunk.lower, chunk.upper,
                          chunk.cells, chunk.periodic, chunk.halves, chunk.truncation,
                          chunk.compiled)
    return (np.bincount(block.row, minlength=len(chunk.z)), block.col.astype(np.int32),
            block.mass, block.outside + block.truncated, block.outside)


def _serial(function: Callable[[RowChunk], Block], jobs: Iterable[RowChunk],
            progress: Progress | None = None) -> Iterator[Block]:
    for job in jobs:
        yield function(job)
        if progress is not None:
            progress(1)


def build_mdp(task: Task, partitions: Mapping[int, Sequence[int]] | None = None,
              options: KernelOptions | None = None, progress: Progress | None = None,
              mapper: Callable[..., Iterator[Block]] | None = None) -> FiniteMDP:
    """Build Σ̂ for ``task`` (all (q, P) pairs, or only those in ``partitions``).

    ``mapper(row_block, chunks, progress)`` computes the chunks (default: here, one after
    the other); any mapper that returns the blocks in order gives the same arrays, bit
    for bit, since every row is computed on its own.  ``progress(k)`` counts rows.
    """
    options = options if options is not None else KernelOptions()
    grid, ctrl = task.state_grid, task.controller_grid
    n_cells, n_parts = grid.n_cells, ctrl.n_partitions
    sigma = np.asarray(task.dynamics.noise_std)
    halves = tuple(window_half_width(s, w, options.truncation, c, p) for s, w, c, p in
                   zip(sigma, grid.widths, grid.cells, grid.periodic, strict=True))
    mean = mean_function(task)
    _check_memory(task, partitions, mean, halves, options)
    centers, params = grid.all_centers(), ctrl.all_centers()
    rows = _requested_rows(n_cells, n_parts, partitions)
    compiled = len(rows) >= COMPILED_ROWS
    spans = [rows[i:i + options.rows_per_chunk]
             for i in range(0, len(rows), options.rows_per_chunk)]

    def chunk(span: np.ndarray) -> RowChunk:
        z = centers[span // n_parts]
        return RowChunk(mean, z, kappa(z, params[span % n_parts]), sigma,
                        np.asarray(grid.lower), np.asarray(grid.upper), grid.cells,
                        grid.periodic, halves, options.truncation, compiled)

    jobs: Iterable[RowChunk] = (chunk(span) for span in spans) if mapper is None else \
        [chunk(span) for span in spans]
    sizes = iter(len(span) for span in spans)
    step = None if progress is None else (lambda k: progress(sum(next(sizes) for _ in range(k))))
    blocks = list((mapper or _serial)(row_block, jobs, step))
    total_rows = n_cells * n_parts
    counts = np.zeros(total_rows, dtype=np.int64)
    lost, outside = np.ones(total_rows), np.zeros(total_rows)
    for span, (count, _, _, gone, out) in zip(spans, blocks, strict=True):
        counts[span], lost[span], outside[span] = count, gone, out
    mdp = _assemble(counts, [b[1] for b in blocks], [b[2] for b in blocks], lost, outside,
                    rows, n_cells, n_parts, halves, grid.cells)
    return replace(mdp, spec_sha256=task.sha256, truncation=options.truncation)


def _assemble(counts: np.ndarray, cols: list[np.ndarray], data: list[np.ndarray],
              lost: np.ndarray, outside: np.ndarray, rows: np.ndarray, n_cells: int,
              n_parts: int, halves: tuple[int, ...], cells: tuple[int, ...]) -> FiniteMDP:
    indptr = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    index_type = np.int32 if indptr[-1] < np.iinfo(np.int32).max else np.int64
    matrix = sp.csr_array(
        (np.concatenate(data) if data else np.zeros(0),
         np.concatenate(cols) if cols else np.zeros(0, dtype=np.int32),
         indptr.astype(index_type)), shape=(len(counts), n_cells))
    del cols, data
    if any(2 * h + 1 > c for h, c in zip(halves, cells, strict=True)):
        matrix.sum_duplicates()
    matrix.sort_indices()
    available = np.zeros(len(counts), dtype=bool)
    available[rows] = True
    return FiniteMDP(matrix, lost, outside, available, n_cells, n_parts)


def save_mdp(mdp: FiniteMDP, path: str | Path) -> None:
    """Store Σ̂ in the npz layout of docs/formats.md (atomically)."""
    m = mdp.matrix
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        binding = {} if mdp.spec_sha256 is None else {
            "spec_sha256": np.array(mdp.spec_sha256), "truncation": np.array(mdp.truncation)}
        np.savez(handle, format=np.array(MDP_FORMAT), indptr=m.indptr, indices=m.indices,
                 data=m.data, shape=np.asarray(m.shape, dtype=np.int64), lost=mdp.lost,
                 outside=mdp.outside, available=mdp.available,
                 n_partitions=np.asarray(mdp.n_partitions), **binding)


def load_mdp(path: str | Path) -> FiniteMDP:
    """Read an MDP written by :func:`save_mdp`, checking its structure."""
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"cannot read the model {path}: {exc}",
                         hint="pass a model written by nsverify abstract -o MODEL.npz.") from None
    needed = {"indptr", "indices", "data", "shape", "lost", "available", "n_partitions"}
    if missing := sorted(needed - set(arrays)):
        raise InputError(f"{path} is not an nsverify model: it lacks {missing}")
    shape, parts = arrays["shape"], arrays["n_partitions"]
    if shape.shape != (2,) or shape.dtype.kind not in "iu" or parts.shape != () or \
            parts.dtype.kind not in "iu":
        raise InputError(f"{path}: shape must be 2 integers and n_partitions one integer, got "
                         f"{shape.dtype}{list(shape.shape)} and {parts.dtype}{list(parts.shape)}")
    rows, n_cells = (int(v) for v in shape)
    n_parts = int(parts)
    try:
        matrix = sp.csr_array((arrays["data"], arrays["indices"], arrays["indptr"]),
                              shape=(rows, n_cells))
        matrix.check_format(full_check=True)
    except ValueError as exc:
        raise InputError(f"{path}: the transition matrix is malformed: {exc}") from None
    if rows != n_cells * n_parts or arrays["lost"].shape != (rows,):
        raise InputError(f"{path}: shapes disagree (rows {rows}, cells {n_cells}, "
                         f"partitions {n_parts}, lost {arrays['lost'].shape})")
    outside = arrays.get("outside", np.zeros(rows))
    _check_masses(path, matrix, arrays["lost"], outside, arrays["available"], rows)
    sha = str(arrays["spec_sha256"]) if "spec_sha256" in arrays else None
    truncation = float(arrays["truncation"]) if "truncation" in arrays else None
    return FiniteMDP(matrix, arrays["lost"], outside, arrays["available"].astype(bool),
                     n_cells, n_parts, sha, truncation)


def _check_masses(path: str | Path, matrix: sp.csr_array, lost: np.ndarray,
                  outside: np.ndarray, available: np.ndarray, rows: int) -> None:
    """Probabilities in [0, 1], finite, one flag per row."""
    if available.shape != (rows,) or available.dtype != np.bool_ or outside.shape != (rows,):
        raise InputError(f"{path}: available must be {rows} booleans and outside {rows} "
                         "numbers")
    for name, values in (("data", matrix.data), ("lost", lost), ("outside", outside)):
        if values.dtype.kind != "f" or not np.all(np.isfinite(values)) or \
                not np.all((values >= 0) & (values <= 1)):
            raise InputError(f"{path}: {name} must hold finite probabilities in [0, 1]")


def load_model_for(path: str | Path, task: Task) -> FiniteMDP:
    """A model written by ``nsverify abstract`` for exactly this spec (its sha256)."""
    mdp = load_mdp(path)
    if mdp.spec_sha256 != task.sha256:
        raise InputError(f"{path} was built from the spec with sha256 {mdp.spec_sha256}, not "
                         f"from {task.path} (sha256 {task.sha256})",
                         hint=f"rebuild it: nsverify abstract {task.path} -o {path}")
    if (mdp.n_cells, mdp.n_partitions) != (task.state_grid.n_cells,
                                           task.controller_grid.n_partitions):
        raise InputError(f"{path}: its grids do not match the spec's")
    return mdp
