"""Re-run every benchmark and study README.md cites, then regenerate README.md's figures.

    python benchmarks/run_all.py                 # everything cited (budget: 45 min, 2 cores)
    python benchmarks/run_all.py --all           # and Study 4 (17 min more)
    python benchmarks/run_all.py --only dfa dp   # some parts
    python benchmarks/run_all.py --list          # the parts, their peers, what is missing

Each part runs in its own process, one after the other (never two timings at once), and
writes its results file (``benchmarks/results/NAME.md`` and ``NAME.json``) with its
provenance.  A part whose peer is not installed still runs and prints its own columns;
the rows that need the peer say so, and the summary lists the missing peers.  At the end
``python -m benchmarks.readme`` puts the new figures into README.md, and the run's own
record (``run_all.md``/``.json``: each part's exit status and wall time) is written.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

try:  # imported as benchmarks.run_all (tests): leave sys.path alone, or a process the
    from benchmarks.harness import GOAL, ROOT, emit  # importer spawns finds our distributed.py
except ImportError:  # run as a script
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from harness import GOAL, ROOT, emit

BUDGET_S = 45 * 60


@dataclass(frozen=True)
class Part:
    """One benchmark script, its arguments, and the peers its comparison rows need."""

    name: str
    argv: tuple[str, ...]
    peers: tuple[str, ...] = ()
    in_budget: bool = True  # run without --all (README quotes its figures)


PARTS = (
    Part("demo", ("dubins_end_to_end.py",)),
    Part("imdp_scenario", ("imdp_scenario.py",)),
    Part("imdp", ("imdp.py", "--cells", "30", "--parts", "15")),
    Part("checker", ("checker.py",)),
    Part("check_library", ("check_library.py",)),
    Part("regions", ("regions.py",), ("nnenum",)),
    Part("dfa", ("dfa.py",), ("spot",)),
    Part("tables", ("tables.py",), ("stormpy",)),
    Part("training", ("training.py",), ("stable_baselines3",)),
    Part("distributed", ("distributed.py",), ("dask",)),  # not benchmarks/distributed.py
    Part("study1", ("study1.py", "--nearest", "25,50,100")),
    Part("study2", ("study2.py",)),
    Part("study3", ("study3.py",)),
    # 17 minutes on 2 cores (PPO to its plateau, then the planner on five workspaces):
    # beyond the 45-minute budget, so only with --all; README quotes none of its figures.
    Part("study4", ("study4.py",), ("stable_baselines3",), in_budget=False),
)


def missing_peers(part: Part) -> list[str]:
    """The peers of ``part`` that this machine lacks."""
    out = []
    for peer in part.peers:
        if peer == "nnenum":
            python = os.environ.get("NNENUM_PYTHON", "/work/.peers/nnenum/bin/python")
            if not Path(python).exists():
                out.append("nnenum (set NNENUM_PYTHON)")
        elif importlib.util.find_spec(peer) is None:
            out.append(peer)
    return out


#: The performance goals a whole run must show, as (results file, fact): each is listed
#: whether or not its file states it ("not measured" when it does not).
GOALS = (("dubins_end_to_end", "goal"), ("training", "goal"), ("checker", "goal"),
         ("check_library", "goal"), ("distributed", "goal_check_certificate"),
         ("distributed", "goal_check_library"))


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _record(path: Path) -> tuple[dict[str, object], dict[str, object]] | str:
    """(facts, provenance) of a results record, or why it cannot be read."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as exc:
        return f"unreadable ({type(exc).__name__})"
    if not isinstance(data, dict) or not isinstance(data.get("facts"), dict) or \
            not isinstance(data.get("provenance"), dict):
        return "not a results record"
    return data["facts"], data["provenance"]


def goal_table(results: Path = ROOT / "benchmarks" / "results") -> str:
    """Every performance goal: those of :data:`GOALS` first, then any other ``goal...``
    fact a results file states (``run_all.json`` itself excepted), each with the commit
    and date of the run that measured it; a goal that is missing, unreadable or not in
    :func:`harness.goal`'s form says so rather than vanishing."""
    records = {p.stem: _record(p) for p in sorted(results.glob("*.json")) if p.stem != "run_all"}
    wanted = list(GOALS) + sorted((name, key) for name, rec in records.items()
                                  if not isinstance(rec, str) for key in rec[0]
                                  if key.startswith("goal") and (name, key) not in GOALS)
    lines = ["| goal | verdict | results file | commit | date |", "|---|---|---|---|---|"]
    for name, key in wanted:
        rec = records.get(name, "not measured (no results file)")
        if isinstance(rec, str):
            lines.append(f"| {name}.{key} | {_cell(rec)} | {name}.json | - | - |")
            continue
        facts, prov = rec
        text = facts.get(key)
        match = GOAL.match(text) if isinstance(text, str) else None
        what, verdict = (match["what"], text[len(match["what"]) + 2:]) if match else \
            (f"{name}.{key}", "not measured" if text is None else f"not a goal: {text!r}")
        lines.append(f"| {_cell(what)} | {_cell(verdict)} | {name}.json | "
                     f"{_cell(prov.get('commit', 'no commit recorded'))} | "
                     f"{_cell(prov.get('date', 'no date recorded'))} |")
    return "\n".join(lines)


def run(part: Part) -> tuple[int, float]:
    """Run one part in its own process; its exit status and wall time."""
    script, *args = part.argv
    start = time.perf_counter()
    code = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args],
                          cwd=ROOT, check=False).returncode
    return code, time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", metavar="PART", help="run only these parts")
    parser.add_argument("--list", action="store_true", help="list the parts and exit")
    parser.add_argument("--all", action="store_true",
                        help="also the parts beyond the budget (study4, 17 min)")
    args = parser.parse_args()
    names = {p.name for p in PARTS}
    unknown = sorted(set(args.only or ()) - names)
    if unknown:
        print(f"error: unknown part(s) {', '.join(unknown)}; the parts: "
              f"{', '.join(p.name for p in PARTS)}", file=sys.stderr)
        return 2
    parts = [p for p in PARTS if (p.name in args.only if args.only else
                                  p.in_budget or args.all)]
    if args.list:
        for p in parts:
            lacking = missing_peers(p)
            print(f"{p.name:14} python benchmarks/{' '.join(p.argv)}"
                  + ("" if p.in_budget else "   (only with --all)")
                  + (f"   (missing peer: {', '.join(lacking)})" if lacking else ""))
        return 0
    return _run_parts(parts, whole=not args.only)


def _run_parts(parts: list[Part], whole: bool) -> int:
    from rich.progress import Progress

    rows, status, total = [], 0, 0.0
    with Progress() as progress:
        bar = progress.add_task("benchmarks", total=len(parts))
        for part in parts:
            progress.update(bar, description=f"{part.name}")
            lacking = missing_peers(part)
            code, seconds = run(part)
            total += seconds
            status = status or (code != 0)
            rows.append([part.name, f"python benchmarks/{' '.join(part.argv)}", str(code),
                         f"{seconds:.0f}", ", ".join(lacking) or "-"])
            progress.advance(bar)
    note = (f"total {total / 60:.1f} min (budget {BUDGET_S // 60} min: "
            f"{'met' if total <= BUDGET_S else 'MISSED'})")
    goals = goal_table()
    if whole:  # a partial run is not a record of the whole; written before README reads it
        emit("run_all", "All benchmarks, one after the other",
             ["part", "command", "exit", "seconds", "missing peers"], rows,
             [note, "performance goals, from the results files' facts named goal...:", goals],
             facts={"total": note, "performance_goals": goals},
             repeats=1)
    print(goals)
    print(note)
    readme = subprocess.run([sys.executable, "-m", "benchmarks.readme"], cwd=ROOT,
                            check=False).returncode
    print(f"README.md regenerated: exit {readme}")
    return 1 if status or readme else 0


if __name__ == "__main__":
    sys.exit(main())
