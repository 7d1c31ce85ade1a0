"""Symbolic-model construction benchmark (issue 3), beside the paper's Table I/II.

Cases: all nine grids of the paper's Table I -- Dubins with 1000, 2197 and 4096 cells x
100, 324 and 900 controller partitions (sigma = 0.1 cell width, truncation 1e-6) -- and
integrator chains n = 2..10 with 100 partitions (the shipped specs).  Each case runs in
a fresh process so its peak RSS is its own;
"RSS - base" subtracts the interpreter with numpy/scipy loaded, to compare with the
memory target (<= 2.5 x the final matrix + 100 MB).  The paper's figures are its own
machine's (Table I: Dubins; Table II: integrators, where the partition count is not
given); they are printed beside ours for scale, not as a same-machine ratio.

Run:  python benchmarks/abstraction.py [--quick]
      python benchmarks/abstraction.py --alg6 [--quick]   (Table II with Alg. 6, I = 25)
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import time
from pathlib import Path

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


def run_case(kind: str, size: int, partitions: int) -> dict[str, float]:
    import numpy as np

    from nsverify.abstraction import KernelOptions, build_mdp
    from nsverify.spec import load_task, loads_task

    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if kind == "dubins":
        task = loads_task(dubins_spec(round(size ** (1 / 3)), partitions))
    else:
        task = load_task(ROOT / "specs" / f"integrator_n{size}.toml")
    start = time.perf_counter()
    mdp = build_mdp(task, options=KernelOptions(truncation=1e-6))
    seconds = time.perf_counter() - start
    m = mdp.matrix
    matrix_mb = (m.data.nbytes + m.indices.nbytes + m.indptr.nbytes) / 2**20
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"cells": task.state_grid.n_cells, "partitions": task.controller_grid.n_partitions,
            "nnz": mdp.nnz, "seconds": seconds, "lost_mean": float(np.mean(mdp.lost)),
            "truncated_max": float(np.max(mdp.lost - mdp.outside)),
            "matrix_mb": matrix_mb, "peak_mb": peak, "base_mb": base}


def run_alg6_case(n: int) -> dict[str, float]:
    """Table II with I = 25 (issue 12): Alg. 6 (selection + the selected rows) against the
    full build of integrator_n{n}, in this process."""
    from _alg6 import selection

    from nsverify.abstraction import build_mdp

    task, parts, select = selection(n)
    start = time.perf_counter()
    sub = build_mdp(task, partitions=parts)
    alg6 = select + time.perf_counter() - start
    rows, nnz_alg6 = int(sub.available.sum()), sub.nnz
    del sub
    start = time.perf_counter()
    nnz = build_mdp(task).nnz
    return {"cells": task.state_grid.n_cells, "partitions": task.controller_grid.n_partitions,
            "rows": rows, "select": select, "alg6": alg6, "nnz_alg6": nnz_alg6,
            "full": time.perf_counter() - start, "nnz_full": nnz}


def alg6_table(quick: bool) -> int:
    """Print and write benchmarks/results/abstraction_alg6.md (one process per case)."""
    from _alg6 import NEAREST, PAPER, SIZES, imitation_network
    from harness import emit, ratio

    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    rows = []
    for n in [s for s in SIZES if not (quick and s == 10)]:
        imitation_network(n)  # made (untimed) and cached before the timed process
        out = subprocess.run([sys.executable, __file__, "--alg6-case", str(n)],
                             capture_output=True, text=True, check=True)
        r = json.loads(out.stdout)
        cells, build, _ = PAPER[n]
        rows.append([f"n={n}", f"{r['cells']:,}", str(r["partitions"]), str(NEAREST),
                     f"{r['rows']:,}", f"{r['select']:.3f}", f"{r['alg6']:.2f}",
                     f"{r['full']:.2f}", ratio(r["alg6"], r["full"]),
                     f"{NEAREST / r['partitions']:.2f}", ratio(r["nnz_alg6"], r["nnz_full"]),
                     f"{build}", ratio(r["alg6"], build, 4), f"{cells:,}"])
    emit("abstraction_alg6", f"Table II, Alg. 6 with I = {NEAREST}: build time of Σ̂ (one "
         "process, numpy/scipy threads as configured)",
         ["n", "cells", "M", "I", "rows built", "selection s", "Alg. 6 build s",
          "full build s", "Alg. 6 / full", "I / M", "nonzeros Alg. 6 / full",
          "paper build s", "ours / paper", "paper cells"], rows,
         ["Alg. 6 build = choosing the I partitions per cell (network at every cell centre) "
          "+ building their rows; full = every (q, P) row",
          "the build time follows the stored nonzeros, not the rows: the rows the network "
          "selects keep their mass inside X (more entries each) more than the average row",
          "imitation networks: benchmarks/_alg6.py (expert DP + 2x64 imitation, untimed)"],
         started)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the two largest cases")
    parser.add_argument("--case", nargs=3, metavar=("KIND", "SIZE", "PARTITIONS"),
                        help=argparse.SUPPRESS)
    parser.add_argument("--alg6", action="store_true",
                        help="Table II with Alg. 6, I = 25, beside the full build (issue 12)")
    parser.add_argument("--alg6-case", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.alg6_case:
        print(json.dumps(run_alg6_case(args.alg6_case)))
        return 0
    if args.alg6:
        sys.path.insert(0, str(Path(__file__).parent))
        return alg6_table(args.quick)
    if args.case:
        print(json.dumps(run_case(args.case[0], int(args.case[1]), int(args.case[2]))))
        return 0
    sys.path.insert(0, str(Path(__file__).parent))
    from harness import emit, load

    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    print(f"start: {load()}")
    cases = TABLE1 + [("integrator", n, 100) for n in (2, 4, 6, 8, 10)]
    if args.quick:
        cases = [c for c in cases if c not in LARGEST]
    columns = ("case", "cells", "parts", "nnz", "time s", "us/nnz", "lost mean", "trunc max",
               "matrix MB", "RSS-base MB", "(RSS-base) / matrix", "paper s", "ours / paper")
    rows, ok = [], True
    for kind, size, parts in cases:
        out = subprocess.run([sys.executable, __file__, "--case", kind, str(size), str(parts)],
                             capture_output=True, text=True, check=True)
        r = json.loads(out.stdout)
        extra = r["peak_mb"] - r["base_mb"]
        ratio = extra / r["matrix_mb"]  # RSS growth per matrix byte, as measured
        ok &= extra <= 2.5 * r["matrix_mb"] + 100
        paper = PAPER.get((kind, size, parts))
        label = f"{kind} n={size}" if kind == "integrator" else f"dubins {size}x{parts}"
        rows.append([label, str(r["cells"]), str(r["partitions"]), f"{r['nnz']:,}",
                     f"{r['seconds']:.2f}", f"{r['seconds'] / r['nnz'] * 1e6:.3f}",
                     f"{r['lost_mean']:.2e}", f"{r['truncated_max']:.1e}",
                     f"{r['matrix_mb']:.0f}", f"{extra:.0f}",
                     f"{ratio:.2f}" if math.isfinite(ratio) else "-",
                     "-" if paper is None else str(paper),
                     "-" if paper is None else f"{r['seconds'] / paper:.3f}"])
    emit("abstraction", "Symbolic model construction (one process), the paper's build "
         "column beside", columns, rows,
         [f"memory within 2.5 x matrix + 100 MB: {'yes' if ok else 'NO'}",
          "the paper's times are its own machine's (one i9 core): for scale, not a "
          "same-machine ratio"], started)
    print(f"end: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
