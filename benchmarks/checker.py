"""Exact checker benchmark (issue 15, item 3): the Study-2 certificate, ms per entry.

Builds the 658-network Study-2 library (random 3-6-1 networks on Dubins cells, projected
and certified by ``check-library``), then checks its certificate, one entry after the
other, with today's checker and with the baseline -- the checker as it
was before the integer rewrite (commit dc16fc2, ``Fraction`` arithmetic), loaded from git
into a temporary package.  Each checker runs alone in a fresh process of its own
(today's first, then the baseline), --repeats checks one after the other, min / median.
Verdicts must agree.

"ms per entry" is the checker's own exact time per entry (``seconds_exact``: witnesses,
patterns, K, K in P, Lipschitz, the split-tree proof and the float64 error bound), the
figure the target is stated for, two ways: the mean over the entries of each entry's
fastest of the runs (what the code costs; a millisecond-long entry that another process
preempted in one run is not charged for it), and each run's mean (min / median over the
runs; on a shared machine it moves with the load).  "wall" is the whole
``check_certificate`` call (reading and hashing the files included).  The goal (at most
1 ms per entry) is judged on the more demanding of the two: the median of the runs' means.

Run:  python benchmarks/checker.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "dubins.toml"
BASELINE = "dc16fc2"
TARGET_MS = 1.0
sys.path.insert(0, str(ROOT / "benchmarks"))

from harness import Timing, child, emit, goal, limit_threads, load, ratio  # noqa: E402


def _library(folder: Path) -> Path:
    from nsverify.nn import random_library, save_library
    from nsverify.spec import load_task

    task = load_task(SPEC)
    rng = np.random.default_rng(0)
    picked = rng.choice(task.state_grid.n_cells * task.controller_grid.n_partitions, 658,
                        replace=False)
    pairs = sorted((int(r // 240), int(r % 240)) for r in picked)
    pairs, nets = random_library(task.state_grid, task.controller_grid, (6,), pairs, seed=0)
    save_library(folder / "lib", task.state_grid, task.controller_grid, pairs, nets,
                 spec_sha256=task.sha256)
    subprocess.run([sys.executable, "-m", "nsverify", "check-library", str(folder / "lib"),
                    "--spec", str(SPEC), "--project", "-o", str(folder / "fixed"),
                    "--workers", "2"], check=True, capture_output=True, **child())
    return folder / "fixed"


def _baseline(folder: Path) -> None:
    """The checker of commit BASELINE as the package ``folder/baseline_checker``."""
    package = folder / "baseline_checker"
    package.mkdir()
    names = subprocess.run(["git", "ls-tree", "--name-only", f"{BASELINE}:nsverify/checker"],
                           cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for name in names:
        text = subprocess.run(["git", "show", f"{BASELINE}:nsverify/checker/{name}"], cwd=ROOT,
                              capture_output=True, text=True, check=True).stdout
        (package / name).write_text(text.replace("nsverify.checker", "baseline_checker"))


#: One checker alone in a fresh process: ``repeats`` checks of the certificate, one after
#: the other; per run its wall time, each entry's exact seconds, and the verdicts.
_ALONE = """
import json, sys, time
from importlib import import_module
check = import_module(sys.argv[1]).check_certificate
runs = []
for _ in range(int(sys.argv[4])):
    start = time.perf_counter()
    report = check(sys.argv[2], sys.argv[3])
    runs.append({"wall": time.perf_counter() - start,
                 "exact": [e.seconds_exact for e in report.entries],
                 "verdicts": [[e.q, e.P, e.verified] for e in report.entries]})
print(json.dumps(runs))
"""


def _alone(module: str, folder: Path, cert: Path, lib: Path, repeats: int) -> list[Any]:
    """The runs of :data:`_ALONE` for the checker ``module`` (this checkout's, or the
    baseline package in ``folder``)."""
    run = child()
    run["env"]["PYTHONPATH"] = f"{run['env']['PYTHONPATH']}{os.pathsep}{folder}"
    out = subprocess.run([sys.executable, "-c", _ALONE, module, str(cert), str(lib),
                          str(repeats)], capture_output=True, text=True, check=True, **run)
    return list(json.loads(out.stdout))



def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    threads = limit_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        lib = _library(folder)
        cert = lib / "certificate.json"
        size = cert.stat().st_size / 2**20
        _baseline(folder)
        before = load()
        runs = {name: _alone(module, folder, cert, lib, max(args.repeats, 1))
                for name, module in (("today", "nsverify.checker"),
                                     ("baseline", "baseline_checker"))}
        after = load()
    walls = {k: [r["wall"] for r in v] for k, v in runs.items()}
    per_entry = {k: [float(np.mean(r["exact"])) * 1e3 for r in v] for k, v in runs.items()}
    fastest = {k: np.min([r["exact"] for r in v], axis=0) for k, v in runs.items()}
    verdicts = {k: [tuple(x) for x in v[-1]["verdicts"]] for k, v in runs.items()}
    count = len(verdicts["today"])
    agree = all(r["verdicts"] == v[-1]["verdicts"] for v in runs.values() for r in v) and \
        verdicts["baseline"] == verdicts["today"] and all(v for *_, v in verdicts["today"])
    ms = {k: Timing.of(v) for k, v in per_entry.items()}
    best = {k: float(np.mean(v)) * 1e3 for k, v in fastest.items()}
    wall = {k: Timing.of(v) for k, v in walls.items()}
    rows = [(f"baseline ({BASELINE}, Fraction)", wall["baseline"].text(),
             f"{best['baseline']:.3f}", ms["baseline"].text(3), "", ""),
            ("today (integers over powers of two)", wall["today"].text(), f"{best['today']:.3f}",
             ms["today"].text(3), ratio(best["baseline"], best["today"]),
             "yes" if agree else "NO")]
    facts = {"ms_per_entry": f"{best['today']:.3f} ms (each entry's fastest of "
                             f"{ms['today'].repeats} runs, averaged)",
             "ms_per_entry_run_mean": f"{ms['today'].min:.3f} / {ms['today'].median:.3f} ms "
                                      f"(min / median of the {ms['today'].repeats} runs' means)",
             "wall_s": f"{wall['today'].min:.2f} s for {count} entries (whole check, reading "
                       "included)",
             "baseline_ms_per_entry": f"{best['baseline']:.3f} ms ({BASELINE}, Fraction)",
             "speedup": ratio(best["baseline"], best["today"]),
             "goal": goal(f"exact checker, {count} entries, one process", ms["today"].median,
                          TARGET_MS, "ms per entry", "median of the runs' means",
                          runs=ms["today"].repeats,
                          void=None if agree else "the checkers' verdicts differ"),
             "load": f"{before} at the start, {after} at the end"}
    emit("checker", f"Exact checker on the Study-2 certificate ({count} entries, {size:.1f} MiB, "
                    "one process)", ("checker", "wall s (min / median)",
                                     "exact ms/entry, fastest per entry",
                                     "exact ms/entry, run means (min / median)", "speed-up",
                                     "verdicts agree"), rows,
         [f"each checker alone in a fresh process, its {args.repeats} runs one after the "
          f"other (today's, then the baseline's); {before} at the start, {after} at the end",
          f"target: <= {TARGET_MS:g} ms per entry (exact, including the split-tree proofs and "
          "the float64 error bound)"],
         facts=facts, threads=threads, repeats=args.repeats)
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main())
