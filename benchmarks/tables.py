"""The paper's Tables I and II in full, in one command.

    python benchmarks/tables.py [--quick] [--repeats R]
    python benchmarks/tables.py --join     (only join the four results already written)

Runs, one after the other (each case in its own process, so peak memory is its own):

* ``abstraction.py`` -- Σ̂ build time and memory for all nine Table I grids (Dubins,
  1000/2197/4096 cells x 100/324/900 partitions) and the Table II integrators;
* ``dp.py`` -- the DP beside Storm 2.0 (stormpy's sparse builder, every row compared,
  peak memory of both; rows Storm cannot fit are reported as such);
* ``abstraction.py --alg6`` and ``dp.py --alg6`` -- Table II with Alg. 6, I = 25.

and joins their Markdown into ``benchmarks/results/tables.md``.  The paper's columns are
its own machine's (one i9 core); ours are this machine's, printed beside for scale.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PARTS = (("abstraction.py", (), "abstraction"), ("dp.py", (), "dp"),
         ("abstraction.py", ("--alg6",), "abstraction_alg6"), ("dp.py", ("--alg6",), "dp_alg6"))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the two largest cases")
    parser.add_argument("--repeats", type=int, default=3, help="DP repeats (median)")
    parser.add_argument("--join", action="store_true",
                        help="run nothing: join the results the four scripts last wrote")
    args = parser.parse_args()
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    status, sections = 0, []
    for script, extra, name in PARTS:
        argv = [sys.executable, str(HERE / script), *extra, *(["--quick"] if args.quick else [])]
        if script == "dp.py" and not extra:
            argv += ["--repeats", str(args.repeats)]
        print(f"== {' '.join(argv[1:])}", flush=True)
        code = 0 if args.join else subprocess.run(argv, check=False).returncode
        status = status or code
        result = HERE / "results" / f"{name}.md"
        if code == 0 and result.exists():
            sections.append(result.read_text().replace("# ", "## ", 1))
        else:
            sections.append(f"## {name}\n\nfailed (exit {code}); see the console output.\n")
    title = "joined" if args.join else "started"
    text = "\n".join([f"# Tables I and II ({title} {started})", "", *sections])
    (HERE / "results" / "tables.md").write_text(text)
    print(f"written to {HERE / 'results' / 'tables.md'}")
    return status


if __name__ == "__main__":
    sys.exit(main())
