"""Region enumeration benchmark (issues 4, 15): nsverify vs nnenum, same networks, same
run, like for like.

Random networks (weights N(0, 1), biases N(0, 0.5), seeds 0, 1, ...) on [-1, 1]^n:

* 2 inputs: 1x32, 2x16, 3x16 hidden;
* 3 inputs: 1x16, 1x32, 2x16, 3x16, 1x64, 2x32, 4x8;
* 4 inputs: 1x16, 3x8;
* 6 inputs: 1x12, 4x6;

with the number of networks per size in :data:`SIZES`: four where a network has a few
hundred to ~1,500 regions, one or two where it has ~2,000-25,000, so that the full run
(~100k regions; nnenum at ~1-2.5k regions/s, three timed runs and one untimed) stays
within ~5-8 minutes on the 2-core machine; ``--networks N`` sets every size to N.
Widths fall as inputs rise because the number of regions, and so nnenum's time, grows
with both.  Counted: full-dimensional regions (activation patterns
whose region meets the box in a full-dimensional set).

* ours: ``enumerate_regions`` (the batched vertex-splitting core) at one thread
  (``limit_threads(1)``), ``timed`` over all networks of a size (>= 3 runs, min and
  median), after one warm-up call;
* nnenum (Bak et al.; exact star-set enumeration, ``BRANCH_EXACT``, no specification)
  in its own interpreter, single process and one BLAS thread, timed by the same
  ``timed`` over the same networks (see ``benchmarks/_nnenum.py`` for its settings and
  for how its stars' activation patterns are read, untimed);
* the one-piece-at-a-time enumerator nsverify used before (``tests/regions_reference.py``),
  one run, for its speed and its region sets.

Region counts *and region sets* are compared on every network against nnenum and
against the previous enumerator.

nnenum is not on PyPI.  ``benchmarks/_nnenum.py`` says how to install it; this script
uses ``NNENUM_PYTHON`` if set, else ``/work/.peers/nnenum/bin/python`` if nnenum imports
there.  Without nnenum its columns are printed as "-" with a note.

Run:  python benchmarks/regions.py [--quick] [--networks N] [--repeats R] [--study2]
(``--quick``: one network per size, without the three largest 3-input sizes.)
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _nnenum import Layers, Peer, PeerRun, find_python
from harness import Timing, emit, limit_threads, load, ratio, timed

from nsverify.nn import ReluNetwork, random_library, save_library
from nsverify.spec import load_task
from nsverify.verify import enumerate_regions

ROOT = Path(__file__).resolve().parents[1]
# (inputs, hidden widths, networks by default)
SIZES: list[tuple[int, tuple[int, ...], int]] = [
    (2, (32,), 4), (2, (16, 16), 4), (2, (16, 16, 16), 4),
    (3, (16,), 4), (3, (32,), 2), (3, (16, 16), 2), (3, (16, 16, 16), 1), (3, (64,), 1),
    (3, (32, 32), 1), (3, (8, 8, 8, 8), 2),
    (4, (16,), 4), (4, (8, 8, 8), 2),
    (6, (12,), 2), (6, (6, 6, 6, 6), 1),
]
QUICK_SKIP = {(3, (16, 16, 16)), (3, (64,)), (3, (32, 32))}
TARGET_RATIO, TARGET_RATE, TARGET_SIZE = 5.0, 30_000, (3, (32, 32))


@dataclass(frozen=True)
class SizeResult:
    """Both tools (and the previous enumerator) on the networks of one size."""

    inputs: int
    hidden: tuple[int, ...]
    patterns: list[list[str]]      # ours, per network
    ours: Timing
    peer: PeerRun | None
    previous_s: float
    previous_same: int             # networks whose region set equals the previous one's
    load: str

    @property
    def label(self) -> str:
        """``2x16`` for two hidden layers of 16 (every size here has equal widths)."""
        return f"{len(self.hidden)}x{self.hidden[0]}"

    @property
    def regions(self) -> int:
        return sum(map(len, self.patterns))

    @property
    def rate(self) -> float:
        return self.regions / self.ours.median

    @property
    def peer_rate(self) -> float | None:
        return None if self.peer is None else sum(self.peer.counts) / self.peer.median

    @property
    def speedup(self) -> float | None:
        return None if self.peer_rate is None else self.rate / self.peer_rate

    @property
    def same_sets(self) -> int | None:
        if self.peer is None:
            return None
        return sum(a == b for a, b in zip(self.patterns, self.peer.patterns, strict=True))


def random_layers(inputs: int, hidden: tuple[int, ...], seed: int) -> Layers:
    sizes = (inputs, *hidden, 1)
    rng = np.random.default_rng(seed)
    return [(rng.normal(0, 1, (sizes[i + 1], sizes[i])), rng.normal(0, 0.5, sizes[i + 1]))
            for i in range(len(sizes) - 1)]


def pool_threads() -> str:
    """The largest thread count of this process's BLAS/OpenMP pools."""
    from threadpoolctl import threadpool_info

    return str(max((p["num_threads"] for p in threadpool_info()), default=1))


def ours(nets: list[ReluNetwork], lo: np.ndarray, hi: np.ndarray,
         repeats: int) -> tuple[Timing, list[list[str]]]:
    enumerate_regions(nets[0], lo, hi)  # warm-up
    t, found = timed(lambda: [enumerate_regions(n, lo, hi) for n in nets], repeats)
    return t, [[r.pattern for r in regions] for regions in found]  # type: ignore[union-attr]


def previous(nets: list[ReluNetwork], lo: np.ndarray, hi: np.ndarray,
             patterns: list[list[str]]) -> tuple[float, int]:
    from tests.regions_reference import enumerate_regions as reference

    start = time.perf_counter()
    old = [[r.pattern for r in reference(n, lo, hi)] for n in nets]
    seconds = time.perf_counter() - start
    return seconds, sum(a == b for a, b in zip(patterns, old, strict=True))


def measure(inputs: int, hidden: tuple[int, ...], networks: int, repeats: int,
            peer: Peer | None) -> SizeResult:
    layers = [random_layers(inputs, hidden, seed) for seed in range(networks)]
    nets = [ReluNetwork.from_layers(ls) for ls in layers]
    lo, hi = -np.ones(inputs), np.ones(inputs)
    t, patterns = ours(nets, lo, hi, repeats)
    run = peer.run(layers, repeats) if peer else None
    seconds, same = previous(nets, lo, hi, patterns)
    return SizeResult(inputs, hidden, patterns, t, run, seconds, same, load())


def row(r: SizeResult) -> list[str]:
    n, counts = len(r.patterns), [len(p) for p in r.patterns]
    head = [str(r.inputs), r.label, str(n), f"{r.regions:,}", r.ours.text(), f"{r.rate:,.0f}"]
    tail = [f"{r.regions / r.previous_s:,.0f}", f"{r.previous_same}/{n}",
            ratio(r.previous_s, r.ours.median, 1), r.load]
    if r.peer is None:
        return [*head, "-", "-", "-", "-", "-", f"{pool_threads()} / -", *tail]
    timing = Timing(r.peer.min, r.peer.median, r.peer.repeats)
    agree = f"{sum(a == b for a, b in zip(r.peer.counts, counts, strict=True))}/{n}"
    sets = f"{r.same_sets}/{n}" + (f" (+{sum(r.peer.thin)} thin stars)"
                                   if any(r.peer.thin) else "")
    if r.peer.saved != r.peer.counts:
        sets += f" (stars read {r.peer.saved})"
    peer_threads = max(int(pool.rsplit(":", 1)[1]) for pool in r.peer.threads.split(", "))
    threads = f"{pool_threads()} / {peer_threads} (1 process)"
    return [*head, timing.text(), f"{r.peer_rate:,.0f}", ratio(r.rate, r.peer_rate, 1), agree,
            sets, threads, *tail]


def facts(results: list[SizeResult], why: str) -> dict[str, str]:
    """The figures README.md may quote."""
    nets = sum(len(r.patterns) for r in results)
    rates = [r.rate for r in results]
    out = {"sizes": f"{len(results)} sizes ({nets} networks), "
                    f"{min(r.inputs for r in results)}-{max(r.inputs for r in results)} inputs",
           "ours_rate_range": f"{min(rates):,.0f}-{max(rates):,.0f} regions/s"}
    big = [r for r in results if (r.inputs, r.hidden) == TARGET_SIZE]
    out["rate_2x32"] = (f"{big[0].rate:,.0f} regions/s on 3-input 2x32 networks"
                        if big else "not measured (--quick)")
    out["threads"] = "one BLAS thread for each tool; nnenum as one process"
    peered = [r for r in results if r.speedup is not None]
    if not peered:
        absent = "not measured (nnenum not installed)"
        return {**out, **dict.fromkeys(["ratio_range", "slowest_ratio", "sets_agree",
                                        "nnenum_rate_range"], absent)}
    slow = min(peered, key=lambda r: r.speedup or 0.0)
    same = sum(r.same_sets or 0 for r in peered)
    out["ratio_range"] = (f"{slow.speedup:.1f}-{max(r.speedup or 0.0 for r in peered):.1f}x "
                          f"nnenum's regions/s over all {len(peered)} sizes")
    out["slowest_ratio"] = f"{slow.speedup:.1f}x nnenum on {slow.inputs}-input {slow.label}"
    out["sets_agree"] = (f"same region sets on all {nets} networks" if same == nets else
                         f"region sets differ on {nets - same} of {nets} networks")
    out["nnenum_rate_range"] = (f"{min(r.peer_rate or 0.0 for r in peered):,.0f}-"
                                f"{max(r.peer_rate or 0.0 for r in peered):,.0f} regions/s")
    if big and big[0].speedup is not None:
        out["rate_2x32"] += f" ({big[0].speedup:.1f}x nnenum's {big[0].peer_rate:,.0f})"
    return out


def target(results: list[SizeResult]) -> str:
    """Issue 4/15's targets, set on the 3-input sizes."""
    three = [r for r in results if r.inputs == 3]
    big = [r for r in three if (r.inputs, r.hidden) == TARGET_SIZE]
    text = (f"targets (set on the 3-input sizes): >= {TARGET_RATIO:.0f}x nnenum on every "
            f"3-input size and >= {TARGET_RATE:,} regions/s on 3-input 2x32: ")
    if not big or any(r.speedup is None for r in three):
        return text + "not checked (" + ("no nnenum" if big else "no 2x32 in this run") + ")"
    met = all((r.speedup or 0.0) >= TARGET_RATIO for r in three) and big[0].rate >= TARGET_RATE
    return text + ("met" if met else "NOT met")


def throughput(sizes: Sequence[tuple[int, tuple[int, ...], int]], repeats: int,
               networks: int | None) -> tuple[list[SizeResult], str]:
    """Every size, ours then nnenum then the previous enumerator, side by side."""
    python, why = find_python()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        peer = Peer(python, Path(tmp)) if python else None
        try:
            for inputs, hidden, count in sizes:
                start = time.perf_counter()
                results.append(measure(inputs, hidden, networks or count, repeats, peer))
                print(f"  {inputs} inputs {results[-1].label}: {results[-1].regions:,} regions, "
                      f"{time.perf_counter() - start:.0f} s, {results[-1].load}", flush=True)
        finally:
            if peer:
                peer.close()
    return results, why


def study2(folder: Path) -> list[list[str]]:
    task = load_task(ROOT / "specs" / "dubins.toml")
    rng = np.random.default_rng(0)
    total = task.state_grid.n_cells * task.controller_grid.n_partitions
    picked = rng.choice(total, 658, replace=False)
    pairs = sorted((int(r // 240), int(r % 240)) for r in picked)
    pairs, nets = random_library(task.state_grid, task.controller_grid, (6,), pairs, seed=0)
    save_library(folder / "lib", task.state_grid, task.controller_grid, pairs, nets, task.sha256)
    start = time.perf_counter()
    count = 0
    for (q, _), net in zip(pairs, nets, strict=True):
        lo, hi = task.state_grid.cell_bounds(q)
        count += len(enumerate_regions(net, lo[0], hi[0]))
    t_enum = time.perf_counter() - start
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "nsverify", "check-library", str(folder / "lib"),
                           "--spec", str(ROOT / "specs" / "dubins.toml"), "--project",
                           "-o", str(folder / "fixed"), "--workers", "2"],
                          capture_output=True, text=True, check=False)
    t_check = time.perf_counter() - start
    certified = "yes" if proc.returncode == 0 else f"NO (exit {proc.returncode})"
    return [["658 x 3-6-1 (Dubins cells)", str(count), f"{t_enum / 658 * 1e3:.2f}",
             f"{count / t_enum:,.0f}", f"{t_check:.2f}", certified]]


COLUMNS = ["inputs", "hidden", "networks", "regions", "ours s (min / median)", "ours /s",
           "nnenum s (min / median)", "nnenum /s", "ours / nnenum", "same counts as nnenum",
           "same sets as nnenum", "BLAS threads ours / nnenum", "previous /s",
           "same sets as previous", "ours / previous", "load"]


def notes(results: list[SizeResult], why: str, repeats: int) -> list[str]:
    out = [why] if why else []
    out += [f"regions/s from the median of {repeats} timed runs (min / median shown) of each "
            "tool over all networks of a size, the two tools side by side; the previous "
            "enumerator: one run",
            "ours: one thread (limit_threads(1): BLAS/OpenMP via threadpoolctl and the "
            "environment); nnenum: one process (Settings.NUM_PROCESSES = NUM_LP_PROCESSES = 1, "
            "PARALLEL_ROOT_LP = False), OMP/OPENBLAS/MKL_NUM_THREADS=1 and threadpool_limits(1), "
            "its CHECK_SINGLE_THREAD_BLAS on; the threads column is each process's largest "
            "BLAS pool",
            "same sets: a network counts when nnenum's full-dimensional stars give exactly our "
            "activation patterns (one pattern per star at a point deep inside it; untimed, "
            "see benchmarks/_nnenum.py); thin stars (Chebyshev radius <= 1e-9) are listed "
            "apart", target(results)]
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="one network per size, without the largest 3-input sizes")
    parser.add_argument("--networks", type=int, default=None, help="networks of every size")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--study2", action="store_true",
                        help="also the Study-2 library through check-library (no peer)")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    threads = limit_threads(1)
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    print(f"start: {load()}")
    repeats = max(3, args.repeats)
    sizes = [(i, h, 1) for i, h, _ in SIZES if (i, h) not in QUICK_SKIP] if args.quick \
        else SIZES
    results, why = throughput(sizes, repeats, args.networks)
    emit("regions", "Region enumeration on [-1,1]^n: nsverify vs nnenum (regions/s)",
         COLUMNS, [row(r) for r in results], notes(results, why, repeats), started,
         facts=facts(results, why),
         threads=f"ours: {threads}; nnenum: 1 process, OMP/OPENBLAS/MKL_NUM_THREADS=1, "
                 "threadpool_limits(1)",
         repeats=f"{repeats} timed runs of each tool per size (min / median); previous "
                 "enumerator 1 run; nnenum's pattern run untimed")
    if args.study2:
        with tempfile.TemporaryDirectory() as tmp:
            emit("regions_study2", "Study-2 library: enumeration and check-library --project "
                 "(2 workers; no peer, for scale)",
                 ["library", "regions", "enum ms/network", "regions/s", "check-library s",
                  "all certified"], study2(Path(tmp)), [], started)
    return 0


if __name__ == "__main__":
    sys.exit(main())
