"""DP planner benchmark (issues 6, 15): nsverify vs Storm 2.0 on the same product, H = 20,
like for like: one thread each.

Every row of the paper's Table I (Dubins, 1000/2197/4096 cells x 100/324/900 partitions) and
Table II (integrator chains n = 2..10, 100 partitions) is planned with a reach-avoid
DFA (``!obs U goal``: one live state) and a sequencing DFA (``F(a & F(b & F(c & F d)))``:
four live states); the integrator rows also with the specs' own BLTL task
``F[0,20] goal & G[0,20] !obs`` (43 DFA states, 41 live: its DFA counts the steps), as
``dp.py --alg6`` plans it.  Each case runs in its own process (its peak memory is its own),
with ``limit_threads(1)`` (BLAS/OpenMP: one thread):

* ours: ``dp_plan(..., threads=1)``, ``--repeats`` runs (min / median); ns/nnz/step is
  the median / H / (nnz x live DFA states), the work the DP really does.  Beside it, in
  its own columns and never in the 1-thread ratio, ``dp_plan(..., threads=2)``.
* Storm: the *fair* product -- DFA states that cannot reach acceptance are absorbing,
  like accepting ones -- written as a UMB archive (Storm's binary explicit format) and
  read by Storm's own importer (building is not timed), ``Pmax=? [F<=20 "accept"]``, the
  same number of runs of ``model_checking`` (Storm's sparse engine is single-threaded).
* values: max |V̂_0 - Storm| over all product states; the number of distinct V̂_0 values
  over the product states flags near-trivial instances (:func:`trivial`), which stay out
  of the summary ranges.
* memory: ours = the CSR matrix + the DP's peak working memory; Storm = its product
  model + the peak of model checking (RSS high-water marks, reset with
  /proc/self/clear_refs).  Storm is skipped, with a note, where its model would not fit
  in the memory available (for the 43-state task, ours is then not timed either: there
  is nothing to compare; ``dp.py --alg6`` times it).

The paper's "Assign Controller Partitions" column is printed for scale (their machine).

Run:  python benchmarks/dp.py [--quick] [--repeats 3]
      python benchmarks/dp.py --alg6 [--quick] [--repeats 3] [--threads 1] [--full-max 8]
                                        (Table II with Alg. 6, I = 25)
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import itertools
import json
import subprocess
import sys
import tarfile
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from abstraction import LARGEST, TABLE1, dubins_spec
from harness import Timing, emit, limit_threads, load, ratio, timed

from nsverify.abstraction import FiniteMDP
from nsverify.geometry import Box, label_cells
from nsverify.logic import DFA, compile_dfa, parse_cosafe
from nsverify.planning.dp import live_states
from nsverify.planning.product import label_successors
from nsverify.spec import load_task, loads_task

ROOT = Path(__file__).resolve().parents[1]
PAPER = {("dubins", 1000, 100): 21.8, ("dubins", 1000, 324): 69.8,
         ("dubins", 1000, 900): 193.2, ("dubins", 2197, 100): 74.2,
         ("dubins", 2197, 324): 227.5, ("dubins", 2197, 900): 673.45,
         ("dubins", 4096, 100): 383.8, ("dubins", 4096, 324): 1210.64,
         ("dubins", 4096, 900): 3444.43,
         ("integrator", 2, 100): 1.8, ("integrator", 4, 100): 10.4,
         ("integrator", 6, 100): 62.9, ("integrator", 8, 100): 158.4,
         ("integrator", 10, 100): 441.7}
H = 20
FORMULAS = (("reach-avoid", "!obs U goal"), ("sequence", "F(a & F(b & F(c & F d)))"))
BLTL = "BLTL spec"  # the integrator specs' own task, planned over their own labelling
CASES = TABLE1 + [("integrator", n, 100) for n in (2, 4, 6, 8, 10)]
# Near-trivial instances (kept out of the summary ranges): the DP's answer takes few
# distinct values (most product states are exactly 0 or 1, and both tools prune them),
# or Storm needs so little time that fixed per-call costs dominate.
TRIVIAL_VALUES = 100
TRIVIAL_STORM_S = 0.05
# Storm's peak per stored entry of its product (model + transposed matrix + the
# maybe-state submatrix of bounded reachability): 37-62 B measured on the rows above 10M
# entries; a model whose estimate exceeds MEMORY_SHARE of the memory available when its
# case starts is not built (the 43-state task: n = 6 needs ~14 GiB, n = 8 ~40 GiB).
STORM_BYTES_PER_ENTRY = 64
MEMORY_SHARE = 0.8
QUICK_STORM_ENTRIES = 50_000_000  # --quick: larger Storm models are left to the full run
COMPARED_THREADS = ("compared runs: 1 thread each -- limit_threads(1) in every case process "
                    "(BLAS/OpenMP via threadpoolctl and the thread variables), "
                    "dp_plan(threads=1), Storm's sparse engine (single-threaded); the "
                    "'2 threads' columns: dp_plan(threads=2), BLAS/OpenMP still 1")


def regions(task: Any) -> dict[str, Sequence[Box]]:
    """Regions aligned with whole cells: goal/b = last cell of axis 0, obs = its middle
    cell, a = its first cell, c/d = first/last cell of axis 1."""
    grid = task.state_grid

    def slab(axis: int, cell: int) -> Box:
        low, high = list(grid.lower), list(grid.upper)
        low[axis], high[axis] = grid.edges[axis][cell], grid.edges[axis][cell + 1]
        return Box(tuple(low), tuple(high))

    c0, c1 = grid.cells[0], grid.cells[1]
    return {"goal": [slab(0, c0 - 1)], "obs": [slab(0, c0 // 2)], "a": [slab(0, 0)],
            "b": [slab(0, c0 - 1)], "c": [slab(1, 0)], "d": [slab(1, c1 - 1)]}


@dataclass(frozen=True)
class Planning:
    """One planning problem on a model: a DFA, the cells' letters and the horizon."""

    name: str
    dfa: DFA
    labels: np.ndarray
    horizon: int


def plannings(kind: str, task: Any) -> list[Planning]:
    """The reach-avoid and sequencing problems; for an integrator also its own task."""
    from nsverify.planning import task_dfa

    out = []
    for name, formula in FORMULAS:
        lab = label_cells(task.state_grid, regions(task), parse_cosafe(formula))
        out.append(Planning(name, compile_dfa(formula, list(lab.letters)), lab.cell_letter, H))
    if kind == "integrator":
        out.append(Planning(BLTL, task_dfa(task), task.labelling.cell_letter, task.horizon))
    return out


def _status(key: str) -> int:
    """A VmRSS / VmHWM figure of this process, in bytes."""
    with open("/proc/self/status") as handle:
        for line in handle:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    return 0


def _reset_peak() -> None:
    gc.collect()
    try:
        with open("/proc/self/clear_refs", "w") as handle:
            handle.write("5")  # resets VmHWM to the current RSS
    except OSError:
        pass


def _meminfo(key: str) -> int:
    """A /proc/meminfo figure (MemAvailable, MemTotal), in bytes."""
    with open("/proc/meminfo") as handle:
        for line in handle:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    return 0


def _lost(mdp: FiniteMDP) -> np.ndarray:
    """Per row of Σ̂, the mass its stored entries miss (it goes to ``fail``)."""
    rows = mdp.n_cells * mdp.n_partitions
    return 1.0 - np.bincount(np.repeat(np.arange(rows), np.diff(mdp.matrix.indptr)),
                             weights=mdp.matrix.data, minlength=rows)


@dataclass(frozen=True)
class StormProduct:
    """The fair product Σ̂ ⊗ A_φ laid out for Storm: product state ``q·Z + rank[s]``
    (each cell's live DFA states first, then its accepting and dead ones), plus ``fail``
    (state N·Z), which collects the lost mass.  Σ̂'s rows are extended by one entry
    (column -1) carrying the lost mass where it is positive."""

    ptr: np.ndarray  # [N·M + 1] row pointer of the extended rows
    cols: np.ndarray  # extended columns (-1: the lost mass)
    vals: np.ndarray
    rank: np.ndarray  # [Z] position of each DFA state within its cell's product states
    succ: np.ndarray  # [live, N] rank of the DFA successor on entering each cell
    accepting: tuple[int, ...]
    m: int
    z: int

    @property
    def n(self) -> int:
        return (len(self.ptr) - 1) // self.m

    @property
    def live(self) -> int:
        return len(self.succ)

    @property
    def fail(self) -> int:
        return self.n * self.z


def in_dfa_order(storm: np.ndarray, rank: np.ndarray) -> np.ndarray:
    """Storm's value vector as [N, Z] in DFA-state order (like ``DPResult.values``)."""
    z = len(rank)
    values = np.asarray(storm)
    return values[: len(values) - 1].reshape(-1, z)[:, rank]


def storm_layout(mdp: FiniteMDP, dfa: DFA, labels: np.ndarray) -> StormProduct:
    matrix = mdp.matrix
    counts = np.diff(matrix.indptr)
    lost = _lost(mdp)
    has = lost > 0
    ptr = np.r_[0, np.cumsum(counts + has)]
    cols = np.full(int(ptr[-1]), -1, dtype=np.int64)
    vals = np.empty(int(ptr[-1]))
    at = np.arange(matrix.nnz) + np.repeat(ptr[:-1] - matrix.indptr[:-1], counts)
    cols[at], vals[at] = matrix.indices, matrix.data
    vals[ptr[1:][has] - 1] = lost[has]
    live = live_states(dfa)
    rank = np.argsort(np.argsort(~live, kind="stable"))
    succ = rank[label_successors(dfa, labels)[live]]
    return StormProduct(ptr, cols, vals, rank, succ, tuple(sorted(dfa.accepting)),
                        mdp.n_partitions, dfa.n_states)


def _targets(p: StormProduct, q0: int, q1: int) -> np.ndarray:
    """The target state of every branch of cells q0 .. q1-1 (a live state: one choice
    per partition, Σ̂'s extended row; an accepting or dead one: a self-loop)."""
    out = []
    for q in range(q0, q1):
        to = p.cols[p.ptr[q * p.m]:p.ptr[(q + 1) * p.m]]
        safe = np.maximum(to, 0)
        out += [np.where(to < 0, p.fail, safe * p.z + p.succ[:, safe]).ravel(),
                np.arange(q * p.z + p.live, (q + 1) * p.z)]
    return np.concatenate(out).astype("<u8")


def _probabilities(p: StormProduct, q0: int, q1: int) -> np.ndarray:
    """The probability of every branch of cells q0 .. q1-1 (as :func:`_targets`)."""
    dead = np.ones(p.z - p.live)
    return np.concatenate([part for q in range(q0, q1) for part in (
        np.tile(p.vals[p.ptr[q * p.m]:p.ptr[(q + 1) * p.m]], p.live), dead)])


def _choice_sizes(p: StormProduct) -> np.ndarray:
    """Branches per choice, all cells (and ``fail``'s one choice)."""
    per_row = np.diff(p.ptr).reshape(p.n, p.m)
    sizes: np.ndarray = np.r_[np.hstack([np.tile(per_row, (1, p.live)),
                                         np.ones((p.n, p.z - p.live), dtype=np.int64)]).ravel(),
                              1]
    return sizes


def _blocks(p: StormProduct, chunk: int) -> list[tuple[int, int]]:
    """Ranges of cells of at most about ``chunk`` product branches each."""
    per_cell = np.diff(p.ptr[:: p.m]) * p.live + p.z - p.live
    ends = np.searchsorted(np.cumsum(per_cell), np.arange(chunk, int(per_cell.sum()), chunk))
    cuts = np.unique(np.r_[0, np.minimum(ends + 1, p.n), p.n])
    return list(itertools.pairwise(cuts.tolist()))


def storm_size(mdp: FiniteMDP, dfa: DFA) -> tuple[int, int]:
    """(choices, branches) of the fair product of ``mdp`` and ``dfa`` in Storm."""
    live = int(live_states(dfa).sum())
    dead = dfa.n_states - live
    lost = int(np.count_nonzero(_lost(mdp) > 0))
    n, m = mdp.n_cells, mdp.n_partitions
    return n * (live * m + dead) + 1, live * (mdp.nnz + lost) + n * dead + 1


def _member(out: Any, name: str, size: int, parts: Iterable[np.ndarray]) -> None:
    """One tar member of ``size`` bytes, written from the arrays ``parts``."""
    info = tarfile.TarInfo(name)
    info.size = size
    out.write(info.tobuf(tarfile.GNU_FORMAT, "utf-8", "strict"))
    written = 0
    for part in parts:
        data = np.ascontiguousarray(part).view(np.uint8).data
        out.write(data)
        written += data.nbytes
    if written != size:
        raise RuntimeError(f"{name}: wrote {written} bytes, announced {size}")
    out.write(b"\0" * (-size % 512))


def _index(p: StormProduct, choices: int, branches: int) -> np.ndarray:
    """The UMB archive's index.json (as bytes)."""
    index = {"format-version": 1, "format-revision": 0, "file-data": {"tool": "nsverify"},
             "transition-system": {
                 "time": "discrete", "#players": 1, "#states": p.fail + 1,
                 "#initial-states": 0, "#choices": choices, "#choice-actions": 0,
                 "#branches": branches, "#branch-actions": 0, "#observations": 0,
                 "branch-probability-type": {"type": "double", "size": 64}},
             "annotations": {"aps": {"accept": {"alias": "accept", "applies-to": ["states"],
                                                "type": {"type": "bool", "size": 1}}}}}
    return np.frombuffer(json.dumps(index).encode(), dtype=np.uint8)


def write_umb(path: Path, p: StormProduct, chunk: int = 4_000_000) -> None:
    """``p`` as a UMB archive (Storm's binary explicit format), streamed in blocks of
    cells; label ``accept`` on the accepting states; no initial states (every state's
    value is read)."""
    blocks = _blocks(p, chunk)
    states = p.fail + 1
    per_state = np.r_[np.tile(np.r_[np.full(p.live, p.m), np.ones(p.z - p.live, int)], p.n), 1]
    groups = np.r_[0, np.cumsum(per_state)].astype("<u8")
    sizes = np.r_[0, np.cumsum(_choice_sizes(p))].astype("<u8")
    branches = int(sizes[-1])
    accept = (np.arange(p.n)[:, None] * p.z + p.rank[list(p.accepting)][None, :]).ravel()
    flags = np.zeros(-(-states // 64) * 64, dtype=bool)
    flags[accept] = True
    bits = np.packbits(flags, bitorder="little")
    head = _index(p, len(sizes) - 1, branches)
    with open(path, "wb", buffering=2**22) as out:
        _member(out, "index.json", head.nbytes, [head])
        _member(out, "state-to-choices.bin", groups.nbytes, [groups])
        _member(out, "choice-to-branches.bin", sizes.nbytes, [sizes])
        _member(out, "branch-to-target.bin", branches * 8, itertools.chain(
            (_targets(p, *b) for b in blocks), [np.array([p.fail], dtype="<u8")]))
        _member(out, "branch-to-probability.bin", branches * 8, itertools.chain(
            (_probabilities(p, *b) for b in blocks), [np.ones(1)]))
        _member(out, "annotations/aps/accept/states/values.bin", bits.nbytes, [bits])
        out.write(b"\0" * 1024)


def storm_product(p: StormProduct) -> Any:
    """``p`` as a stormpy sparse MDP, through a temporary UMB archive (Storm's C++
    reader; stormpy's Python matrix builder takes several times as long)."""
    from stormpy.developer.storage import _storage as storage  # type: ignore[import-untyped]

    options = storage.UmbImportOptions()
    options.build_state_valuations = False
    options.build_choice_labeling = False
    with tempfile.TemporaryDirectory(prefix="nsverify-storm-") as tmp:
        path = Path(tmp) / "product.umb"
        write_umb(path, p)
        return storage.sparse_model_from_umb(storage.import_umb(str(path), options),
                                             options)


def storm_check(model: Any, horizon: int) -> Any:
    """A call that model-checks ``Pmax=? [F<=horizon "accept"]`` on ``model`` and returns
    the values of all its states (the property is parsed once, outside the timing)."""
    import stormpy  # type: ignore[import-untyped]

    prop = stormpy.parse_properties(f'Pmax=? [F<={horizon} "accept"]')[0]

    def check() -> np.ndarray:
        result = stormpy.model_checking(model, prop, only_initial_states=False)
        return np.array(result.get_value_vector(), dtype=np.float64)

    return check


def storm_skip(entries: int, most: int | None) -> tuple[str, str] | None:
    """Why Storm cannot run on a product of ``entries`` stored entries here, as a note
    and in short (or None); ``most``: the --quick limit on the entries."""
    if importlib.util.find_spec("stormpy") is None:
        return ("Storm not run: stormpy is not installed (pip install stormpy==2.0.0)",
                "stormpy is not installed")
    if most is not None and entries > most:
        return (f"Storm not run in --quick mode above {most:,} entries (the full run does)",
                "--quick")
    need, have = entries * STORM_BYTES_PER_ENTRY, _meminfo("MemAvailable")
    if need <= MEMORY_SHARE * have:
        return None
    short = (f"its {entries:,}-entry product would need ~{need / 2**30:.0f} GiB; "
             f"{have / 2**30:.1f} GiB available, {_meminfo('MemTotal') / 2**30:.1f} GiB in all")
    return (f"Storm not run: its fair product has {entries:,} stored entries; at the "
            f"~{STORM_BYTES_PER_ENTRY} bytes per entry Storm peaks at on the rows it runs "
            f"(model, transposed matrix, maybe-state submatrix) it would need "
            f"~{need / 2**30:.0f} GiB, more than {MEMORY_SHARE:.0%} of the "
            f"{have / 2**30:.1f} GiB available (machine total "
            f"{_meminfo('MemTotal') / 2**30:.1f} GiB)", short)

def time_ours(mdp: FiniteMDP, plan: Planning, repeats: int) -> tuple[dict[str, Any],
                                                                      np.ndarray]:
    """dp_plan on one thread (timed, with its peak memory), then on two (timed)."""
    from nsverify.planning import dp_plan

    m = mdp.matrix
    matrix_bytes = m.data.nbytes + m.indices.nbytes + m.indptr.nbytes
    _reset_peak()
    before = _status("VmRSS")
    one, result = timed(lambda: dp_plan(mdp, plan.dfa, plan.labels, plan.horizon,
                                        threads=1), repeats)
    peak = matrix_bytes + _status("VmHWM") - before
    two, other = timed(lambda: dp_plan(mdp, plan.dfa, plan.labels, plan.horizon,
                                       threads=2), repeats)
    values = result.values  # type: ignore[attr-defined]
    return {"ours1": asdict(one), "ours2": asdict(two), "ours_mb": peak / 2**20,
            "distinct": int(np.unique(values).size),
            "open": float(np.mean((values > 0) & (values < 1))),
            "same_values": bool(np.array_equal(values, other.values))}, values  # type: ignore[attr-defined]


def time_storm(mdp: FiniteMDP, plan: Planning, repeats: int,
               values: np.ndarray) -> dict[str, Any]:
    """Storm's model checking of the fair product (timed); its memory: the model (RSS
    growth while it is built) + the peak of model checking above it."""
    layout = storm_layout(mdp, plan.dfa, plan.labels)
    rank = layout.rank
    before = _status("VmRSS")
    model = storm_product(layout)
    model_bytes = _status("VmRSS") - before
    del layout
    _reset_peak()
    base = _status("VmRSS")
    timing, theirs = timed(storm_check(model, plan.horizon), repeats)
    peak = model_bytes + _status("VmHWM") - base
    diff = np.max(np.abs(values - in_dfa_order(theirs, rank)))  # type: ignore[arg-type]
    del model
    return {"storm": asdict(timing), "storm_mb": peak / 2**20, "diff": float(diff)}

def plan_row(mdp: FiniteMDP, plan: Planning, repeats: int,
             most: int | None) -> dict[str, Any]:
    """Ours and Storm on one planning problem, side by side."""
    entries = storm_size(mdp, plan.dfa)[1]
    row: dict[str, Any] = {"dfa": plan.name, "z": plan.dfa.n_states,
                           "live": int(live_states(plan.dfa).sum()), "nnz": mdp.nnz,
                           "entries": entries}
    skip = storm_skip(entries, most)
    if skip is not None:
        row["storm_note"], row["storm_short"] = skip
        if plan.name == BLTL:
            row["storm_note"] += "; ours not timed here either (nothing to compare)"
            return row
    ours, values = time_ours(mdp, plan, repeats)
    row.update(ours)
    if skip is None:
        row.update(time_storm(mdp, plan, repeats, values))
    return row


def run_case(kind: str, size: int, parts: int, repeats: int,
             most: int | None = None) -> list[dict[str, Any]]:
    """Every planning problem on one symbolic model: ours, then Storm."""
    from nsverify.abstraction import build_mdp

    task = loads_task(dubins_spec(round(size ** (1 / 3)), parts)) if kind == "dubins" else \
        load_task(ROOT / "specs" / f"integrator_n{size}.toml")
    mdp = build_mdp(task)
    out = []
    for plan in plannings(kind, task):
        row = {"kind": kind, "size": size, "parts": parts, **plan_row(mdp, plan, repeats, most),
               "load_after": load()}
        out.append(row)
    return out


def _child(args: list[str]) -> tuple[Any, str | None]:
    """Run this script on ``args`` in a new process: its JSON answer, or why it failed."""
    proc = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True,
                          check=False)
    if proc.returncode != 0:
        return None, f"failed (exit {proc.returncode}): {proc.stderr.strip()[-300:]}"
    return json.loads(proc.stdout.strip().splitlines()[-1]), None


COLUMNS = ["case", "DFA", "Z/live", "nnz", "Storm entries", "distinct V̂_0", "trivial?",
           "threads ours/Storm", "ours s, 1 thread", "ns/nnz/step", "Storm s, 1 thread",
           "Storm / ours, 1 thread", "ours s, 2 threads", "Storm / ours, 2 threads",
           "max |diff|", "ours MB", "Storm MB", "Storm MB / ours", "paper s", "load after"]
CRITERION = (f"fewer than {TRIVIAL_VALUES:,} distinct V̂_0 values over all product states "
             f"(most are exactly 0 or 1 and both tools prune them), or Storm's median below "
             f"{TRIVIAL_STORM_S} s (fixed per-call costs dominate)")


def label(r: dict[str, Any]) -> str:
    return f"dubins {r['size']}x{r['parts']}" if r["kind"] == "dubins" else \
        f"integrator n={r['size']}"


def _t(r: dict[str, Any], key: str) -> Timing | None:
    return Timing(**r[key]) if r.get(key) else None


def trivial(r: dict[str, Any]) -> bool | None:
    """The near-trivial criterion (:data:`CRITERION`); None when ours did not run."""
    if "distinct" not in r:
        return None
    storm = _t(r, "storm")
    return r["distinct"] < TRIVIAL_VALUES or (storm is not None and
                                              storm.median < TRIVIAL_STORM_S)


def speedup(r: dict[str, Any], key: str = "ours1") -> float | None:
    """Storm's median / ours' median (``key``: ours1 or ours2)."""
    storm, ours = _t(r, "storm"), _t(r, key)
    return None if storm is None or ours is None else storm.median / ours.median


def cells(r: dict[str, Any]) -> list[str]:
    """One table row."""
    one, two, storm = _t(r, "ours1"), _t(r, "ours2"), _t(r, "storm")
    flag = trivial(r)
    ns = "-" if one is None else \
        f"{one.median / H / (r['nnz'] * r['live']) * 1e9:.2f}"
    dash = "-"
    return [label(r), r["dfa"], f"{r['z']}/{r['live']}", f"{r['nnz']:,}", f"{r['entries']:,}",
            str(r.get("distinct", dash)), dash if flag is None else ("yes" if flag else "no"),
            "1/1" if storm else ("1/-" if one else "-"),
            one.text(3) if one else dash, ns, storm.text(3) if storm else dash,
            ratio(storm.median if storm else None, one.median if one else None),
            two.text(3) if two else dash,
            ratio(storm.median if storm else None, two.median if two else None),
            f"{r['diff']:.1e}" if storm else dash, f"{r['ours_mb']:.0f}" if one else dash,
            f"{r['storm_mb']:.0f}" if storm else dash,
            ratio(r.get("storm_mb"), r.get("ours_mb")),
            str(PAPER.get((r["kind"], r["size"], r["parts"]), dash)), r["load_after"]]


def _span(values: list[float], unit: str = "x", digits: int = 2) -> str:
    """``lo-hi`` of ``values`` (one value when they agree to the digits shown)."""
    if not values:
        return "none"
    lo, hi = f"{min(values):.{digits}f}", f"{max(values):.{digits}f}"
    return f"{lo}{unit}" if lo == hi else f"{lo}-{hi}{unit}"


def _range_fact(rows: list[dict[str, Any]], dfa: str, key: str) -> str:
    """Storm / ours over the non-trivial rows of ``dfa`` where both ran."""
    picked = [r for r in rows if r["dfa"] == dfa and trivial(r) is False and speedup(r)]
    ratios = [speedup(r, key) or 0.0 for r in picked]
    return f"{_span(ratios)} over the {len(picked)} non-trivial {dfa} rows"


def _bltl_fact(rows: list[dict[str, Any]]) -> str:
    """Per integrator size, Storm / ours (1 thread) on the 43-state task, or why not."""
    parts = []
    for r in (r for r in rows if r["dfa"] == BLTL):
        s = speedup(r)
        if s is None:
            parts.append(f"n={r['size']}: Storm not run ({r.get('storm_short', 'failed')})")
        else:
            storm, one = _t(r, "storm"), _t(r, "ours1")
            parts.append(f"n={r['size']}: {s:.2f}x ({storm.median:.2f} s against "  # type: ignore[union-attr]
                         f"{one.median:.2f} s)")  # type: ignore[union-attr]
    return "; ".join(parts) or "not run"


def _ratio_facts(rows: list[dict[str, Any]]) -> dict[str, str]:
    """Storm / ours ranges (1 and 2 threads), the rows at >= 3x and those below."""
    both = [r for r in rows if speedup(r) is not None]
    real = [r for r in both if trivial(r) is False]
    facts = {f"ratio_{threads}_{key}": _range_fact(rows, dfa, ours)
             for threads, ours in (("1thread", "ours1"), ("2threads", "ours2"))
             for key, dfa in (("reach_avoid", "reach-avoid"), ("sequence", "sequence"))}
    everything = [speedup(r) or 0.0 for r in both]
    return facts | {
        "ratio_1thread_all_rows": f"{_span(everything)} over all {len(both)} rows Storm "
                                  "ran, near-trivial ones included",
        "rows_at_3x": f"{sum((speedup(r) or 0) >= 3 for r in real)} of the {len(real)} "
                      f"non-trivial rows Storm ran ({sum(x >= 3 for x in everything)} of all "
                      f"{len(both)})",
        "below_3x": "; ".join(f"{label(r)} {r['dfa']} {speedup(r):.2f}x" for r in real
                              if (speedup(r) or 0) < 3) or "none",
        "bltl_43_ratio": _bltl_fact(rows),
        "bltl_43_range": _range_fact(rows, BLTL, "ours1")}


def _memory_facts(rows: list[dict[str, Any]]) -> dict[str, str]:
    both = [r for r in rows if speedup(r) is not None]
    memory = {dfa: [r["storm_mb"] / r["ours_mb"] for r in both if r["dfa"] == dfa]
              for dfa in (*(name for name, _ in FORMULAS), BLTL)}
    every = list(itertools.chain(*memory.values()))
    per = ", ".join(f"{dfa} {_span(v)}" for dfa, v in memory.items() if v)
    bpe = [r["storm_mb"] * 2**20 / r["entries"] for r in both if r["entries"] > 10**7]
    return {"memory_ratio": f"{_span(every)} ({len(both)} rows; {per})" if both else
                            "none (Storm did not run)",
            "storm_bytes_per_entry": f"{_span(bpe, ' B')} (rows above 10M entries; the "
                                     f"skip rule assumes {STORM_BYTES_PER_ENTRY} B)"}


def summary(rows: list[dict[str, Any]]) -> tuple[list[str], dict[str, str]]:
    """The notes and the facts of the table."""
    both = [r for r in rows if speedup(r) is not None]
    ns = [_t(r, "ours1").median / H / (r["nnz"] * r["live"]) * 1e9  # type: ignore[union-attr]
          for r in both if trivial(r) is False]
    facts = _ratio_facts(rows) | _memory_facts(rows) | {
        "trivial_rows": "; ".join(f"{label(r)} {r['dfa']} ({r['distinct']} values)"
                                  for r in rows if trivial(r)) or "none",
        "trivial_criterion": CRITERION,
        "max_diff": f"{max((r['diff'] for r in both), default=0):.1e}",
        "ns_per_entry_step": f"{_span(ns, ' ns')} per stored entry, live DFA state and step "
                             "(ours, 1 thread, non-trivial rows)"}
    notes = [f"trivial? = yes (near-trivial) when {CRITERION}; such rows stay out of every "
             "summary range", f"1 thread: {facts['ratio_1thread_reach_avoid']}; "
             f"{facts['ratio_1thread_sequence']}; 43-state task: {facts['bltl_43_ratio']}; "
             f"all rows: {facts['ratio_1thread_all_rows']}",
             f"2 threads (ours only; never in the 1-thread ratios): "
             f"{facts['ratio_2threads_reach_avoid']}; {facts['ratio_2threads_sequence']}",
             f"at >= 3x on one thread: {facts['rows_at_3x']}; non-trivial rows below 3x: "
             f"{facts['below_3x']}",
             f"Storm's memory / ours: {facts['memory_ratio']}; Storm's peak per stored "
             f"entry: {facts['storm_bytes_per_entry']}",
             f"near-trivial rows: {facts['trivial_rows']}"]
    if any(r.get("same_values") is False for r in rows):
        notes.append("WARNING: dp_plan's values differ between 1 and 2 threads")
    return notes, facts


def dp_table(quick: bool, repeats: int) -> int:
    """Print and write benchmarks/results/dp.md (one process per case)."""
    cases = [c for c in CASES if not (quick and c in LARGEST)]
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    for kind, size, parts in cases:
        out, error = _child(["--case", kind, str(size), str(parts), "--repeats", str(repeats),
                             *(["--quick"] if quick else [])])
        if error:
            notes.append(f"{kind} {size}x{parts}: {error}")
        rows += out or []
    notes += [f"{label(r)} {r['dfa']}: {r['storm_note']}" for r in rows if "storm_note" in r]
    more, facts = summary(rows)
    notes += [*more, f"{repeats} runs of each tool (min / median), side by side in one "
              f"process per case; ratios are of the medians; H = {H}; Storm's model build "
              "is not timed"]
    emit("dp", f"DP over the product, H = {H}: nsverify vs Storm 2.0 (fair model), one "
         "thread each", COLUMNS, [cells(r) for r in rows], notes, facts=facts,
         threads=COMPARED_THREADS, repeats=f"{repeats} runs of every timed cell (min / median)")
    return 0


@dataclass(frozen=True)
class Alg6Options:
    """How ``dp.py --alg6`` times: runs per cell, dp_plan's threads, whether to add the
    compact step, and the largest n whose full model is planned too."""

    repeats: int = 3
    threads: int = 1
    compact: bool = False
    full_max: int = 8

    def argv(self) -> list[str]:
        return ["--repeats", str(self.repeats), "--threads", str(self.threads),
                "--full-max", str(self.full_max), *(["--compact"] if self.compact else [])]


def run_alg6_case(n: int, opt: Alg6Options) -> dict[str, Any]:
    """Table II with I = 25 (issue 12): the DP over the Alg. 6 model of integrator_n{n}
    (the spec's own task and ``!obs U goal``), then over its full model (the spec's task,
    for n <= ``opt.full_max``)."""
    from _alg6 import selection

    from nsverify.abstraction import build_mdp
    from nsverify.planning import dp_plan

    task, parts = selection(n)
    plans = {p.name: p for p in plannings("integrator", task)}
    spec, reach = plans[BLTL], plans["reach-avoid"]
    out: dict[str, Any] = {"cells": task.state_grid.n_cells, "z_spec": spec.dfa.n_states,
                           "z_reach": reach.dfa.n_states, "threads": opt.threads}

    def run(mdp: FiniteMDP, p: Planning, **extra: Any) -> dict[str, Any]:
        return asdict(timed(lambda: dp_plan(mdp, p.dfa, p.labels, p.horizon,
                                            threads=opt.threads, **extra), opt.repeats)[0])

    mdp = build_mdp(task, partitions=parts)
    out["compact_default"] = bool(mdp.available.mean() <= 0.1)
    out["alg6_spec"], out["alg6_reach"] = run(mdp, spec), run(mdp, reach)
    if opt.compact:
        out["alg6_compact"] = run(mdp, spec, compact=True)
    del mdp
    gc.collect()
    if n <= opt.full_max:
        out["full_spec"] = run(build_mdp(task), spec)
    return out


ALG6_COLUMNS = ["n", "cells", "Z spec", "threads", "Alg. 6 DP s (spec task)",
                "full DP s (spec task)", "Alg. 6 / full", "Z reach-avoid",
                "Alg. 6 DP s (!obs U goal)", "paper s", "Alg. 6 (spec task) / paper",
                "Alg. 6 (!obs U goal) / paper"]


def _alg6_cells(n: int, r: dict[str, Any], paper: float) -> list[str]:
    spec, reach = Timing(**r["alg6_spec"]), Timing(**r["alg6_reach"])
    full = Timing(**r["full_spec"]) if "full_spec" in r else None
    row = [f"n={n}", f"{r['cells']:,}", str(r["z_spec"]), str(r["threads"]), spec.text(),
           full.text() if full else "not run (--full-max)",
           ratio(spec.median, full.median if full else None), str(r["z_reach"]),
           reach.text(3), f"{paper}", ratio(spec.median, paper, 4),
           ratio(reach.median, paper, 4)]
    if "alg6_compact" in r:
        row.append(Timing(**r["alg6_compact"]).text())
    return row


def table2(measured: dict[int, dict[str, Any]]) -> str:
    """README's Table II with I = 25 (Markdown): Alg. 6 build (abstraction_alg6.json, its
    medians) beside the Alg. 6 DP (these medians) and the paper."""
    from _alg6 import PAPER as PAPER2
    from harness import RESULTS

    path = RESULTS / "abstraction_alg6.json"
    facts = json.loads(path.read_text())["facts"] if path.exists() else {}
    lines = ["| n | cells | Alg. 6 build s | paper build s | ours / paper | Alg. 6 DP s "
             "| paper DP s | ours / paper |", "|" + "---:|" * 8]
    for n, r in measured.items():
        cells_, build, dp = PAPER2[n]
        ours = facts.get(f"alg6_build_n{n}")
        spec = Timing(**r["alg6_spec"]).median
        lines.append(f"| {n} | {cells_:,} | {ours or '-'} | {build} | "
                     f"{ratio(float(ours), build, 3).rstrip('x') if ours else '-'} | "
                     f"{spec:.2f} | {dp} | {ratio(spec, dp, 3).rstrip('x')} |")
    return "\n".join(lines)


def _alg6_facts(measured: dict[int, dict[str, Any]]) -> dict[str, str]:
    from _alg6 import PAPER as PAPER2

    spec = {n: Timing(**r["alg6_spec"]) for n, r in measured.items()}
    reach = {n: Timing(**r["alg6_reach"]) for n, r in measured.items()}
    full = {n: Timing(**r["full_spec"]) for n, r in measured.items() if "full_spec" in r}
    over = [spec[n].median / PAPER2[n][2] for n in spec]
    reach_over = [reach[n].median / PAPER2[n][2] for n in reach]
    facts = {f"alg6_dp_n{n}": f"{t.median:.2f} s (min / median {t.text()})"
             for n, t in spec.items()}
    facts |= {f"full_dp_n{n}": f"{t.median:.2f} s (min / median {t.text()})"
              for n, t in full.items()}
    facts |= {"alg6_dp_over_paper": f"{_span(over, 'x', 3)} (n = {', '.join(map(str, spec))})",
              "alg6_dp_meets_1_20": ", ".join(f"n={n}" for n, o in zip(spec, over,
                                                                          strict=True)
                                              if o <= 0.05) or "none",
              "alg6_over_full_dp": _span([spec[n].median / full[n].median for n in full]),
              "alg6_reach_dp": _span([t.median for t in reach.values()], " s", 3),
              "alg6_reach_over_paper": f"{_span(reach_over, 'x', 4)} (1/{1 / max(reach_over):.0f}"
                                       " or less)" if reach_over else "none",
              "table2_alg6": table2(measured)}
    return facts


def _alg6_notes(opt: Alg6Options, default: str) -> list[str]:
    return ["spec task: the spec's own F[0,20] goal & G[0,20] !obs, H = 20 (its DFA counts "
            "steps); !obs U goal: the 3-state reach-avoid DFA of dp.md, H = 20",
            "Alg. 6 model: I = 25 of the 100 partitions per cell (benchmarks/_alg6.py); "
            f"dp_plan's default step on it: {default} (compact only when at most a tenth "
            "of the rows are built; --compact adds the compact step)",
            f"full model planned for n <= {opt.full_max} (--full-max; the full model's "
            "reach-avoid DP is in dp.md)",
            f"dp_plan(threads={opt.threads}), BLAS/OpenMP limited to 1; {opt.repeats} runs "
            "of each (min / median); ratios are of the medians; the paper: one i9 core, its "
            "machine",
            "the README's Table II (fact table2_alg6) joins the Alg. 6 build medians of "
            "abstraction_alg6.json, as last written, with these DP medians"]


def alg6_table(quick: bool, opt: Alg6Options) -> int:
    """Print and write benchmarks/results/dp_alg6.md (one process per case)."""
    from _alg6 import NEAREST, PAPER, SIZES, imitation_network

    measured, notes = {}, []
    for n in [s for s in SIZES if not (quick and s == 10)]:
        imitation_network(n)  # made (untimed) and cached before the timed process
        out, error = _child(["--alg6-case", str(n), *opt.argv()])
        if error:
            notes.append(f"n={n}: {error}")
        else:
            measured[n] = out
    columns = ALG6_COLUMNS + (["Alg. 6 DP s (spec task, compact step)"] if opt.compact else [])
    default = "compact" if any(r["compact_default"] for r in measured.values()) else "dense"
    emit("dp_alg6", f"Table II, Alg. 6 with I = {NEAREST}: DP time (assign controller "
         "partitions)", columns, [_alg6_cells(n, r, PAPER[n][2]) for n, r in measured.items()],
         notes + _alg6_notes(opt, default), facts=_alg6_facts(measured),
         threads=f"dp_plan(threads={opt.threads}); BLAS/OpenMP 1 (limit_threads(1))",
         repeats=opt.repeats)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the two largest cases")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each timed cell")
    parser.add_argument("--case", nargs=3, metavar=("KIND", "SIZE", "PARTITIONS"),
                        help=argparse.SUPPRESS)
    parser.add_argument("--alg6", action="store_true",
                        help="Table II with Alg. 6, I = 25, beside the full model (issue 12)")
    parser.add_argument("--threads", type=int, default=1,
                        help="--alg6: dp_plan's threads (default 1, like the paper's core)")
    parser.add_argument("--compact", action="store_true",
                        help="--alg6: also time the compact step on the Alg. 6 model")
    parser.add_argument("--full-max", type=int, default=8,
                        help="--alg6: plan the full model too up to this n (default 8)")
    parser.add_argument("--alg6-case", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    limit_threads(1)  # this process and (through the environment) every case process
    opt = Alg6Options(args.repeats, args.threads, args.compact, args.full_max)
    if args.alg6_case:
        print(json.dumps(run_alg6_case(args.alg6_case, opt)))
        return 0
    if args.alg6:
        return alg6_table(args.quick, opt)
    if args.case:
        print(json.dumps(run_case(args.case[0], int(args.case[1]), int(args.case[2]),
                                  args.repeats, QUICK_STORM_ENTRIES if args.quick else None)))
        return 0
    return dp_table(args.quick, args.repeats)


if __name__ == "__main__":
    sys.exit(main())
