"""Exact checker benchmark (issue 15, item 3): the Study-2 certificate, ms per entry.

Builds the 658-network Study-2 library (random 3-6-1 networks on Dubins cells, projected
and certified by ``check-library``), then checks its certificate with today's checker
and with the baseline -- the checker as it was before the integer rewrite (commit
dc16fc2, ``Fraction`` arithmetic), loaded from git into a temporary package -- side by
side in one process, one worker each, median of --repeats runs.  Verdicts must agree.

Run:  python benchmarks/checker.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "dubins.toml"
BASELINE = "dc16fc2"
sys.path.insert(0, str(ROOT / "benchmarks"))

from harness import emit, load, ratio  # noqa: E402


def _library(folder: Path) -> Path:
    from nsverify.nn import random_library, save_library
    from nsverify.spec import load_task

    task = load_task(SPEC)
    rng = np.random.default_rng(0)
    picked = rng.choice(task.state_grid.n_cells * task.controller_grid.n_partitions, 658,
                        replace=False)
    pairs = sorted((int(r // 240), int(r % 240)) for r in picked)
    pairs, nets = random_library(task.state_grid, task.controller_grid, (6,), pairs, seed=0)
    save_library(folder / "lib", task.state_grid, task.controller_grid, pairs, nets)
    subprocess.run([sys.executable, "-m", "nsverify", "check-library", str(folder / "lib"),
                    "--spec", str(SPEC), "--project", "-o", str(folder / "fixed"),
                    "--workers", "2"], check=True, capture_output=True)
    return folder / "fixed"


def _baseline(folder: Path) -> object:
    """The checker of commit BASELINE as the importable package ``baseline_checker``."""
    package = folder / "baseline_checker"
    package.mkdir()
    names = subprocess.run(["git", "ls-tree", "--name-only", f"{BASELINE}:nsverify/checker"],
                           cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for name in names:
        text = subprocess.run(["git", "show", f"{BASELINE}:nsverify/checker/{name}"], cwd=ROOT,
                              capture_output=True, text=True, check=True).stdout
        (package / name).write_text(text.replace("nsverify.checker", "baseline_checker"))
    sys.path.insert(0, str(folder))
    return importlib.import_module("baseline_checker")


def _time(check: object, cert: Path, lib: Path, repeats: int) -> tuple[float, float, object]:
    walls, per_entry, report = [], [], None
    for _ in range(repeats):
        start = time.perf_counter()
        report = check.check_certificate(cert, lib)  # type: ignore[attr-defined]
        walls.append(time.perf_counter() - start)
        entries = report.entries
        per_entry.append(sum(e.seconds_exact for e in entries) / len(entries) * 1e3)
    return statistics.median(walls), statistics.median(per_entry), report


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    import nsverify.checker as today

    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        lib = _library(folder)
        cert = lib / "certificate.json"
        size = cert.stat().st_size / 2**20
        base = _baseline(folder)
        before = load()
        old_wall, old_ms, old = _time(base, cert, lib, args.repeats)
        new_wall, new_ms, new = _time(today, cert, lib, args.repeats)
    agree = [(e.q, e.P, e.verified) for e in old.entries] == \
        [(e.q, e.P, e.verified) for e in new.entries]  # type: ignore[attr-defined]
    rows = [(f"baseline ({BASELINE}, Fraction)", f"{old_wall:.2f}", f"{old_ms:.3f}", "", ""),
            ("today (integers over powers of two)", f"{new_wall:.2f}", f"{new_ms:.3f}",
             ratio(old_ms, new_ms), "yes" if agree else "NO")]
    emit("checker", f"Exact checker on the Study-2 certificate (658 entries, {size:.1f} MiB, "
                    "one worker)", ("checker", "wall s", "exact ms/entry incl. proofs",
                                    "speed-up", "verdicts agree"), rows,
         [f"median of {args.repeats} runs; at the start: {before}",
          "target: <= 1 ms per entry (exact, including the split-tree proofs)"], started)
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main())
