"""The paper's Tables I and II in full, in one command.

    python benchmarks/tables.py [--quick] [--repeats R]
    python benchmarks/tables.py --join     (run nothing: index the four results written)

Runs, one after the other (each case in its own process, so peak memory is its own):

* ``abstraction.py`` -- Σ̂ build time and memory for all nine Table I grids (Dubins,
  1000/2197/4096 cells x 100/324/900 partitions) and the Table II integrators;
* ``dp.py`` -- the DP beside Storm 2.0, one thread each (UMB import of the fair product,
  every row compared, peak memory of both; rows Storm cannot fit are reported as such);
* ``abstraction.py --alg6`` and ``dp.py --alg6`` -- Table II with Alg. 6, I = 25.

The four tables stay in their own files (``abstraction.md``, ``dp.md``,
``abstraction_alg6.md``, ``dp_alg6.md``, each under its own provenance block, with its
JSON record).  ``tables.md`` / ``tables.json`` is their index, written through the
harness: per part its command, exit status, wall time, and the commit, date, load and
repetitions its own file records; the facts carry the total runtime and README's Table II
with I = 25 (``table2_alg6``, from dp_alg6.json).  The paper's columns are its own
machine's (one i9 core); ours are this machine's, printed beside for scale.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import RESULTS, emit

HERE = Path(__file__).resolve().parent

PARTS = (("abstraction.py", (), "abstraction"), ("dp.py", (), "dp"),
         ("abstraction.py", ("--alg6",), "abstraction_alg6"), ("dp.py", ("--alg6",), "dp_alg6"))
COLUMNS = ["part", "command", "exit", "wall s", "rows", "commit", "date", "load before",
           "load after", "repetitions"]


def _record(name: str) -> dict[str, Any]:
    path = RESULTS / f"{name}.json"
    record: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {}
    return record


def run_part(script: str, extra: tuple[str, ...], quick: bool,
             repeats: int) -> tuple[int, float]:
    """Run one script to completion: (exit status, wall seconds)."""
    argv = [sys.executable, str(HERE / script), *extra, "--repeats", str(repeats),
            *(["--quick"] if quick else [])]
    print(f"== {' '.join(argv[1:])}", flush=True)
    start = time.perf_counter()
    code = subprocess.run(argv, check=False).returncode
    return code, time.perf_counter() - start


def _row(name: str, extra: tuple[str, ...], script: str, code: int | None,
         wall: float | None) -> list[str]:
    record = _record(name)
    prov = record.get("provenance", {})
    return [f"{name}.md", prov.get("command", f"python benchmarks/{script} {' '.join(extra)}"),
            "-" if code is None else str(code), "-" if wall is None else f"{wall:.0f}",
            str(len(record.get("rows", []))) if record else "missing",
            prov.get("commit", "-"), prov.get("date", "-"), prov.get("load_before", "-"),
            prov.get("load_after", "-"), prov.get("repetitions", "-")]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the two largest cases")
    parser.add_argument("--repeats", type=int, default=3,
                        help="runs of every timed cell in all four scripts (min / median)")
    parser.add_argument("--join", action="store_true",
                        help="run nothing: index the results the four scripts last wrote")
    args = parser.parse_args()
    status, rows, total = 0, [], 0.0
    for script, extra, name in PARTS:
        code, wall = (None, None) if args.join else \
            run_part(script, extra, args.quick, args.repeats)
        status = status or (code or 0)
        total += wall or 0.0
        rows.append(_row(name, extra, script, code, wall))
    facts = {"table2_alg6": _record("dp_alg6").get("facts", {}).get("table2_alg6", "missing")}
    if not args.join:
        facts["runtime"] = (f"{total / 60:.1f} min for all four parts "
                            f"({'--quick, ' if args.quick else ''}--repeats {args.repeats})")
    emit("tables", "Tables I and II: index of the four results files", COLUMNS, rows,
         ["the tables are in the files named in the first column, each under its own "
          "provenance block; this index records how and when each was last written",
          "--join: nothing run (exit and wall time '-'); otherwise the parts ran in this "
          "order, one after the other"],
         facts=facts, threads="each part sets its own (see its file)",
         repeats="see each part")
    return status


if __name__ == "__main__":
    sys.exit(main())
