"""README.md's and docs/'s measured figures are the results files' (benchmarks/readme.py)."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.readme import DOCUMENTS, MARK, PROVENANCE, figures, render  # noqa: E402

README = (ROOT / "README.md").read_text()
TEXTS = {str(path.relative_to(ROOT)): path.read_text() for path in DOCUMENTS}
#: What a measured figure looks like: a duration, a speed-up or a Clopper-Pearson interval.
MEASURED = re.compile(r"\b\d+(?:[.,]\d+)?(?:-\d+(?:\.\d+)?)? ?(?:s|ms|µs|min|minutes?|"
                      r"seconds?|hours?|h|%|x|×)(?![\w(]| ?\d)"
                      r"|\[0\.\d{2,}, [01]\.\d{2,}\]|\bhalf the time\b")
#: Numbers with those shapes that are settings, not measurements.
SETTINGS = ("for 30 s", "45 minutes", "45-minute", "99%", "(10%)", "goal: at most 10 s",
            "at least 3x", "within 1.15x", "a 95%",
            "2.5 x the matrix")


def _unmarked(text: str) -> str:
    """README without its marked figures, code blocks and inline code."""
    text = MARK.sub("", text)
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    return re.sub(r"`[^`\n]*`", "", text)


def test_readme_and_docs_quote_results_files() -> None:
    assert figures(README), "README.md quotes no results file"
    assert set(TEXTS) >= {"README.md", "docs/guarantees.md"}


@pytest.mark.parametrize("name", sorted(TEXTS))
def test_every_marked_figure_is_its_results_file(name: str) -> None:
    bad = [f"{name}:{f.line} {f.name}.{f.key}: {f.problem or 'differs'}"
           for f in figures(TEXTS[name]) if f.problem or f.shown != f.measured]
    assert not bad, "run `python -m benchmarks.readme`:\n" + "\n".join(bad)


@pytest.mark.parametrize("name", sorted(TEXTS))
def test_every_results_comment_is_a_marker(name: str) -> None:
    """A mistyped marker would render as sourced while nothing checks it."""
    prose = re.sub(r"`[^`\n]*`", "", re.sub(r"```.*?```", "", TEXTS[name], flags=re.S))
    comments = re.findall(r"<!--.*?-->", prose, flags=re.S)
    loose = [c for c in comments if "result" in c.lower()
             and not re.fullmatch(r"<!-- results [a-z0-9_]+\.[a-z0-9_]+ -->|<!-- /results -->", c)]
    assert not loose, loose


@pytest.mark.parametrize("name", sorted(TEXTS))
def test_no_measured_number_outside_the_markers(name: str) -> None:
    text = _unmarked(TEXTS[name])
    for setting in SETTINGS:
        text = text.replace(setting, "")
    hits = [m.group(0) for m in MEASURED.finditer(text)]
    assert not hits, f"measured-looking numbers not taken from a results file: {hits}"


def test_every_results_file_carries_its_provenance() -> None:
    folder = ROOT / "benchmarks" / "results"
    stems = sorted({p.stem for p in folder.glob("*.md")} | {p.stem for p in folder.glob("*.json")})
    assert stems
    quoted = {f.name for text in TEXTS.values() for f in figures(text)}
    for stem in stems:
        table, record = folder / f"{stem}.md", folder / f"{stem}.json"
        assert record.exists(), f"{table.name} has no {record.name} (provenance)"
        assert table.exists(), f"{record.name} has no {table.name} (a run stopped between them)"
        prov = json.loads(record.read_text())["provenance"]
        assert all(str(prov.get(k, "")).strip() for k in PROVENANCE), (record.name, prov)
        page = table.read_text()  # the page is the record's (not torn by a stopped run)
        assert f"* commit: {prov['commit']}\n" in page, f"{table.name}: not {record.name}'s run"
        assert f"* date: {prov['date']}\n" in page, f"{table.name}: not {record.name}'s run"
        if stem in quoted:  # README's figures come from committed code
            assert "uncommitted" not in prov["commit"], f"{record.name}: uncommitted code"


def test_every_stated_goal_is_in_form_and_its_verdict_follows_from_its_figures() -> None:
    from benchmarks.harness import GOAL

    for record in sorted((ROOT / "benchmarks" / "results").glob("*.json")):
        facts = json.loads(record.read_text()).get("facts", {})
        for key, text in facts.items():
            if not key.startswith("goal"):
                continue
            match = GOAL.match(text)
            assert match, f"{record.name}: {key} is not in harness.goal's form: {text!r}"
            met = float(match["measured"]) <= float(match["limit"])
            if not match["verdict"].startswith("not judged"):
                assert match["verdict"] == ("met" if met else "MISSED"), (record.name, text)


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


def test_the_goal_table_lists_every_goal_with_its_run(tmp_path: Path) -> None:
    from benchmarks.harness import goal
    from benchmarks.run_all import GOALS, goal_table

    prov = {k: f"{k}-value" for k in PROVENANCE}
    demo = goal("the demo", 91.0, 90, "s", runs=3, cores=2)
    (tmp_path / "dubins_end_to_end.json").write_text(json.dumps({"provenance": prov, "facts": {
        "goal": demo, "goal_extra": goal("more | less", 0.5, 1, "ms", runs=3),
        "speed": "not a goal"}}))
    (tmp_path / "training.json").write_text("{not json")
    (tmp_path / "checker.json").write_text(json.dumps({"provenance": prov, "facts": {
        "goal": 1.0}}))
    (tmp_path / "run_all.json").write_text(json.dumps({"provenance": prov, "facts": {
        "goals_old": demo}}))
    rows = goal_table(tmp_path).splitlines()[2:]
    assert len(rows) == len(GOALS) + 1  # run_all's own record is not read
    assert rows[0] == (f"| the demo | {demo[len('the demo: '):]} | dubins_end_to_end.json | "
                       "commit-value | date-value |")
    assert "MISSED" in rows[0] or "not judged" in rows[0]
    assert rows[1].startswith("| training.goal | unreadable (JSONDecodeError) |")
    assert rows[2].startswith("| checker.goal | not a goal: 1.0 |")
    assert all("| not measured (no results file) |" in r for r in rows[3:len(GOALS)])
    assert rows[-1].startswith("| more \\| less | at most 1 ms; measured 0.5 ms")


def test_a_goal_prints_a_figure_that_agrees_with_its_verdict() -> None:
    from benchmarks.harness import GOAL, goal

    for measured, limit in ((90.04, 90), (1.1549, 1.15), (1.0004, 1), (0.9996, 1), (90, 90)):
        match = GOAL.match(goal("x", measured, limit, "s", runs=3, cores=2))
        assert match and (float(match["measured"]) <= limit) == (measured <= limit)
    assert "not judged (only 1 run)" in goal("x", 1, 2, "s", runs=1, cores=2)
    assert "not judged (--quick)" in goal("x", 1, 2, "s", runs=3, cores=2, void="--quick")


def test_importing_the_benchmarks_leaves_the_path_alone() -> None:
    """A benchmark folder on sys.path would hand spawned processes (Dask's workers) our
    benchmarks/distributed.py instead of Dask's distributed package."""
    folder = str(ROOT / "benchmarks")
    import benchmarks.harness
    import benchmarks.run_all  # noqa: F401

    assert folder not in [str(Path(p or ".").resolve()) for p in sys.path]
