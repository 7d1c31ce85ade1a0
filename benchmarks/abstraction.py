"""Symbolic-model construction benchmark (issue 3), beside the paper's Table I/II.

Cases: all nine grids of the paper's Table I -- Dubins with 1000, 2197 and 4096 cells x
100, 324 and 900 controller partitions (sigma = 0.1 cell width, truncation 1e-6) -- and
integrator chains n = 2..10 with 100 partitions (the shipped specs).  Each case runs in
a fresh process with ``limit_threads(1)`` (the build is single-threaded; BLAS/OpenMP are
held to one thread, like the paper's one core), building Σ̂ ``--repeats`` times (min /
median; each model is dropped before the next build), so its peak RSS is its own;
"RSS - base" subtracts the interpreter with numpy/scipy loaded, to compare with the
memory target (<= 2.5 x the final matrix + 100 MB).  The paper's figures are its own
machine's (Table I: Dubins; Table II: integrators, where the partition count is not
given); they are printed beside ours for scale, not as a same-machine ratio.

Run:  python benchmarks/abstraction.py [--quick] [--repeats 3]
      python benchmarks/abstraction.py --alg6 [--quick] [--repeats 3]   (Table II, Alg. 6)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent))
from harness import Timing, emit, limit_threads, ratio, timed

ROOT = Path(__file__).resolve().parents[1]
PAPER = {("dubins", 1000, 100): 10.1, ("dubins", 1000, 324): 11.3,
         ("dubins", 1000, 900): 13.3, ("dubins", 2197, 100): 41.6,
         ("dubins", 2197, 324): 44.7, ("dubins", 2197, 900): 51.3,
         ("dubins", 4096, 100): 145.6, ("dubins", 4096, 324): 151.2,
         ("dubins", 4096, 900): 164.6,
         ("integrator", 2, 100): 2.1, ("integrator", 4, 100): 9.4,
         ("integrator", 6, 100): 70.3, ("integrator", 8, 100): 311.2,
         ("integrator", 10, 100): 1581.9}
TWO_PI = 6.283185307179586
TABLE1 = [("dubins", cells, parts) for cells in (1000, 2197, 4096) for parts in (100, 324, 900)]
LARGEST = (("dubins", 4096, 900), ("integrator", 10, 100))
THREADS = ("1 (limit_threads(1) in every case process: BLAS/OpenMP via threadpoolctl and "
           "the thread variables; the build itself is single-threaded)")


def dubins_spec(side: int, partitions: int) -> str:
    k = {100: (1, 4, 25), 324: (3, 4, 9), 900: (3, 4, 25)}[partitions]
    wx, wt = 5.0 / side, TWO_PI / side
    return f"""
name = "bench_dubins_{side}_{partitions}"
[state_space]
lower = [0.0, 0.0, 0.0]
upper = [5.0, 5.0, {TWO_PI}]
cells = [{side}, {side}, {side}]
periodic = [false, false, true]
[controller_space]
lower = [[-0.1, -0.1, -0.1, -1.5]]
upper = [[0.1, 0.1, 0.1, 1.5]]
cells = [[{k[0]}, {k[0]}, {k[1]}, {k[2]}]]
[dynamics]
model = "dubins"
params = {{ v = 0.3, dt = 1.0 }}
noise_std = [{0.1 * wx}, {0.1 * wx}, {0.1 * wt}]
[propositions]
goal = [ {{ lower = [4.0, 4.0, 0.0], upper = [5.0, 5.0, {TWO_PI}] }} ]
[task]
formula = "F[0,20] goal"
horizon = 20
initial = [ {{ lower = [0.0, 0.0, 0.0], upper = [5.0, 5.0, {TWO_PI}] }} ]
probability = 0.9
"""


def _stats(mdp: Any) -> dict[str, float]:
    """What the table reports of a model (the model itself is then dropped)."""
    import numpy as np

    m = mdp.matrix
    return {"nnz": mdp.nnz, "lost_mean": float(np.mean(mdp.lost)),
            "truncated_max": float(np.max(mdp.lost - mdp.outside)),
            "matrix_mb": (m.data.nbytes + m.indices.nbytes + m.indptr.nbytes) / 2**20}


def _threads() -> str:
    """The BLAS/OpenMP thread limit in force here (the build has no pool of its own)."""
    return os.environ.get("OMP_NUM_THREADS", "unlimited")


def run_case(kind: str, size: int, partitions: int, repeats: int) -> dict[str, Any]:
    from nsverify.abstraction import KernelOptions, build_mdp
    from nsverify.spec import load_task, loads_task

    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if kind == "dubins":
        task = loads_task(dubins_spec(round(size ** (1 / 3)), partitions))
    else:
        task = load_task(ROOT / "specs" / f"integrator_n{size}.toml")
    options = KernelOptions(truncation=1e-6)
    timing, stats = timed(lambda: _stats(build_mdp(task, options=options)), repeats)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"cells": task.state_grid.n_cells, "partitions": task.controller_grid.n_partitions,
            "build": asdict(timing), **stats, "peak_mb": peak,  # type: ignore[dict-item]
            "base_mb": base, "threads": _threads()}


def run_alg6_case(n: int, repeats: int) -> dict[str, Any]:
    """Table II with I = 25 (issue 12): Alg. 6 (selection + the selected rows) against the
    full build of integrator_n{n}, in this process, each ``repeats`` times."""
    from _alg6 import imitation, select

    from nsverify.abstraction import build_mdp

    task, net = imitation(n)
    parts = select(task, net)
    sub = build_mdp(task, partitions=parts)
    rows, nnz_alg6 = int(sub.available.sum()), sub.nnz
    del sub
    selection, _ = timed(lambda: select(task, net), repeats)
    alg6, _ = timed(lambda: build_mdp(task, partitions=select(task, net)).nnz, repeats)
    full, nnz = timed(lambda: build_mdp(task).nnz, repeats)
    return {"cells": task.state_grid.n_cells, "partitions": task.controller_grid.n_partitions,
            "rows": rows, "select": asdict(selection), "alg6": asdict(alg6),
            "nnz_alg6": nnz_alg6, "full": asdict(full), "nnz_full": nnz,
            "threads": _threads()}


def _child(args: list[str]) -> dict[str, Any]:
    out = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def _span(values: list[float], digits: int = 2, unit: str = "") -> str:
    """``lo-hi`` of ``values`` (one value when they agree to the digits shown)."""
    if not values:
        return "none"
    lo, hi = f"{min(values):.{digits}f}", f"{max(values):.{digits}f}"
    return f"{lo}{unit}" if lo == hi else f"{lo}-{hi}{unit}"


def label(kind: str, size: int, parts: int) -> str:
    return f"{kind} n={size}" if kind == "integrator" else f"dubins {size}x{parts}"


def _alg6_row(n: int, r: dict[str, Any]) -> list[str]:
    from _alg6 import NEAREST
    from _alg6 import PAPER as PAPER2

    cells, build, _ = PAPER2[n]
    alg6, full, select = (Timing(**r[k]) for k in ("alg6", "full", "select"))
    return [f"n={n}", f"{r['cells']:,}", str(r["partitions"]), str(NEAREST), f"{r['rows']:,}",
            str(r["threads"]), select.text(3), alg6.text(), full.text(),
            ratio(alg6.median, full.median),
            f"{NEAREST / r['partitions']:.2f}", ratio(r["nnz_alg6"], r["nnz_full"]),
            f"{build}", ratio(alg6.median, build, 4), f"{cells:,}"]


def _alg6_facts(measured: dict[int, dict[str, Any]]) -> dict[str, str]:
    from _alg6 import PAPER as PAPER2

    alg6 = {n: Timing(**r["alg6"]).median for n, r in measured.items()}
    full = {n: Timing(**r["full"]).median for n, r in measured.items()}
    over = {n: alg6[n] / PAPER2[n][1] for n in alg6}
    facts = {f"alg6_build_n{n}": f"{t:.2f}" for n, t in alg6.items()}
    facts |= {f"full_build_n{n}": f"{t:.2f}" for n, t in full.items()}
    facts |= {
        "alg6_over_full": f"{_span([alg6[n] / full[n] for n in alg6])} "
                          f"(n = {', '.join(map(str, alg6))}; medians)",
        "nnz_alg6_over_full": _span([r["nnz_alg6"] / r["nnz_full"]
                                     for r in measured.values()]),
        "alg6_over_paper": _span(list(over.values()), 4),
        "alg6_meets_1_20": ", ".join(f"n={n}" for n, o in over.items() if o <= 0.05)
                           or "none"}
    return facts


def alg6_table(quick: bool, repeats: int) -> int:
    """Print and write benchmarks/results/abstraction_alg6.md (one process per case)."""
    from _alg6 import NEAREST, SIZES, imitation_network

    measured = {}
    for n in [s for s in SIZES if not (quick and s == 10)]:
        imitation_network(n)  # made (untimed) and cached before the timed process
        measured[n] = _child(["--alg6-case", str(n), "--repeats", str(repeats)])
    emit("abstraction_alg6", f"Table II, Alg. 6 with I = {NEAREST}: build time of Σ̂ (one "
         "process, one thread)",
         ["n", "cells", "M", "I", "rows built", "threads", "selection s", "Alg. 6 build s",
          "full build s", "Alg. 6 / full", "I / M", "nonzeros Alg. 6 / full",
          "paper build s", "ours / paper", "paper cells"],
         [_alg6_row(n, r) for n, r in measured.items()],
         ["Alg. 6 build = choosing the I partitions per cell (network at every cell centre) "
          "+ building their rows; full = every (q, P) row",
          f"{repeats} builds of each (min / median); ratios are of the medians",
          "the build time follows the stored nonzeros, not the rows: the rows the network "
          "selects keep their mass inside X (more entries each) more than the average row",
          "imitation networks: benchmarks/_alg6.py (expert DP + 2x64 imitation, untimed)"],
         facts=_alg6_facts(measured), threads=THREADS, repeats=repeats)
    return 0


def _row(kind: str, size: int, parts: int, r: dict[str, Any]) -> list[str]:
    build = Timing(**r["build"])
    extra = r["peak_mb"] - r["base_mb"]
    growth = extra / r["matrix_mb"]  # RSS growth per matrix byte, as measured
    paper = PAPER.get((kind, size, parts))
    return [label(kind, size, parts), str(r["cells"]), str(r["partitions"]), f"{r['nnz']:,}",
            str(r["threads"]), build.text(),
            f"{build.median / r['nnz'] * 1e6:.3f}", f"{r['lost_mean']:.2e}",
            f"{r['truncated_max']:.1e}", f"{r['matrix_mb']:.0f}", f"{extra:.0f}",
            f"{growth:.2f}" if math.isfinite(growth) else "-",
            "-" if paper is None else str(paper),
            "-" if paper is None else f"{build.median / paper:.3f}"]


def _facts(results: list[tuple[tuple[str, int, int], dict[str, Any]]]) -> dict[str, str]:
    per_entry = [Timing(**r["build"]).median / r["nnz"] * 1e6 for _, r in results]
    over = {case: Timing(**r["build"]).median / PAPER[case] for case, r in results
            if case in PAPER}
    over_memory = [label(*c) for c, r in results
                   if r["peak_mb"] - r["base_mb"] > 2.5 * r["matrix_mb"] + 100]
    table1 = [o for c, o in over.items() if c[0] == "dubins"]
    table2 = [o for c, o in over.items() if c[0] == "integrator"]
    largest = max(results, key=lambda cr: cr[1]["nnz"])
    return {"us_per_entry": f"{_span(per_entry, 2, ' µs')} per stored entry over the "
                            f"{len(results)} rows (medians)",
            "ours_over_paper": _span(list(over.values()), 3),
            "ours_over_paper_table1": _span(table1, 3),
            "ours_over_paper_table2": _span(table2, 3),
            "memory_target": "met on every row" if not over_memory else
                             f"missed on {len(over_memory)} of {len(results)} rows: "
                             + ", ".join(over_memory),
            "largest_build": f"{label(*largest[0])}: {Timing(**largest[1]['build']).text()} s"}


def table(quick: bool, repeats: int) -> int:
    cases = TABLE1 + [("integrator", n, 100) for n in (2, 4, 6, 8, 10)]
    if quick:
        cases = [c for c in cases if c not in LARGEST]
    columns = ("case", "cells", "parts", "nnz", "threads", "time s", "us/nnz", "lost mean",
               "trunc max", "matrix MB", "RSS-base MB", "(RSS-base) / matrix", "paper s",
               "ours / paper")
    results = [(case, _child(["--case", *map(str, case), "--repeats", str(repeats)]))
               for case in cases]
    facts = _facts(results)
    emit("abstraction", "Symbolic model construction (one process, one thread), the paper's "
         "build column beside", columns, [_row(*c, r) for c, r in results],
         [f"memory within 2.5 x matrix + 100 MB: {facts['memory_target']}",
          f"{repeats} builds per case (min / median); us/nnz and ours / paper use the median",
          "the paper's times are its own machine's (one i9 core): for scale, not a "
          "same-machine ratio"], facts=facts, threads=THREADS, repeats=repeats)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the two largest cases")
    parser.add_argument("--repeats", type=int, default=3, help="builds per case (min / median)")
    parser.add_argument("--case", nargs=3, metavar=("KIND", "SIZE", "PARTITIONS"),
                        help=argparse.SUPPRESS)
    parser.add_argument("--alg6", action="store_true",
                        help="Table II with Alg. 6, I = 25, beside the full build (issue 12)")
    parser.add_argument("--alg6-case", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    limit_threads(1)  # this process and (through the environment) every case process
    if args.alg6_case:
        print(json.dumps(run_alg6_case(args.alg6_case, args.repeats)))
        return 0
    if args.alg6:
        return alg6_table(args.quick, args.repeats)
    if args.case:
        print(json.dumps(run_case(args.case[0], int(args.case[1]), int(args.case[2]),
                                  args.repeats)))
        return 0
    return table(args.quick, args.repeats)


if __name__ == "__main__":
    sys.exit(main())
