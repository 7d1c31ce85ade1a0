"""check-library on the 658-network Dubins library: the command's wall time and where it goes.

The case of ``benchmarks/distributed.py``: ``nsverify random-library specs/dubins.toml
--entries 658 --seed 3`` (658 random 3-6-1 networks on cells of the 10 x 10 x 8 Dubins
grid, 240 partitions), then

    nsverify check-library LIB --spec specs/dubins.toml --project -o FIXED --workers 2

Rows, measured in this run:

* the command, today's code and the baseline (the code of ``--baseline``, default
  32e902d: before the producer's integer / direct-HiGHS rewrite, exported from git into
  a temporary folder), alternated run by run, min / median of ``--repeats`` runs each;
  their outputs (certificate and repaired library) compared byte for byte;
* where a network's time goes: the same jobs in this process, one after the other
  (``certify_entry(..., timings=...)``): region enumeration, the projection LPs, the
  exact certification (K, P, records, Lipschitz), the split-tree proof (built and
  checked by the producer), and the trusted checker's re-verification of the written
  certificate (``check_certificate``, one process) -- ms per network.

The target is a wall time <= 10 s on 2 cores.

Run:  python benchmarks/check_library.py [--repeats 3] [--baseline REV | --no-baseline]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "dubins.toml"
COUNT, SEED = 658, 3
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))

from harness import Timing, emit, goal, limit_threads, load, ratio, timed  # noqa: E402


def _env(code: Path, cache: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(code), "NSVERIFY_CACHE_DIR": str(cache)}


def _export(rev: str, folder: Path) -> Path:
    """The nsverify package and specs of commit ``rev`` (git archive), importable."""
    blob = subprocess.run(["git", "archive", rev, "nsverify"], cwd=ROOT, check=True,
                          capture_output=True).stdout
    with tarfile.open(fileobj=BytesIO(blob)) as tar:
        tar.extractall(folder, filter="data")
    return folder


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _command(code: Path, lib: Path, out: Path, cache: Path) -> float:
    shutil.rmtree(out, ignore_errors=True)
    Path(f"{out}.checkpoint").unlink(missing_ok=True)
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "nsverify", "check-library", str(lib),
                           "--spec", str(SPEC), "--project", "-o", str(out), "--workers", "2"],
                          env=_env(code, cache), capture_output=True, text=True, check=False,
                          cwd=cache.parent)  # not ROOT: `-m` would import ./nsverify first
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"check-library ({code}) exited {proc.returncode}:\n{proc.stderr}")
    return seconds


def _stages(lib: Path, fixed: Path) -> dict[str, float]:
    """Seconds per stage over all networks, one after the other in this process."""
    from nsverify.checker import check_certificate
    from nsverify.commands.library import _jobs
    from nsverify.nn import ReluNetwork, load_library
    from nsverify.spec import load_task
    from nsverify.verify.certify import certify_entry

    task = load_task(SPEC)
    timings: dict[str, float] = {}
    for weights, biases, q, p, ql, qu, pl, pu, project in _jobs(task, load_library(lib), True):
        certify_entry(ReluNetwork(tuple(weights), tuple(biases)), q, p, ql, qu, pl, pu,
                      project, timings=timings)
    start = time.perf_counter()
    report = check_certificate(fixed / "certificate.json", fixed)
    timings["checker"] = time.perf_counter() - start
    if not report.verified:
        raise SystemExit("the checker rejected the certificate")
    return timings


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline", default="32e902d", help="commit to compare with")
    parser.add_argument("--no-baseline", action="store_true")
    args = parser.parse_args()
    threads = limit_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        cache, lib = folder / "cache", folder / "lib"
        subprocess.run([sys.executable, "-m", "nsverify", "random-library", str(SPEC), "-o",
                        str(lib), "--entries", str(COUNT), "--seed", str(SEED)],
                       env=_env(ROOT, cache), check=True, capture_output=True, cwd=folder)
        codes = {"today": ROOT}
        if not args.no_baseline:
            codes[f"baseline {args.baseline}"] = _export(args.baseline, folder / "base")
        outs = {name: folder / f"out{i}" for i, name in enumerate(codes)}
        walls: dict[str, list[float]] = {name: [] for name in codes}
        before = load()
        for _ in range(max(args.repeats, 1)):  # alternated, so both see the same load
            for name, code in codes.items():
                walls[name].append(_command(code, lib, outs[name], cache))
        after = load()
        same = all(_files(out) == _files(outs["today"]) for out in outs.values())
        stage_timing, stages = timed(lambda: _stages(lib, outs["today"]), 1)
    assert isinstance(stages, dict)
    per_ms = {k: v / COUNT * 1e3 for k, v in stages.items()}
    serial_ms = sum(per_ms[k] for k in ("enumerate", "project", "certify", "proof"))
    timing = {name: Timing.of(v) for name, v in walls.items()}
    today = timing["today"]
    rows = []
    for name, t in timing.items():
        rows.append([f"check-library --project --workers 2 ({name})", t.text(),
                     f"{t.min / COUNT * 1e3:.1f}",
                     ratio(t.min, today.min) if name != "today" else "",
                     "yes" if same else "NO"])
    stage_rows = [[f"  stage: {label}", "", f"{per_ms[key]:.2f}", "", ""] for key, label in
                  (("enumerate", "enumerate regions"), ("project", "projection LPs"),
                   ("certify", "exact certification (K, P, records, Lipschitz)"),
                   ("proof", "split-tree proof (built and checked)"),
                   ("checker", "trusted checker re-verification (one process)"))]
    rows += [*stage_rows, ["  producer total, one process", "", f"{serial_ms:.2f}", "", ""]]
    facts = {"wall_s": f"{today.min:.2f} s (min of {today.repeats}; median "
                       f"{today.median:.2f} s)",
             "wall_per_network_ms": f"{today.min / COUNT * 1e3:.1f} ms",
             "per_network_ms": f"{serial_ms:.1f} ms (producer, one process)",
             "stage_enumerate_ms": f"{per_ms['enumerate']:.2f} ms",
             "stage_project_ms": f"{per_ms['project']:.2f} ms",
             "stage_certify_ms": f"{per_ms['certify']:.2f} ms",
             "stage_proof_ms": f"{per_ms['proof']:.2f} ms",
             "stage_checker_ms": f"{per_ms['checker']:.2f} ms",
             "goal": goal(f"check-library --project, {COUNT} random 1x6 networks, 2 workers",
                          today.median, 10, "s", runs=today.repeats,
                          void=None if same else "outputs differ from the baseline's"),
             "outputs": "identical to the baseline's" if same else "DIFFERENT",
             "load": f"{before} at the start, {after} at the end"}
    if len(timing) > 1:
        (name, base), = ((k, v) for k, v in timing.items() if k != "today")
        facts["baseline_wall_s"] = f"{base.min:.2f} s (min; median {base.median:.2f} s, {name})"
        facts["speedup"] = ratio(base.min, today.min)
    emit("check_library", f"check-library --project on {COUNT} random 3-6-1 Dubins networks "
                          "(specs/dubins.toml, random-library --seed 3), 2 workers",
         ["what", "wall s (min / median)", "ms per network", "baseline / today", "same output"],
         rows, [f"wall times alternated run by run; load {before} at the start, {after} after "
                "the timed runs",
                "stages: one process, one network after the other (enumeration, LPs, exact "
                "checks, proof) and the checker's re-verification of the certificate; the "
                f"stage run took {stage_timing.min:.1f} s",
                "target: <= 10 s wall"],
         facts=facts, threads=threads, repeats=args.repeats)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
