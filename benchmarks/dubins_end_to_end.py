"""Regenerate the README's Dubins figures: ``nsverify demo`` end to end, then copy its
figures to ``docs/figures/`` and print (and write) its three numbers.

    python benchmarks/dubins_end_to_end.py            # the shipped trained networks
    python benchmarks/dubins_end_to_end.py --train    # train them first (minutes more)
    python benchmarks/dubins_end_to_end.py --repeats 3  # demo runs timed (the default)

Writes ``docs/figures/dubins_simulation.png`` (closed-loop runs), ``dubins_values.png``
(V̂_0 per cell and heading slice) and ``benchmarks/results/dubins_end_to_end.md``; the
demo's own folder (library, certificate, signed plan, report) is kept under ``--out``.
Each timed run is a new ``python -m nsverify demo`` process on this checkout's code, with
an empty cache (``NSVERIFY_CACHE_DIR``) of its own: what a first run after a fresh
install costs, imports included.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.harness import Timing, child, emit, goal, timed  # noqa: E402

FIGURES = {"trajectories.png": "dubins_simulation.png", "values.png": "dubins_values.png"}


def _interval(path: Path) -> str:
    """The checker's proved interval over X0 in a ``bound --json`` document."""
    from nsverify.report.tables import ceil_text, floor_text

    rows = json.loads(path.read_text())["initial"]
    if any(r.get("sound_lower") is None for r in rows):
        return "not proved"
    return (f"[{floor_text(min(r['sound_lower'] for r in rows), 4)}, "
            f"{ceil_text(max(r['sound_upper'] for r in rows), 4)}]")


def _demo(folder: Path, train: bool) -> int:
    """One ``nsverify demo`` as a fresh process with an empty cache of its own, as a
    first run after a fresh install meets it (import time included)."""
    cache = folder.with_name(f"{folder.name}.cache")
    if cache.exists():
        raise SystemExit(f"{cache} exists: the demo's cache must start empty; choose a new --out")
    run = child()
    run["env"]["NSVERIFY_CACHE_DIR"] = str(cache)
    argv = [sys.executable, "-m", "nsverify", "demo", "--out", str(folder),
            *(["--train"] if train else [])]
    return subprocess.run(argv, stdout=subprocess.DEVNULL, check=False, **run).returncode


def run(out: Path, train: bool, repeats: int) -> int:
    folders = [out.with_name(f"{out.name}-{i}") for i in range(repeats)]
    runs, codes = iter(folders), []
    timing, _ = timed(lambda: codes.append(_demo(next(runs), train)), repeats)
    if any(codes):
        print(f"nsverify demo exited {codes}; figures not copied", file=sys.stderr)
        return 1
    last = folders[-1]
    target = ROOT / "docs" / "figures"
    target.mkdir(parents=True, exist_ok=True)
    for source, name in FIGURES.items():
        shutil.copyfile(last / source, target / name)
    rows, facts = _figures(last, train, timing)
    emit("dubins_end_to_end", "Dubins end to end (nsverify demo)", ["quantity", "value"], rows,
         [f"figures copied to {target} from the last run", f"the demo's folders: "
          f"{', '.join(str(f) for f in folders)} (report.md)",
          "threads: the demo's own (check-library, check-certificate and verify-plan "
          "--workers 2); every run a new process (python -m nsverify demo, import "
          "included) with a new folder and an empty NSVERIFY_CACHE_DIR"],
         facts=facts, repeats=repeats,
         threads="the demo's own: --workers 2 for check-library, check-certificate and "
                 "verify-plan; numpy/torch defaults (2 CPUs)")
    return 0


def _figures(out: Path, train: bool, timing: Timing) -> tuple[list[list[str]], dict[str, str]]:
    """The rows of the results table and the facts README.md quotes (a lower bound
    rounded down)."""
    from fractions import Fraction

    from nsverify.report.tables import floor_text

    sim = json.loads((out / "simulation.json").read_text())
    low, high = sim["clopper_pearson_95"]
    bound = sim["bound_theorem1"]
    formal = "not certified" if bound is None else "vacuous" if bound >= 1 else \
        floor_text(Fraction(sim["value_min"]) - Fraction(bound), 4)
    rate = f"{sim['rate']:.4f} [{low:.4f}, {high:.4f}]"
    robot_interval, robot_rate = _interval(out / "robot" / "bound.json"), \
        _rate(out / "robot" / "simulation.json")
    rows = [["min V̂_0 over X0", f"{sim['value_min']:.4f}"],
            ["Theorem 1 lower bound", formal],
            [f"simulated rate ({sim['runs']} runs), 95% Clopper-Pearson", rate],
            ["library", "trained in this run" if train else "shipped, certified in this run"],
            ["robot2d_fine: proved interval of the robust plan over X0", robot_interval],
            ["robot2d_fine: simulated rate (2000 runs), 95% Clopper-Pearson", robot_rate],
            ["demo wall time s (min / median)", timing.text(0)]]
    table = "\n".join([
        "| quantity | value | what it is |", "|---|---|---|",
        f"| V̂_0 (smallest over the initial cells) | {sim['value_min']:.4f} | the abstract "
        "model's value: computed, not a guarantee |",
        "| formal lower bound V̂_0 - H·Z·Δ^NN (Theorem 1) | "
        f"{'vacuous (the bound is >= 1)' if formal == 'vacuous' else formal} | proved under "
        "the model's assumptions (when certified) |",
        f"| simulated satisfaction, {sim['runs']} runs | {sim['rate']:.4f}, 95% "
        f"Clopper-Pearson [{low:.4f}, {high:.4f}] | estimated on the true kernel |"])
    facts = {"demo_time": f"{timing.median:.0f} s (median of {timing.repeats} runs; min "
                          f"{timing.min:.0f} s)",
             "goal": goal(f"nsverify demo{' --train' * train}, a fresh process with an "
                          "empty cache", timing.median, 90, "s", runs=timing.repeats),
             "three_numbers": table, "value_min": f"{sim['value_min']:.4f}",
             "simulated": f"{sim['rate']:.3f} [{low:.3f}, {high:.3f}]",
             "robot_interval": robot_interval, "robot_simulated": robot_rate}
    return rows, facts


def _rate(path: Path) -> str:
    sim = json.loads(path.read_text())
    low, high = sim["clopper_pearson_95"]
    return f"{sim['rate']:.4f} [{low:.4f}, {high:.4f}]"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="a new folder for the demo's runs (OUT-0, ...)")
    parser.add_argument("--train", action="store_true", help="train the library first")
    parser.add_argument("--repeats", type=int, default=3, help="demo runs (min / median)")
    args = parser.parse_args()
    folder = args.out or Path(tempfile.mkdtemp(prefix="nsverify-dubins-")) / "demo"
    sys.exit(run(folder, args.train, args.repeats))
