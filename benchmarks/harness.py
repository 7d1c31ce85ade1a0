"""The one harness every benchmark and study uses: provenance, repetitions, thread
settings, and each table printed and written to ``benchmarks/results/``.

A benchmark script does only its experiment::

    from harness import emit, limit_threads, timed

    limit_threads(1)                                  # BLAS, OpenMP, torch: one thread
    t, result = timed(lambda: work(), repeats=3)      # t.min, t.median, t.repeats
    emit("name", "Title", ["case", "s (min / median)"], [["a", t.text()]],
         facts={"speed": f"{t.median:.2f} s"})

``emit`` writes ``results/NAME.md`` (the table under a provenance block) and
``results/NAME.json`` (the same provenance, the rows, and the named *facts* that
README.md quotes).  README.md never carries a measured number by hand: each one sits
between ``<!-- results NAME.KEY -->`` and ``<!-- /results -->`` and is regenerated from
``NAME.json`` by ``python -m benchmarks.readme`` (``tests/test_readme_results.py`` fails
when the two disagree).

Provenance recorded for every file: the commit (marked when the code differs from
it), the date, the machine (CPUs, memory), the load average when the script started and
when it wrote the file, the exact command, the thread limits in force (the
``threads`` argument names every tool's setting row by row where they differ), and the
repetitions behind each timed figure.
"""

from __future__ import annotations

import json
import os
import platform
import re
import shlex
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"
ROOT = RESULTS.parents[1]
# A benchmark measures this checkout's nsverify, never an installed copy (an editable
# install may point at another checkout): importing the harness puts ROOT first, and
# :func:`commit` flags a run whose nsverify was imported from elsewhere all the same.
if str(ROOT) not in sys.path[:1]:
    sys.path.insert(0, str(ROOT))
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                    "NUMBA_NUM_THREADS")
STARTED = time.strftime("%Y-%m-%d %H:%M:%S %Z")
LOAD_BEFORE = os.getloadavg()
_COMMIT_AT_START: list[str] = []  # the code's state when this script started


@dataclass(frozen=True)
class Timing:
    """Wall times of ``repeats`` runs of one thing (seconds)."""

    min: float
    median: float
    repeats: int

    @classmethod
    def of(cls, values: Sequence[float]) -> Timing:
        """The min and median of measured ``values``."""
        return cls(min(values), statistics.median(values), len(values))

    def text(self, digits: int = 2, scale: float = 1.0) -> str:
        """``min / median (n=R)`` with ``scale`` applied (1e3 for milliseconds)."""
        return (f"{self.min * scale:.{digits}f} / {self.median * scale:.{digits}f} "
                f"(n={self.repeats})")


def timed(fn: Callable[[], object], repeats: int) -> tuple[Timing, object]:
    """Time ``repeats`` calls of ``fn`` (>= 3 for a claim); the timing and the last result."""
    times, result = [], None
    for _ in range(max(repeats, 1)):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return Timing.of(times), result


def median_time(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    """The median of :func:`timed` (for tables that print only the median)."""
    timing, result = timed(fn, repeats)
    return timing.median, result


def limit_threads(count: int) -> str:
    """Limit BLAS/OpenMP pools (this process, via threadpoolctl, and its children, via
    the environment) and torch's intra-op pool to ``count`` threads; the description
    that goes into the provenance."""
    for name in THREAD_VARIABLES:
        os.environ[name] = str(count)
    from threadpoolctl import threadpool_limits

    threadpool_limits(count)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(count)
    return f"{count} (BLAS/OpenMP via threadpoolctl and {', '.join(THREAD_VARIABLES)}; torch)"


def threads() -> str:
    """The thread settings visible to this process, for the provenance."""
    env = {name: os.environ[name] for name in THREAD_VARIABLES if name in os.environ}
    parts = [f"{k}={v}" for k, v in env.items()] or ["no thread variables set"]
    try:
        from threadpoolctl import threadpool_info

        pools = sorted({f"{p['internal_api']}:{p['num_threads']}" for p in threadpool_info()})
        parts.append("pools " + ", ".join(pools))
    except ImportError:
        pass
    if "torch" in sys.modules:
        parts.append(f"torch {sys.modules['torch'].get_num_threads()}")
    return "; ".join(parts)


def commit() -> str:
    """The short commit of the checkout, marked when nsverify/, benchmarks/ or specs/
    differ from it (a result measured on uncommitted code says so), or when it is not
    the state the run started in (the code changed during the run)."""
    head = _git("rev-parse", "--short", "HEAD")
    dirty = _git("status", "--porcelain", "--", "nsverify", "benchmarks", "specs",
                 ":!benchmarks/results")
    now = head + (" (with uncommitted changes)" if dirty else "")
    module = sys.modules.get("nsverify")
    where = Path(getattr(module, "__file__", None) or ROOT / "nsverify").resolve()
    if not where.is_relative_to(ROOT):  # the figures are of another copy's code
        now += f" (but nsverify was imported from {where.parent}, not this checkout)"
    if _COMMIT_AT_START and _COMMIT_AT_START[0] != now:
        return f"{now} (changed during the run, which started at {_COMMIT_AT_START[0]})"
    return now


def child() -> dict[str, Any]:
    """``subprocess.run`` keywords under which ``python -m nsverify`` (or ``-c``) runs this
    checkout's code: PYTHONPATH leads with ROOT, and the working directory is ROOT, since
    ``-m`` and ``-c`` put the working directory first on the path (another checkout's
    ``nsverify/`` there would be imported instead)."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return {"env": {**os.environ, "PYTHONPATH": path}, "cwd": ROOT}


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, text=True, capture_output=True,
                          check=False).stdout.strip()


_COMMIT_AT_START.append(commit())


def load(values: Sequence[float] | None = None) -> str:
    """The 1, 5 and 15 minute load averages against the CPUs this process may use."""
    one, five, fifteen = values if values is not None else os.getloadavg()
    return f"load {one:.2f} / {five:.2f} / {fifteen:.2f} on {_cpus()} CPUs"


def _cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else \
        os.cpu_count() or 1


def machine() -> str:
    """Host, CPUs, memory and Python."""
    mem = ""
    try:
        with open("/proc/meminfo") as handle:
            info = dict(line.split(":", 1) for line in handle)
        total = int(info["MemTotal"].split()[0]) / 2**20
        avail = int(info["MemAvailable"].split()[0]) / 2**20
        mem = f", {total:.1f} GiB RAM ({avail:.1f} GiB available)"
    except (OSError, KeyError, ValueError):
        pass
    return (f"{platform.node()} ({platform.machine()}, {platform.processor() or 'cpu'}), "
            f"{_cpus()} CPUs{mem}, Python {sys.version.split()[0]}")


def command() -> str:
    """The command that ran this script, relative to the repository."""
    script = Path(sys.argv[0]).resolve()
    try:
        shown = str(script.relative_to(ROOT))
    except ValueError:
        shown = str(script)
    return shlex.join(["python", shown, *sys.argv[1:]])


def goal(what: str, measured: float, limit: float, unit: str, how: str = "median", *,
         runs: int, cores: int = 2, void: str | None = None) -> str:
    """A performance goal's verdict, as results facts named ``goal...`` carry it and
    ``run_all`` summarises them: met when ``measured <= limit``, judged only on at least
    3 runs on a machine of ``cores`` CPUs, and only when the run's outputs are sound
    (``void`` names what is not: "not judged", with the reason).  The
    measured figure is printed with as many digits as it takes to agree with the verdict.

    >>> goal("nsverify demo", 67.2, 90, "s", runs=3, cores=_cpus())
    'nsverify demo: at most 90 s; measured 67.2 s (median of 3): met'
    >>> goal("check", 1.0004, 1, "ms", runs=3, cores=_cpus())
    'check: at most 1 ms; measured 1.0004 ms (median of 3): MISSED'
    """
    met = measured <= limit
    shown = next(text for digits in range(3, 18) if
                 ((text := f"{measured:.{digits}g}") and (float(text) <= limit) == met))
    verdict = "met" if met else "MISSED"
    if void:
        verdict = f"not judged ({void})"
    elif runs < 3:
        verdict = f"not judged (only {runs} run{'s' * (runs != 1)})"
    elif _cpus() != cores:
        verdict = f"not judged ({_cpus()} CPUs; the goal is for {cores})"
    return f"{what}: at most {limit:g} {unit}; measured {shown} {unit} ({how} of {runs}): " \
        f"{verdict}"


#: What :func:`goal` writes, for the readers that check and tabulate goals.
GOAL = re.compile(r"^(?P<what>.+): at most (?P<limit>[\d.e+-]+) (?P<unit>.+?); measured "
                  r"(?P<measured>[\d.e+-]+) (?P=unit) \((?P<how>[^()]+)\): "
                  r"(?P<verdict>met|MISSED|not judged \(.+\))$")


def ratio(num: float | None, den: float | None, digits: int = 2) -> str:
    """``num / den`` with enough digits that a small ratio is never shown as 0.00."""
    if num is None or den is None or den <= 0:
        return "-"
    r = num / den
    if r == 0:
        return "0"
    if abs(r) >= 10 ** -digits:
        return f"{r:.{digits}f}x"
    return f"{r:.2g}x"


def provenance(threads_text: str | None, repeats: str | int | None) -> dict[str, str]:
    """The provenance block of a results file, taken now."""
    return {"commit": commit(), "date": STARTED, "machine": machine(),
            "load_before": load(LOAD_BEFORE), "load_after": load(),
            "command": command(), "threads": threads_text or threads(),
            "repetitions": str(repeats) if repeats is not None else "see the columns"}


def emit(name: str, title: str, columns: Sequence[str], rows: Sequence[Sequence[str]],
         notes: Sequence[str] = (), started: str | None = None, *,
         facts: Mapping[str, str] | None = None, threads: str | None = None,
         repeats: str | int | None = None) -> Path:
    """Print the table (rich) and write ``results/NAME.md`` and ``results/NAME.json``
    atomically.  ``facts`` are the figures README.md may quote, by key."""
    _print(title, columns, rows, notes)
    prov = provenance(threads, repeats)
    if started:
        prov["date"] = started
    RESULTS.mkdir(exist_ok=True)
    lines = [f"# {title}", "", *[f"* {k.replace('_', ' ')}: {v}" for k, v in prov.items()],
             "", "| " + " | ".join(columns) + " |", "|" + "---:|" * len(columns)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    lines += ["", *[f"* {note}" for note in notes]]
    path = RESULTS / f"{name}.md"
    record = {"name": name, "title": title, "provenance": prov, "columns": list(columns),
              "rows": [[str(c) for c in row] for row in rows], "notes": list(notes),
              "facts": dict(facts or {})}
    # Two files, each written atomically: the record README quotes first, the page after;
    # a run stopped between them leaves a page whose provenance differs from its record,
    # which tests/test_readme_results.py reports.
    write_atomic(RESULTS / f"{name}.json", json.dumps(record, indent=1, ensure_ascii=False)
                 + "\n")
    write_atomic(path, "\n".join(lines) + "\n")
    print(f"written to {path} and {name}.json")
    return path


def _print(title: str, columns: Sequence[str], rows: Sequence[Sequence[str]],
           notes: Sequence[str]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for col in columns:
        table.add_column(col, justify="right")
    for row in rows:
        table.add_row(*[str(c) for c in row])
    console = Console(width=220)
    console.print(table)
    for note in notes:
        console.print(note)


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, then rename it over ``path``."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def save_figure(fig: object, name: str, dpi: int = 130) -> Path:
    """Save a matplotlib figure as ``results/NAME`` atomically (Agg backend)."""
    path = RESULTS / name
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=dpi, bbox_inches="tight")  # type: ignore[attr-defined]
    os.replace(tmp, path)
    return path
