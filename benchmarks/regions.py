"""Region enumeration and check-library benchmark (issue 4).

1. Enumeration throughput on random 3-input networks (1x16, 1x32, 2x16) over [-1,1]^3:
   nsverify's vertex-splitting enumerator against an independent LP-based splitting
   enumerator (depth-first over neurons; a branch exists iff an LP finds a Chebyshev
   ball of radius > 1e-9 in it; HiGHS through scipy), measured in this run.  Region
   counts must agree.
2. The paper's Study-2 shape: 658 random 3-6-1 networks on Dubins cells, enumeration
   alone per network, and ``check-library --project`` (enumerate + LP + exact check +
   certificate) with 2 workers.

Run:  python benchmarks/regions.py [--quick]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.optimize import linprog

from nsverify.nn import ReluNetwork, random_library, save_library
from nsverify.spec import load_task
from nsverify.verify import enumerate_regions

ROOT = Path(__file__).resolve().parents[1]


def random_net(sizes: tuple[int, ...], seed: int) -> ReluNetwork:
    rng = np.random.default_rng(seed)
    return ReluNetwork.from_layers([(rng.normal(0, 1, (sizes[i + 1], sizes[i])),
                                     rng.normal(0, 0.5, sizes[i + 1]))
                                    for i in range(len(sizes) - 1)])


class LPEnumerator:
    """Reference: split on every neuron, keep a branch iff an LP says it is full-dimensional."""

    def __init__(self, net: ReluNetwork, lo: np.ndarray, hi: np.ndarray) -> None:
        self.net, self.lo, self.hi, self.lps = net, lo, hi, 0

    def _feasible(self, rows: list[tuple[np.ndarray, float]]) -> bool:
        """Rows (a, c) mean a·x + c >= r ||a||; is there a ball of radius > 1e-9?"""
        n = len(self.lo)
        a_ub = [np.append(-a, np.linalg.norm(a)) for a, _ in rows]
        b_ub = [c for _, c in rows]
        for d in range(n):
            for sign, bound in ((1, self.hi[d]), (-1, -self.lo[d])):
                e = np.zeros(n + 1)
                e[d], e[n] = sign, 1
                a_ub.append(e)
                b_ub.append(bound)
        cost = np.zeros(n + 1)
        cost[-1] = -1
        self.lps += 1
        res = linprog(cost, A_ub=np.array(a_ub), b_ub=np.array(b_ub),
                      bounds=[(None, None)] * n + [(0, 1)], method="highs")
        return bool(res.status == 0 and -res.fun > 1e-9)

    def count(self) -> int:
        n = len(self.lo)
        stack = [(0, 0, np.eye(n), np.zeros(n), [], "")]
        found = 0
        while stack:
            layer, j, a, c, rows, bits = stack.pop()
            if layer == len(self.net.weights) - 1:
                found += 1
                continue
            w, b = self.net.weights[layer], self.net.biases[layer]
            if j == len(w):
                on = np.array([bit == "1" for bit in bits[-len(w):]], dtype=float)
                stack.append((layer + 1, 0, (w @ a) * on[:, None], (w @ c + b) * on, rows, bits))
                continue
            za, zc = w[j] @ a, float(w[j] @ c + b[j])
            for sign, bit in ((1.0, "1"), (-1.0, "0")):
                new = [*rows, (sign * za, sign * zc)]  # sign*(za x + zc) >= r ||za||
                if not np.any(za):
                    if (zc > 0) == (bit == "1"):
                        stack.append((layer, j + 1, a, c, rows, bits + bit))
                    continue
                if self._feasible(new):
                    stack.append((layer, j + 1, a, c, new, bits + bit))
        return found


def throughput(quick: bool) -> list[list[str]]:
    rows = []
    lo, hi = -np.ones(3), np.ones(3)
    for sizes in ((3, 16, 1), (3, 32, 1), (3, 16, 16, 1)):
        nets = [random_net(sizes, s) for s in range(2 if quick else 4)]
        start = time.perf_counter()
        ours = [len(enumerate_regions(net, lo, hi)) for net in nets]
        t_ours = time.perf_counter() - start
        ref_nets = nets[:1]
        start = time.perf_counter()
        refs = [LPEnumerator(net, lo, hi) for net in ref_nets]
        counts = [r.count() for r in refs]
        t_ref = time.perf_counter() - start
        lps = sum(r.lps for r in refs)
        rows.append(["x".join(map(str, sizes[1:-1])), str(sum(ours)), f"{sum(ours) / t_ours:,.0f}",
                     str(counts[0]), "yes" if counts[0] == ours[0] else "NO",
                     f"{counts[0] / t_ref:,.0f}", f"{lps / t_ref:,.0f}",
                     f"{(counts[0] / t_ref) and (sum(ours) / t_ours) / (counts[0] / t_ref):.0f}x"])
    return rows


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
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    from rich.console import Console
    from rich.table import Table

    console = Console(width=200)
    t1 = Table(title="Region enumeration on [-1,1]^3: nsverify vs LP-based splitting (HiGHS)")
    for col in ("hidden", "regions", "ours regions/s", "LP regions (net 0)", "counts agree",
                "LP regions/s", "LPs/s", "speed-up"):
        t1.add_column(col, justify="right")
    for row in throughput(args.quick):
        t1.add_row(*row)
    console.print(t1)
    t2 = Table(title="Study-2 library: enumeration and check-library --project (2 workers)")
    for col in ("library", "regions", "enum ms/network", "regions/s", "check-library s",
                "all certified"):
        t2.add_column(col, justify="right")
    with tempfile.TemporaryDirectory() as tmp:
        for row in study2(Path(tmp)):
            t2.add_row(*row)
    console.print(t2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
