"""The proved interval on the 2-D robot, end to end through the CLI: the numbers the
README and docs/guarantees.md quote.

For ``specs/robot2d.toml`` (20 x 20 cells, 5 x 5 thin input partitions) and
``specs/robot2d_fine.toml`` (the same with 10 x 10, the demo's scenario), and the latter
again with a single initial cell, it runs the commands a user runs and records what
they print and how long they take:

* ``bound SPEC --all-pairs --pairs-out PAIRS --json`` without a library: the robust
  bound over every partition (any network certified into P);
* ``random-library SPEC --constant [--pairs PAIRS]``: constant networks at the partition
  centres (all 10,000 pairs for robot2d, to time ``check-library`` on them; only the
  pairs the robust policy runs for robot2d_fine);
* ``check-library LIB --spec SPEC --workers 2`` with an empty trust cache (a real exact
  check, and its confirmation by the trusted checker);
* ``bound SPEC --library LIB --certificate CERT --json``: the DP policy's proved interval;
* ``plan SPEC --robust ...``, then ``bound --plan ... --json`` (the robust plan's
  interval and Theorem 1) and ``simulate ... --certificate CERT --episodes 2000``;
* what refinement buys: robot2d_fine on 2 m cells (10 x 10) with constant networks on
  every pair, then ``adapt --target 0.85``, round by round.

Writes ``benchmarks/results/imdp_scenario.md`` with the commit, date, machine, load and
threads.  ``python benchmarks/imdp_scenario.py`` (about a minute on 2 cores).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
THREADS = os.environ.get("OMP_NUM_THREADS", "unset")

from benchmarks.harness import emit  # noqa: E402

RUNS = 2000
ONE_CELL = ("initial = [ { lower = [-10.0, -10.0], upper = [-5.0, -5.0] } ]",
            "initial = [ { lower = [-10.0, -10.0], upper = [-9.0, -9.0] } ]")


TMP = [""]  # the temporary folder, shown as TMP


def run(argv: list[str], rows: list[list[str]], label: str) -> tuple[int, Any, float]:
    """Run one command in this process: its status, its stdout parsed as JSON (None if
    it is not JSON) and its wall time, recorded as a row."""
    from nsverify.cli import main

    printed = io.StringIO()
    start = time.perf_counter()
    with contextlib.redirect_stdout(printed):
        code = main(argv)
    seconds = time.perf_counter() - start
    try:
        doc = json.loads(printed.getvalue())
    except ValueError:
        doc = None
    rows.append([label, "`nsverify " + " ".join(_short(a) for a in argv) + "`", str(code),
                 f"{seconds:.2f}"])
    return code, doc, seconds


def _short(arg: str) -> str:
    """Paths under the temporary folder as TMP/..., the repository's relative to it."""
    if arg.startswith(str(ROOT)):
        return arg[len(str(ROOT)) + 1:]
    return "TMP" + arg[len(TMP[0]):] if TMP[0] and arg.startswith(TMP[0]) else arg


def interval(doc: Any, short: bool = False) -> str:
    """min sound_lower .. max sound_upper over the initial cells of a bound document."""
    from nsverify.report.tables import ceil_text, floor_text

    rows = doc["initial"]
    low = min(r["sound_lower"] for r in rows)
    high = max(r["sound_upper"] for r in rows)
    text = f"[{floor_text(low, 6)}, {ceil_text(high, 6)}]"
    return text if short else f"{text} over {len(rows)} initial cells"


def simulated(path: Path, short: bool = False) -> str:
    from nsverify.report.tables import ceil_text, floor_text

    sim = json.loads(path.read_text())
    low, high = sim["clopper_pearson_99"]
    if short:
        return f"{sim['rate']:.4f}, 99% Clopper-Pearson [{low:.4f}, {high:.4f}]"
    inside = "inside" if sim["sound_lower"] <= sim["rate"] <= sim["sound_upper"] else \
        "OUTSIDE"
    return (f"rate {sim['rate']:.4f} ({sim['successes']}/{sim['runs']}), 99% Clopper-Pearson "
            f"[{low:.4f}, {high:.4f}], {inside} the proved [{floor_text(sim['sound_lower'], 6)}"
            f", {ceil_text(sim['sound_upper'], 6)}] of the runs' start cells; defect: "
            f"{sim['defect']}")


def robot(folder: Path, rows: list[list[str]], results: dict[str, str]) -> None:
    """specs/robot2d.toml: a constant library of every pair, certified and bounded."""
    spec, lib = str(ROOT / "specs" / "robot2d.toml"), str(folder / "lib5")
    cert, key = f"{lib}/certificate.json", str(folder / "key")
    _, doc, _ = run(["bound", spec, "--all-pairs", "--json"], rows, "robot2d")
    results["robot2d_all_pairs"] = f"robot2d, robust policy over every partition, no " \
        f"library: {interval(doc)}"
    run(["random-library", spec, "--constant", "-o", lib], rows, "robot2d")
    _, _, seconds = run(["check-library", lib, "--spec", spec, "--workers", "2"], rows,
                        "robot2d")
    results["robot2d_check_library"] = f"{seconds:.1f} s"
    _, doc, _ = run(["bound", spec, "--library", lib, "--certificate", cert, "--json"], rows,
                    "robot2d")
    results["robot2d_dp"] = f"robot2d, the point DP's policy over the 10,000 networks: " \
        f"{interval(doc)}"
    run(["keygen", "-o", key], rows, "robot2d")
    plan = str(folder / "robust5.plan")
    run(["plan", spec, "--robust", "--library", lib, "--certificate", cert, "--key", key,
         "-o", plan], rows, "robot2d")
    _, doc, _ = run(["bound", spec, "--library", lib, "--certificate", cert, "--plan", plan,
                     "--public-key", f"{key}.pub", "--json"], rows, "robot2d")
    results["robot2d_robust"] = f"robot2d, the robust plan over the 10,000 networks: " \
        f"{interval(doc)}; Theorem 1 {doc['bound_theorem1']:.4g} (vacuous: {doc['vacuous']})"
    summary = folder / "sim5.json"
    run(["simulate", plan, "--library", lib, "--spec", spec, "--public-key", f"{key}.pub",
         "--certificate", cert, "--episodes", str(RUNS), "--summary", str(summary)], rows,
        "robot2d")
    results["robot2d_simulated"] = f"robot2d, the robust plan simulated from X0: " \
        f"{simulated(summary)}"


def fine(folder: Path, spec: str, name: str, rows: list[list[str]],
         results: dict[str, str]) -> None:
    """robot2d_fine (or its one-cell variant): the demo's flow."""
    from nsverify.report.tables import ceil_text

    pairs, lib = str(folder / f"{name}.pairs.json"), str(folder / f"lib_{name}")
    cert, key, plan = f"{lib}/certificate.json", str(folder / "key"), str(folder / f"{name}.plan")
    _, doc, _ = run(["bound", spec, "--all-pairs", "--pairs-out", pairs, "--json"], rows, name)
    used = doc["pairs_used"]
    results[f"{name}_all_pairs"] = interval(doc, short=True)
    results[f"{name}_pairs"] = f"{used}"
    run(["random-library", spec, "--constant", "--pairs", pairs, "-o", lib], rows, name)
    run(["check-library", lib, "--spec", spec, "--workers", "2"], rows, name)
    run(["plan", spec, "--robust", "--library", lib, "--certificate", cert, "--key", key, "-o",
         plan], rows, name)
    _, doc, _ = run(["bound", spec, "--library", lib, "--certificate", cert, "--plan", plan,
                     "--public-key", f"{key}.pub", "--json"], rows, name)
    low = min(r["value"] for r in doc["initial"])
    results[f"{name}_robust"] = interval(doc, short=True)
    results[f"{name}_value"] = f"{low:.4f}"
    results[f"{name}_theorem1"] = ceil_text(doc["bound_theorem1"], 4)
    summary = folder / f"{name}.sim.json"
    run(["simulate", plan, "--library", lib, "--spec", spec, "--public-key", f"{key}.pub",
         "--certificate", cert, "--episodes", str(RUNS), "--summary", str(summary)], rows,
        name)
    results[f"{name}_simulated"] = simulated(summary, short=True)
    results[f"{name}_simulated_full"] = simulated(summary)


COARSE = ("cells = [20, 20]", "cells = [10, 10]")


def refined(folder: Path, rows: list[list[str]], results: dict[str, str]) -> None:
    from nsverify.report.tables import ceil_text, floor_text

    """What refinement buys: robot2d_fine on 2 m cells (10 x 10), with constant networks
    on every pair, then ``adapt`` to the target 0.85: each round's proved min
    sound_lower and max sound_upper (the checker's) and V̂_0, from adapt.json."""
    spec, name = folder / "robot2d_coarse.toml", "robot2d_coarse"
    spec.write_text((ROOT / "specs" / "robot2d_fine.toml").read_text().replace(*COARSE, 1))
    lib, out = folder / f"lib_{name}", folder / "adapted"
    run(["random-library", str(spec), "--constant", "-o", str(lib)], rows, name)
    run(["check-library", str(lib), "--spec", str(spec), "--workers", "2"], rows, name)
    run(["adapt", str(spec), "--library", str(lib), "--target", "0.85", "--max-rounds", "2",
         "--episodes", "2", "--workers", "2", "-o", str(out)], rows, name)
    record = json.loads((out / "adapt.json").read_text())
    for r in record["rounds"]:
        cells = " x ".join(str(c) for c in r["state_cells"])
        results[f"{name}_round{r['round']}"] = \
            f"{name}, adapt round {r['round']} ({cells} cells, {r['networks']} networks): " \
            f"proved [{floor_text(r['proved_lower'], 6)}, {ceil_text(r['proved_upper'], 6)}]" \
            f" over X0; min V̂_0 {r['min_value']:.4f} (estimated)"
    results[f"{name}_outcome"] = f"{name}, adapt's outcome: {record['outcome']['stop']}"


def main() -> int:
    rows: list[list[str]] = []
    results: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        TMP[0] = tmp
        os.environ["NSVERIFY_CACHE_DIR"] = str(folder / "cache")  # real exact checks
        (folder / "cache").mkdir(mode=0o700)
        robot(folder, rows, results)
        spec = ROOT / "specs" / "robot2d_fine.toml"
        fine(folder, str(spec), "robot2d_fine", rows, results)
        one = folder / "robot2d_fine_one_cell.toml"
        one.write_text(spec.read_text().replace(*ONE_CELL))
        fine(folder, str(one), "robot2d_fine_one_cell", rows, results)
        refined(folder, rows, results)
    notes = [f"{key}: {text}" for key, text in results.items()]
    notes.append("every proved interval is the trusted checker's (the smallest sound_lower "
                 "and the largest sound_upper over the initial cells); simulate runs from "
                 "uniform points of the initial cells on the true kernel; the times are of "
                 "one run each (the figures are proofs and estimates, not timings)")
    emit("imdp_scenario", "The proved interval on the 2-D robot, end to end (CLI)",
         ("scenario", "command", "exit", "seconds"), rows, notes, facts=results, repeats=1,
         threads=f"OMP_NUM_THREADS = {THREADS}, the DP's threads min(4, CPUs), "
                 "check-library --workers 2, everything else one thread")
    return 0 if all(r[2] == "0" for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
