"""Regenerate the README's Dubins figures: ``nsverify demo`` end to end, then copy its
figures to ``docs/figures/`` and print (and write) its three numbers.

    python benchmarks/dubins_end_to_end.py            # the shipped trained networks
    python benchmarks/dubins_end_to_end.py --train    # train them first (~4 min more)

Writes ``docs/figures/dubins_simulation.png`` (closed-loop runs), ``dubins_values.png``
(V̂_0 per cell and heading slice) and ``benchmarks/results/dubins_end_to_end.md``; the
demo's own folder (library, certificate, signed plan, report) is kept under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.harness import commit, emit, load  # noqa: E402
from nsverify.cli import main  # noqa: E402

FIGURES = {"trajectories.png": "dubins_simulation.png", "values.png": "dubins_values.png"}


def _interval(path: Path) -> str:
    """The checker's proved interval over X0 in a ``bound --json`` document."""
    from nsverify.report.tables import ceil_text, floor_text

    rows = json.loads(path.read_text())["initial"]
    if any(r.get("sound_lower") is None for r in rows):
        return "not proved"
    return (f"[{floor_text(min(r['sound_lower'] for r in rows), 4)}, "
            f"{ceil_text(max(r['sound_upper'] for r in rows), 4)}]")


def run(out: Path, train: bool) -> int:
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    before = load()
    start = time.perf_counter()
    code = main(["demo", "--out", str(out), *(["--train"] if train else [])])
    seconds = time.perf_counter() - start
    if code != 0:
        print(f"nsverify demo exited {code}; figures not copied", file=sys.stderr)
        return code
    target = ROOT / "docs" / "figures"
    target.mkdir(parents=True, exist_ok=True)
    for source, name in FIGURES.items():
        shutil.copyfile(out / source, target / name)
    sim = json.loads((out / "simulation.json").read_text())
    low, high = sim["clopper_pearson_95"]
    bound = sim["bound_theorem1"]
    formal = "vacuous" if bound is None or bound >= 1 else f"{sim['value_min'] - bound:.4f}"
    rows = [["min V̂_0 over X0", f"{sim['value_min']:.4f}"],
            ["Theorem 1 lower bound", formal],
            ["simulated rate (1000 runs)", f"{sim['rate']:.4f} [{low:.4f}, {high:.4f}]"],
            ["proved interval over X0 (IMDP, the checker's)", _interval(out / "bound.json")],
            ["library", "trained in this run" if train else "shipped, certified in this run"],
            ["robot2d_fine: proved interval of the robust plan over X0",
             _interval(out / "robot" / "bound.json")],
            ["robot2d_fine: simulated rate (2000 runs), 95% Clopper-Pearson",
             _rate(out / "robot" / "simulation.json")],
            ["demo wall time (s)", f"{seconds:.0f}"]]
    emit("dubins_end_to_end", "Dubins end to end (nsverify demo)", ["quantity", "value"], rows,
         [f"figures copied to {target}", f"the demo's folder: {out} (report.md)",
          f"command: python benchmarks/dubins_end_to_end.py{' --train' if train else ''}; "
          f"commit {commit()}; threads: the demo's own (check-library and "
          f"check-certificate --workers 2); load before: {before}, after: {load()}"],
         started)
    return 0


def _rate(path: Path) -> str:
    sim = json.loads(path.read_text())
    low, high = sim["clopper_pearson_95"]
    return f"{sim['rate']:.4f} [{low:.4f}, {high:.4f}]"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="a new folder for the demo's run")
    parser.add_argument("--train", action="store_true", help="train the library first")
    args = parser.parse_args()
    folder = args.out or Path(tempfile.mkdtemp(prefix="nsverify-dubins-")) / "demo"
    sys.exit(run(folder, args.train))
