"""Regenerate the measured figures of README.md and docs/*.md from
``benchmarks/results/*.json``.

    python -m benchmarks.readme            # rewrite the documents (each atomically)
    python -m benchmarks.readme --check    # exit 1, listing every figure that differs

README.md and docs/ carry no measured number by hand.  Each one sits between two markers::

    <!-- results NAME.KEY -->142 s<!-- /results -->

and is the fact ``KEY`` of ``benchmarks/results/NAME.json``, which a benchmark wrote with
its provenance (``harness.emit``).  A fact with a line break (a table) is placed on its
own lines between the markers.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
README = ROOT / "README.md"
#: The documents whose figures come from the results files.
DOCUMENTS = (README, *sorted((ROOT / "docs").glob("*.md")))
MARK = re.compile(r"<!-- results (?P<name>[a-z0-9_]+)\.(?P<key>[a-z0-9_]+) -->"
                  r"(?P<body>.*?)<!-- /results -->", re.S)
PROVENANCE = ("commit", "date", "machine", "load_before", "load_after", "command",
              "threads", "repetitions")


@dataclass(frozen=True)
class Figure:
    """One marked figure of README.md: where it is, what it says, what the file says."""

    name: str
    key: str
    line: int
    shown: str
    measured: str | None
    problem: str | None


def record(name: str, results: Path = RESULTS) -> dict[str, object] | str:
    """The results record ``NAME.json``, or why it cannot be used."""
    path = results / f"{name}.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as exc:
        return f"{name}.json cannot be read ({type(exc).__name__}: {exc}); run the benchmark"
    if not isinstance(data, dict) or not isinstance(data.get("facts", {}), dict):
        return f"{name}.json is not a results record (an object whose facts are an object)"
    prov = data.get("provenance", {})
    if not isinstance(prov, dict):
        return f"{name}.json: its provenance is not an object"
    missing = [k for k in PROVENANCE if not isinstance(prov.get(k), str) or
               not prov[k].strip()]
    if missing:
        return f"{name}.json: its provenance lacks {', '.join(missing)}"
    if any(flag in prov["commit"] for flag in ("uncommitted", "changed during",
                                                "not this checkout")):
        return (f"{name}.json was measured on code that is not a commit ({prov['commit']}); "
                "commit, then run the benchmark again")
    return data  # type: ignore[no-any-return]


def _body(fact: str) -> str:
    return f"\n{fact}\n" if "\n" in fact else fact


def figures(text: str, results: Path = RESULTS) -> list[Figure]:
    """Every marked figure of ``text``, with the fact it should show."""
    out, cache = [], {}
    for match in MARK.finditer(text):
        name, key = match["name"], match["key"]
        data = cache.setdefault(name, record(name, results))
        line = text.count("\n", 0, match.start()) + 1
        if isinstance(data, str):
            out.append(Figure(name, key, line, match["body"], None, data))
            continue
        fact = data.get("facts", {}).get(key)  # type: ignore[union-attr]
        problem = None if isinstance(fact, str) else f"{name}.json has no fact {key!r}"
        out.append(Figure(name, key, line, match["body"],
                          _body(fact) if isinstance(fact, str) else None, problem))
    return out


def render(text: str, results: Path = RESULTS) -> str:
    """``text`` with every marked figure replaced by its measured fact."""
    def sub(match: re.Match[str]) -> str:
        data = record(match["name"], results)
        if isinstance(data, str):
            raise LookupError(data)
        fact = data.get("facts", {}).get(match["key"])  # type: ignore[union-attr]
        if not isinstance(fact, str):
            raise LookupError(f"{match['name']}.json has no fact {match['key']!r}")
        return f"<!-- results {match['name']}.{match['key']} -->{_body(fact)}<!-- /results -->"

    return MARK.sub(sub, text)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="change nothing; exit 1 when a figure differs from its file")
    args = parser.parse_args()
    status = 0
    for document in DOCUMENTS:
        status = max(status, _update(document, args.check))
    return status


def _update(document: Path, check: bool) -> int:
    """Report (and unless ``check``, fix) the figures of one document; its exit status."""
    text, where = document.read_text(), document.relative_to(ROOT)
    bad = [f for f in figures(text) if f.problem or f.shown != f.measured]
    for f in bad:
        why = f.problem or f"it shows {f.shown.strip()!r}, the file {f.measured!r}"
        print(f"{where}:{f.line}: {f.name}.{f.key}: {why}")
    if check or any(f.problem for f in bad):
        return 1 if bad else 0
    tmp = document.with_name(f".{document.name}.tmp")
    tmp.write_text(render(text))
    tmp.replace(document)
    print(f"{where}: {len(bad)} figure(s) updated from benchmarks/results/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
