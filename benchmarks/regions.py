"""Region enumeration benchmark (issues 4, 15): nsverify vs nnenum, same networks, same run.

Random 3-input networks (1x16, 1x32, 2x16, 3x16, 1x64, 2x32 hidden; weights N(0, 1),
biases N(0, 0.5)) on [-1, 1]^3, ``--networks`` of each size.  Counted: full-dimensional
regions (activation patterns whose region meets the box in a full-dimensional set).

* ours: ``enumerate_regions`` (the batched vertex-splitting core), median of
  ``--repeats`` runs over all networks of a size;
* nnenum (Bak et al.; exact star-set enumeration, one process, ``BRANCH_EXACT``, no
  specification), median of the same number of runs, in its own interpreter: set
  ``NNENUM_PYTHON`` to a Python where ``import nnenum`` works (nnenum needs swiglpk and
  termcolor); without it the nnenum columns are skipped with a note;
* the one-piece-at-a-time enumerator nsverify used before (``tests/regions_reference.py``),
  one run, for its speed and its region sets.

Region counts are compared on every network.  Region *sets* are compared on every
network against the previous enumerator, and on network 0 of each size against nnenum
(a pattern per nnenum star from the star's Chebyshev centre, one HiGHS LP each, not timed).

Run:  NNENUM_PYTHON=/path/to/python python benchmarks/regions.py [--quick] [--study2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from harness import emit, load, median_time, ratio

from nsverify.nn import ReluNetwork, random_library, save_library
from nsverify.spec import load_task
from nsverify.verify import enumerate_regions

ROOT = Path(__file__).resolve().parents[1]
SIZES = [(3, 16, 1), (3, 32, 1), (3, 16, 16, 1), (3, 16, 16, 16, 1), (3, 64, 1),
         (3, 32, 32, 1)]

# Run inside the nnenum interpreter: argv = npz of networks, repeats, "sets" or "".
NNENUM_DRIVER = r'''
import json, statistics, sys, time
import numpy as np
from threadpoolctl import threadpool_limits
from nnenum.enumerate import enumerate_network
from nnenum.network import weights_biases_to_nn
from nnenum.settings import Settings

Settings.BRANCH_MODE = Settings.BRANCH_EXACT
Settings.NUM_PROCESSES = 1
Settings.PRINT_OUTPUT = False
Settings.TIMING_STATS = False
Settings.CHECK_SINGLE_THREAD_BLAS = False
arrays = np.load(sys.argv[1])
repeats, sets = int(sys.argv[2]), sys.argv[3] == "sets"
nets = []
for i in range(int(arrays["count"])):
    layers = int(arrays[f"{i}_layers"])
    ws = [arrays[f"{i}_w{l}"] for l in range(layers)]
    bs = [arrays[f"{i}_b{l}"] for l in range(layers)]
    nets.append((ws, bs))
box = np.array([[-1.0, 1.0]] * 3)


def run(save):
    Settings.RESULT_SAVE_STARS = save
    return [enumerate_network(box, weights_biases_to_nn(ws, bs)) for ws, bs in nets]


def pattern(star, ws, bs):
    from scipy.optimize import linprog
    a = star.lpi.get_constraints_csr().toarray()
    b = np.array(star.lpi.get_rhs(), dtype=float)
    n = a.shape[1]
    norms = np.linalg.norm(a, axis=1)
    res = linprog(np.r_[np.zeros(n), -1.0], A_ub=np.c_[a, norms], b_ub=b,
                  bounds=[(-1.0, 1.0)] * n + [(0, 1)], method="highs")
    x, radius = res.x[:n], -res.fun
    bits, h = [], x
    for w, c in zip(ws[:-1], bs[:-1]):
        z = w @ h + c
        bits += ["1" if v > 0 else "0" for v in z]
        h = np.maximum(z, 0)
    return "".join(bits), radius


with threadpool_limits(limits=1):
    run(False)  # warm-up (imports, GLPK)
    times, counts = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        results = run(False)
        times.append(time.perf_counter() - start)
        counts = [r.total_stars for r in results]
    out = {"seconds": statistics.median(times), "counts": counts}
    if sets:
        (result,) = [run(True)[0]]
        ws, bs = nets[0]
        found = [pattern(s, ws, bs) for s in result.stars]
        out["patterns0"] = sorted(p for p, r in found if r > 1e-9)
        out["thin0"] = sum(r <= 1e-9 for _, r in found)
print(json.dumps(out))
'''


def random_net(sizes: tuple[int, ...], seed: int) -> ReluNetwork:
    rng = np.random.default_rng(seed)
    return ReluNetwork.from_layers([(rng.normal(0, 1, (sizes[i + 1], sizes[i])),
                                     rng.normal(0, 0.5, sizes[i + 1]))
                                    for i in range(len(sizes) - 1)])


def nnenum_python() -> tuple[str | None, str]:
    """An interpreter where nnenum imports, and why not if there is none."""
    candidates = [os.environ.get("NNENUM_PYTHON"), sys.executable]
    for python in filter(None, candidates):
        probe = subprocess.run([python, "-c", "import nnenum, swiglpk"], capture_output=True,
                               check=False)
        if probe.returncode == 0:
            return python, ""
    return None, ("nnenum not found: fetch github.com/stanleybak/nnenum, `pip install "
                  "swiglpk termcolor` and `pip install -e` it, then set NNENUM_PYTHON")


def run_nnenum(python: str, nets: list[ReluNetwork], repeats: int,
               folder: Path) -> dict[str, object]:
    arrays: dict[str, np.ndarray] = {"count": np.array(len(nets))}
    for i, net in enumerate(nets):
        arrays[f"{i}_layers"] = np.array(len(net.weights))
        for j, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
            arrays[f"{i}_w{j}"], arrays[f"{i}_b{j}"] = w, b
    path = folder / "nets.npz"
    np.savez(path, **arrays)
    proc = subprocess.run([python, "-c", NNENUM_DRIVER, str(path), str(repeats), "sets"],
                          capture_output=True, text=True, check=True, cwd=folder)
    return json.loads(proc.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def throughput(networks: int, repeats: int, sizes: list[tuple[int, ...]]) -> tuple[
        list[list[str]], list[str], bool]:
    from tests.regions_reference import enumerate_regions as previous

    python, why = nnenum_python()
    notes = [] if python else [why]
    lo, hi = -np.ones(3), np.ones(3)
    rows, met = [], True
    with tempfile.TemporaryDirectory() as tmp:
        for sizes_ in sizes:
            nets = [random_net(sizes_, s) for s in range(networks)]
            enumerate_regions(nets[0], lo, hi)  # warm-up
            t_ours, found = median_time(lambda ns=nets: [enumerate_regions(n, lo, hi)
                                                         for n in ns], repeats)
            ours = [[r.pattern for r in regions] for regions in found]  # type: ignore[union-attr]
            counts = [len(p) for p in ours]
            start = time.perf_counter()
            old = [[r.pattern for r in previous(n, lo, hi)] for n in nets]
            t_old = time.perf_counter() - start
            same_old = all(a == b for a, b in zip(ours, old, strict=True))
            total = sum(counts)
            peer = run_nnenum(python, nets, repeats, Path(tmp)) if python else None
            label = "x".join(map(str, sizes_[1:-1]))
            if peer is None:
                nn_cells = ["-", "-", "-", "-"]
                speed = None
            else:
                nn_counts = peer["counts"]
                agree = "yes" if nn_counts == counts else f"NO {nn_counts}"
                set0 = "yes" if peer["patterns0"] == sorted(ours[0]) else "NO"
                if peer.get("thin0"):
                    set0 += f" (+{peer['thin0']} thin stars)"
                nn_rate = sum(nn_counts) / peer["seconds"]
                speed = (total / t_ours) / nn_rate
                nn_cells = [f"{nn_rate:,.0f}", agree, set0, ratio(total / t_ours, nn_rate, 1)]
            met &= speed is not None and speed >= 5
            if label == "32x32":
                met &= total / t_ours >= 30_000
            rows.append([label, str(networks), f"{total:,}", f"{total / t_ours:,.0f}",
                         *nn_cells, f"{total / t_old:,.0f}",
                         "yes" if same_old else "NO", ratio(t_old, t_ours, 1), load()])
    return rows, notes, met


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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="two networks per size")
    parser.add_argument("--networks", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--study2", action="store_true",
                        help="also the Study-2 library through check-library (no peer)")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    print(f"start: {load()}")
    networks = 2 if args.quick else args.networks
    rows, notes, met = throughput(networks, max(3, args.repeats), SIZES)
    notes = [*notes, f"median of {max(3, args.repeats)} runs of each tool over all networks "
             "of a size, side by side; the previous enumerator: one run",
             "targets: >= 5x nnenum on every size and >= 30,000 regions/s on 32x32: "
             + ("met" if met else "NOT met")]
    emit("regions", "Region enumeration on [-1,1]^3: nsverify vs nnenum (regions/s)",
         ["hidden", "networks", "regions", "ours /s", "nnenum /s", "counts agree (all nets)",
          "same set as nnenum (net 0)", "ours / nnenum", "previous /s",
          "same sets as previous (all nets)", "ours / previous", "load"], rows, notes,
         started)
    if args.study2:
        with tempfile.TemporaryDirectory() as tmp:
            emit("regions_study2", "Study-2 library: enumeration and check-library --project "
                 "(2 workers; no peer, for scale)",
                 ["library", "regions", "enum ms/network", "regions/s", "check-library s",
                  "all certified"], study2(Path(tmp)), [], started)
    return 0


if __name__ == "__main__":
    sys.exit(main())
