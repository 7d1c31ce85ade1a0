"""README.md's measured figures are the results files' (benchmarks/readme.py)."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.readme import MARK, PROVENANCE, figures, render  # noqa: E402

README = (ROOT / "README.md").read_text()
#: What a measured figure looks like: a duration, a speed-up or a Clopper-Pearson interval.
MEASURED = re.compile(r"\b\d+(?:[.,]\d+)?(?:-\d+(?:\.\d+)?)? ?(?:s|ms|µs|min|minutes?|"
                      r"seconds?|hours?|h|%|x|×)(?![\w(]| ?\d)"
                      r"|\[0\.\d{2,}, [01]\.\d{2,}\]|\bhalf the time\b")
#: Numbers with those shapes that are settings, not measurements.
SETTINGS = ("for 30 s", "45 minutes", "45-minute", "99%", "(10%)", "goal: at most 10 s",
            "at least 3x")


def _unmarked(text: str) -> str:
    """README without its marked figures, code blocks and inline code."""
    text = MARK.sub("", text)
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    return re.sub(r"`[^`\n]*`", "", text)


def test_every_marked_figure_is_its_results_file() -> None:
    found = figures(README)
    assert found, "README.md quotes no results file"
    bad = [f"README.md:{f.line} {f.name}.{f.key}: {f.problem or 'differs'}" for f in found
           if f.problem or f.shown != f.measured]
    assert not bad, "run `python -m benchmarks.readme`:\n" + "\n".join(bad)


def test_every_results_comment_is_a_marker() -> None:
    """A mistyped marker would render as sourced while nothing checks it."""
    prose = re.sub(r"`[^`\n]*`", "", re.sub(r"```.*?```", "", README, flags=re.S))
    comments = re.findall(r"<!--.*?-->", prose, flags=re.S)
    loose = [c for c in comments if "result" in c.lower()
             and not re.fullmatch(r"<!-- results [a-z0-9_]+\.[a-z0-9_]+ -->|<!-- /results -->", c)]
    assert not loose, loose


def test_no_measured_number_outside_the_markers() -> None:
    text = _unmarked(README)
    for setting in SETTINGS:
        text = text.replace(setting, "")
    hits = [m.group(0) for m in MEASURED.finditer(text)]
    assert not hits, f"measured-looking numbers not taken from a results file: {hits}"


def test_every_results_file_carries_its_provenance() -> None:
    tables = sorted((ROOT / "benchmarks" / "results").glob("*.md"))
    assert tables
    quoted = {f.name for f in figures(README)}
    for table in tables:
        record = table.with_suffix(".json")
        assert record.exists(), f"{table.name} has no {record.name} (provenance)"
        prov = json.loads(record.read_text())["provenance"]
        assert all(str(prov.get(k, "")).strip() for k in PROVENANCE), (record.name, prov)
        page = table.read_text()  # the page is the record's (not torn by a stopped run)
        assert f"* commit: {prov['commit']}\n" in page, f"{table.name}: not {record.name}'s run"
        assert f"* date: {prov['date']}\n" in page, f"{table.name}: not {record.name}'s run"
        if table.stem in quoted:  # README's figures come from committed code
            assert "uncommitted" not in prov["commit"], f"{record.name}: uncommitted code"


def _results(folder: Path, facts: dict[str, str]) -> Path:
    prov = {k: "x" for k in PROVENANCE}
    (folder / "bench.json").write_text(json.dumps({"provenance": prov, "facts": facts}))
    return folder


def test_a_stale_or_unknown_figure_is_caught(tmp_path: Path) -> None:
    results = _results(tmp_path, {"speed": "3.1 s", "table": "| a |\n| 1 |"})
    text = ("fast: <!-- results bench.speed -->2.0 s<!-- /results -->\n"
            "<!-- results bench.table -->old<!-- /results -->\n")
    stale = figures(text, results)
    assert [f.shown != f.measured for f in stale] == [True, True]
    fixed = render(text, results)
    assert all(f.shown == f.measured for f in figures(fixed, results))
    assert "fast: <!-- results bench.speed -->3.1 s<!-- /results -->" in fixed
    assert figures("<!-- results bench.nope -->1<!-- /results -->", results)[0].problem
    assert figures("<!-- results other.speed -->1<!-- /results -->", results)[0].problem
    with pytest.raises(LookupError):
        render("<!-- results bench.nope -->1<!-- /results -->", results)


def test_provenance_must_be_complete(tmp_path: Path) -> None:
    (tmp_path / "bench.json").write_text(json.dumps(
        {"provenance": {"commit": "abc"}, "facts": {"speed": "1 s"}}))
    (figure,) = figures("<!-- results bench.speed -->1 s<!-- /results -->", tmp_path)
    assert figure.problem and "load_before" in figure.problem


@pytest.mark.parametrize("content", ['[1, 2]', '{"facts": [1]}', '{"provenance": "x"}'])
def test_a_malformed_record_is_reported_not_raised(tmp_path: Path, content: str) -> None:
    (tmp_path / "bench.json").write_text(content)
    (figure,) = figures("<!-- results bench.speed -->1 s<!-- /results -->", tmp_path)
    assert figure.problem and "bench.json" in figure.problem and figure.measured is None


def test_the_goal_table_lists_every_stated_goal_with_its_run(tmp_path: Path) -> None:
    from benchmarks.harness import goal
    from benchmarks.run_all import goal_table

    prov = {k: f"{k}-value" for k in PROVENANCE}
    (tmp_path / "a.json").write_text(json.dumps({"provenance": prov, "facts": {
        "goal": goal("the demo", 91.0, 90, "s"), "goal_b": goal("the check", 0.5, 1, "ms"),
        "speed": "not a goal"}}))
    (tmp_path / "b.json").write_text("{not json")
    table = goal_table(tmp_path)
    rows = table.splitlines()[2:]
    assert rows[0] == ("| the demo | at most 90 s; measured 91 s (median): MISSED | a.json | "
                       "commit-value | date-value |")
    assert rows[1].startswith("| the check | at most 1 ms; measured 0.5 ms (median): met |")
    assert "unreadable" in rows[2] and "b.json" in rows[2] and len(rows) == 3
