"""Checker benchmark (issue 5): the 658-network Study-2 certificate on 2 cores.

Builds the library and certificate of benchmarks/regions.py (random 3-6-1 networks on
Dubins cells, projected), then runs ``nsverify check-certificate --workers 2`` and
reports wall time and the per-entry split into exact recomputation (including the
split-tree proofs) and z3, once with the proofs alone and once with z3 as a cross-check.

Run:  python benchmarks/checker.py
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from nsverify.checker import check_certificate
from nsverify.nn import random_library, save_library
from nsverify.spec import load_task

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "dubins.toml"


def main() -> int:
    from rich.console import Console
    from rich.table import Table

    task = load_task(SPEC)
    rng = np.random.default_rng(0)
    picked = rng.choice(task.state_grid.n_cells * task.controller_grid.n_partitions, 658,
                        replace=False)
    pairs = sorted((int(r // 240), int(r % 240)) for r in picked)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        pairs, nets = random_library(task.state_grid, task.controller_grid, (6,), pairs, seed=0)
        save_library(folder / "lib", task.state_grid, task.controller_grid, pairs, nets,
                     task.sha256)
        subprocess.run([sys.executable, "-m", "nsverify", "check-library", str(folder / "lib"),
                        "--spec", str(SPEC), "--project", "-o", str(folder / "fixed"),
                        "--workers", "2"], check=True, capture_output=True)
        size = (folder / "fixed" / "certificate.json").stat().st_size
        table = Table(title=f"check-certificate on the Study-2 certificate (2 workers, "
                            f"{size / 2**20:.1f} MiB)")
        for col in ("coverage by", "entries", "verified", "wall s", "target s",
                    "exact ms/entry", "z3 ms/entry"):
            table.add_column(col, justify="right")
        ok = True
        for label, use_z3 in (("split-tree proofs", False), ("proofs + z3 cross-check", True)):
            start = time.perf_counter()
            report = check_certificate(folder / "fixed" / "certificate.json", folder / "fixed",
                                       SPEC, workers=2, use_z3=use_z3)
            wall = time.perf_counter() - start
            count = len(report.entries)
            ok &= report.verified
            table.add_row(label, str(count), str(sum(e.verified for e in report.entries)),
                          f"{wall:.2f}", "30",
                          f"{sum(e.seconds_exact for e in report.entries) / count * 1e3:.2f}",
                          f"{sum(e.seconds_z3 for e in report.entries) / count * 1e3:.2f}")
    Console(width=160).print(table)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
