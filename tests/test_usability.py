"""Usability as a new user meets it: self-contained docs and help, literal messages,
warnings where the outcome is surprising, key errors in plain words, progress off a
terminal, reuse of checks and models, and importing networks."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsverify.cli import build_parser, main
from nsverify.errors import SpecError
from nsverify.spec import load_task, loads_task
from tests.libraries import certified_toy

ROOT = Path(__file__).resolve().parents[1]
TOY = ROOT / "specs" / "toy_t1.toml"


def _line_spec(props: str, formula: str, cells: int = 4) -> str:
    return f"""
name = "line"
[state_space]
lower = [0.0]
upper = [4.0]
cells = [{cells}]
[controller_space]
lower = [[-0.5, -1.0]]
upper = [[0.5, 1.0]]
cells = [[1, 2]]
[dynamics]
model = "integrator"
noise_std = [0.2]
[propositions]
{props}
[task]
formula = "{formula}"
horizon = 3
initial = [ {{ lower = [0.0], upper = [1.0] }} ]
probability = 0.9
"""


@pytest.fixture(scope="module")
def toy(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return certified_toy(tmp_path_factory.mktemp("toy"), TOY)


# -- docs and help ------------------------------------------------------------------

def test_docs_are_in_the_repository_and_nothing_points_outside() -> None:
    for name in ("spec.md", "formats.md", "guarantees.md"):
        assert (ROOT / "docs" / name).is_file()
    readme = (ROOT / "README.md").read_text()
    assert all(f"docs/{name}" in readme for name in ("spec.md", "formats.md", "guarantees.md"))
    texts = [readme, *(p.read_text() for p in (ROOT / "docs").glob("*.md")),
             *(p.read_text() for p in (ROOT / "nsverify").rglob("*.py")),
             *(p.read_text() for p in (ROOT / "specs").glob("*.toml"))]
    assert not [t for t in texts if "DESIGN" in t]


def _subparsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out += [sub, *_subparsers(sub)]
    return out


def test_every_option_has_help_and_every_command_a_description() -> None:
    for parser in _subparsers(build_parser()):
        assert parser.description, parser.prog
        for action in parser._actions:
            if not isinstance(action, argparse._SubParsersAction | argparse._HelpAction):
                assert action.help, f"{parser.prog} {action.dest} has no help"


def test_help_shows_defaults_and_points_at_the_docs(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "closed-loop runs (default: 1000)" in out and "docs/guarantees.md" in out


# -- literal messages -------------------------------------------------------------

def test_square_brackets_are_printed_literally(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "line.toml"
    spec.write_text(_line_spec('goal = [ { lower = [3.5], upper = [4.0] } ]', "F[0,3] goal")
                    .replace("initial = [ { lower = [0.0], upper = [1.0] } ]",
                             "initial = [ { lower = [0.0], upper = [1.0] }, "
                             "{ lower = [1.2], upper = [1.5] } ]"))
    assert main(["spec", "check", str(spec)]) == 0
    out = capsys.readouterr().out
    assert "[task].initial box 1" in out  # used to print as ".initial box 1"
    assert main(["dfa", "F[0,2] a", "--letters", "{} {a}"]) == 0
    assert main(["demo", "--help"]) == 0
    capsys.readouterr()


# -- warnings where the outcome is surprising ---------------------------------------

def test_a_goal_that_covers_no_whole_cell_warns() -> None:
    task = loads_task(_line_spec('goal = [ { lower = [1.5], upper = [2.5] } ]', "F[0,3] goal"))
    assert any("[propositions].goal (positive polarity) labels no cell" in w
               for w in task.warnings)


def test_an_enlarged_and_a_clipped_obstacle_warn() -> None:
    props = 'goal = [ { lower = [3.0], upper = [4.0] } ]\n' \
            'obs = [ { lower = [1.5], upper = [2.5] }, { lower = [3.9], upper = [4.5] } ]'
    task = loads_task(_line_spec(props, "F[0,3] goal & G[0,3] !obs"))
    text = " | ".join(task.warnings)
    assert "obs (negative polarity): its boxes cover about 1.1 cells' volume; the sound " \
           "labelling enlarges it to 3 cells" in text
    assert "box 1 reaches outside X on axis [0]" in text and "clipped" in text


def test_did_you_mean() -> None:
    with pytest.raises(SpecError, match="did you mean 'goal'"):
        loads_task(_line_spec('goal = [ { lower = [3.0], upper = [4.0] } ]', "F[0,3] gaol"))
    with pytest.raises(SpecError, match="did you mean 'horizon'"):
        loads_task(_line_spec('goal = [ { lower = [3.0], upper = [4.0] } ]', "F[0,3] goal")
                   .replace("horizon = 3", "horizon = 3\nhorizn = 3"))


def test_plan_lists_cell_coordinates_and_warns_below_p(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """A goal the toy robot cannot reach in one step: V̂_0 < p is a warning with its
    margin, beside the reminder that V̂_0 is not a guarantee."""
    paths = certified_toy(tmp_path / "t", TOY)
    spec = tmp_path / "short.toml"
    spec.write_text(paths["spec"].read_text().replace("F[0,3] q6", "F[0,1] q6"))
    capsys.readouterr()
    assert main(["plan", str(spec), "--library", str(paths["lib"]), "--certificate",
                 str(paths["cert"]), "--key", str(paths["key"]), "-o",
                 str(tmp_path / "p.plan")]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "[0, 1) × [0, 1)" in out  # the initial cell's coordinates
    assert re.search(r"warning: the smallest V̂_0 over the initial cells, 0\.\d+, is below "
                     r"the required p = 0\.9 \(margin -0\.\d+\)", out)
    assert "not a guarantee" in out


# -- keys ---------------------------------------------------------------------------

def test_key_mistakes_are_explained(toy: dict[str, Path], tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["keygen", "-o", str(tmp_path / "other")]) == 0
    signer = json.loads(toy["pub"].read_text())["keyid"]
    given = json.loads((tmp_path / "other.pub").read_text())["keyid"]
    capsys.readouterr()
    assert main(["verify-plan", str(toy["plan"]), "--public-key",
                 str(tmp_path / "other.pub")]) == 1
    out = " ".join(capsys.readouterr().out.split())
    assert f"the plan is signed by key {signer}, but the public key given has key id {given}" \
        in out
    assert main(["verify-plan", str(toy["plan"]), "--public-key", str(toy["key"])]) == 2
    assert "is a private key, not a public one" in capsys.readouterr().err


# -- progress and reuse -------------------------------------------------------------

def test_progress_lines_off_a_terminal(toy: dict[str, Path],
                                       capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-certificate", str(toy["cert"]), "--library", str(toy["lib"])]) == 0
    assert "checking entries exactly: 12/12" in capsys.readouterr().out


def test_plan_reuses_a_passed_check_and_no_cache_forces_it(toy: dict[str, Path], tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str],
                                                           ) -> None:
    argv = ["plan", str(toy["spec"]), "--library", str(toy["lib"]), "--certificate",
            str(toy["cert"]), "--key", str(toy["key"]), "-o", str(tmp_path / "again.plan")]
    capsys.readouterr()
    assert main(argv) == 0  # the fixture's plan already passed the check
    assert "exact check of the 12 entries skipped" in capsys.readouterr().out
    (tmp_path / "again.plan").unlink()
    assert main([*argv, "--no-cache"]) == 0
    out = capsys.readouterr().out
    assert "skipped" not in out and "checking entries exactly: 12/12" in out
    changed = tmp_path / "cert.json"  # other bytes, the same claims: the same jobs, a hit
    changed.write_bytes(toy["cert"].read_bytes() + b"\n")
    (tmp_path / "again.plan").unlink()
    argv[argv.index(str(toy["cert"]))] = str(changed)
    assert main(argv) == 0
    assert "skipped" in capsys.readouterr().out
    claims = json.loads(toy["cert"].read_text())  # other claims: a miss
    claims["entries"][0]["lipschitz"] = "1000/1"
    changed.write_text(json.dumps(claims))
    (tmp_path / "again.plan").unlink()
    assert main(argv) == 0
    assert "skipped" not in capsys.readouterr().out


def test_plan_reads_the_model_written_by_abstract(toy: dict[str, Path], tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from nsverify.artifacts import load_public_key
    from nsverify.planning.plan import read_envelope, verify_plan

    model = tmp_path / "model.npz"
    assert main(["abstract", str(toy["spec"]), "-o", str(model)]) == 0
    argv = ["plan", str(toy["spec"]), "--library", str(toy["lib"]), "--certificate",
            str(toy["cert"]), "--key", str(toy["key"]), "-o", str(tmp_path / "m.plan"),
            "--model", str(model)]
    assert main(argv) == 0
    key = load_public_key(toy["pub"])
    ours = verify_plan(read_envelope(tmp_path / "m.plan"), key).plan
    built = verify_plan(read_envelope(toy["plan"]), key).plan
    assert np.array_equal(ours.policy, built.policy)
    assert np.array_equal(ours.values.view(np.uint64), built.values.view(np.uint64))
    other = tmp_path / "other.npz"
    assert main(["abstract", str(ROOT / "specs" / "toy_t2.toml"), "-o", str(other)]) == 0
    argv[-1], argv[-3] = str(other), str(tmp_path / "n.plan")
    capsys.readouterr()
    assert main(argv) == 2
    assert "was built from the task with identity" in capsys.readouterr().err


# -- importing networks -------------------------------------------------------------

def test_import_export_certify_plan(toy: dict[str, Path], tmp_path: Path) -> None:
    """Networks trained elsewhere: export two networks to ONNX, list them, import them,
    certify and plan -- the README's workflow."""
    pytest.importorskip("onnx", reason="onnx not installed: pip install onnx")
    rows = []
    for q, p in ((0, 0), (0, 1)):
        out = tmp_path / f"q{q}_p{p}.onnx"
        assert main(["export-onnx", str(toy["lib"]), "--entry", f"{q},{p}", "-o", str(out)]) == 0
        rows.append({"q": q, "P": p, "onnx": out.name})
    (tmp_path / "nets.json").write_text(json.dumps(rows))
    assert main(["import-library", str(toy["spec"]), "--list", str(tmp_path / "nets.json"),
                 "-o", str(tmp_path / "imported")]) == 0
    assert main(["check-library", str(tmp_path / "imported"), "--spec", str(toy["spec"])]) == 0
    (tmp_path / "nets.csv").write_text("q,P,onnx\n0,0,q0_p0.onnx\n0,0,q0_p1.onnx\n")
    assert main(["import-library", str(toy["spec"]), "--list", str(tmp_path / "nets.csv"),
                 "-o", str(tmp_path / "twice")]) == 2  # one pair listed twice


def test_import_a_torch_bundle(toy: dict[str, Path], tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    torch = pytest.importorskip("torch")
    from nsverify.nn import load_library

    lib = load_library(toy["lib"])
    modules = [lib.network(i).to_torch() for i in range(len(lib))]
    torch.save({"entries": [list(e) for e in lib.entries],
                "state_dicts": [m.state_dict() for m in modules]}, tmp_path / "bundle.pt")
    assert main(["import-library", str(toy["spec"]), "--torch", str(tmp_path / "bundle.pt"),
                 "-o", str(tmp_path / "fromtorch")]) == 0
    back = load_library(tmp_path / "fromtorch")
    assert back.entries == lib.entries
    assert all(np.array_equal(back.network(i).weights[-1], lib.network(i).weights[-1])
               for i in range(len(lib)))
    wide = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU(), torch.nn.Linear(4, 2))
    torch.save({"entries": [[0, 0]], "state_dicts": [wide.state_dict()]}, tmp_path / "bad.pt")
    capsys.readouterr()
    assert main(["import-library", str(toy["spec"]), "--torch", str(tmp_path / "bad.pt"),
                 "-o", str(tmp_path / "bad")]) == 2
    assert "maps 3 inputs to 2 outputs; the spec needs 2 -> 2" in capsys.readouterr().err


def test_spec_warnings_name_the_file() -> None:
    task = load_task(ROOT / "specs" / "dubins.toml")
    assert not task.warnings  # the shipped specs are aligned


@settings(max_examples=200, deadline=None)
@given(startup=st.floats(0, 1e4), per_unit=st.floats(1e-3, 100), total=st.integers(5, 10**6),
       seen=st.integers(0, 10**6))
def test_the_first_eta_is_the_steady_rate_not_the_start_up(startup: float, per_unit: float,
                                                           total: int, seen: int) -> None:
    """Work that starts after ``startup`` seconds and then finishes a unit every
    ``per_unit`` seconds: once an ETA is shown it is the true remaining time (a rate over
    the start-up, as before, was off by up to startup / per_unit)."""
    from nsverify.report.progress import ETA_SECONDS, ETA_UNITS, eta_seconds

    done = min(1 + seen, total)
    now = startup + per_unit * done
    eta = eta_seconds(total, done, (startup + per_unit, 1), now)
    known = done - 1 >= ETA_UNITS and per_unit * (done - 1) >= ETA_SECONDS
    assert (eta is not None) == known
    if eta is not None:
        assert eta == pytest.approx(per_unit * (total - done), rel=1e-9)


def test_a_public_key_given_as_key_is_named(toy: dict[str, Path],
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """`plan --key key.pub` says it got the public key, whatever the file's mode (it
    used to refuse the 0644 file as a leaked private key, then fail on PEM framing)."""
    import os

    pub = toy["pub"]
    for mode in (0o644, 0o600):
        os.chmod(pub, mode)
        code = main(["plan", str(toy["spec"]), "--library", str(toy["lib"]), "--certificate",
                     str(toy["cert"]), "--key", str(pub), "-o", str(pub.parent / "x.plan")])
        err = capsys.readouterr().err
        assert code == 2, err
        assert f"{pub} is a public key; --key takes the private key ({toy['key']}" in err
        assert "leaked" not in err and "Framing" not in err
    os.chmod(pub, 0o644)


def test_spec_check_warns_when_the_initial_set_starts_in_an_obstacle(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (ROOT / "specs" / "dubins.toml").read_text()
    start = "initial = [ { lower = [0.5, 1.0, 0.0], upper = [1.0, 1.5, 6.283185307179586] } ]"
    assert start in text
    for box, expect in (("[1.0, 2.0, 0.0], upper = [2.0, 3.0", "from all 32 initial cells"),
                        ("[0.5, 2.0, 0.0], upper = [1.5, 2.5", "from 8 of the 16 initial"),
                        ("[0.5, 1.0, 0.0], upper = [1.0, 1.5", None)):
        spec = tmp_path / "s.toml"
        spec.write_text(text.replace(start, f"initial = [ {{ lower = {box}, "
                                            "6.283185307179586] } ]"))
        assert main(["spec", "check", str(spec)]) == 0
        err = capsys.readouterr().out
        err = " ".join(err.split())
        if expect is None:
            assert "cannot be satisfied" not in err
        else:
            assert expect in err and "labelled obs" in err
    later = text.replace(start, "initial = [ { lower = [1.0, 2.0, 0.0], upper = [2.0, 3.0, "
                                "6.283185307179586] } ]").replace("G[0,40] !obs", "G[1,40] !obs")
    spec.write_text(later)  # an obstacle avoided from step 1 on: a start in it is no failure
    assert main(["spec", "check", str(spec)]) == 0
    assert "cannot be satisfied" not in capsys.readouterr().out
