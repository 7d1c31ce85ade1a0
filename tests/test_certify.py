"""Certificates: golden bytes, the documented schema, and the check-library command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nsverify.cli import main
from nsverify.nn import ReluNetwork, load_library, random_library, save_library
from nsverify.spec import load_task
from nsverify.verify.certify import certificate_bytes, certify_entry

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).parent / "golden"
TOY = ROOT / "specs" / "toy_t1.toml"


def _toy_entries() -> list[dict]:  # type: ignore[type-arg]
    """Two hand-written 2-2-2 networks on toy cells 0 and 3."""
    task = load_task(TOY)
    nets = {
        (0, 0): ReluNetwork.from_layers([([[1.0, 0.0], [0.0, 1.0]], [-0.5, -0.5]),
                                         ([[0.0, 0.0], [0.0, 0.0]], [0.5, 2.0])]),
        (3, 1): ReluNetwork.from_layers([([[1.0, -1.0], [0.5, 0.5]], [0.0, -1.0]),
                                         ([[0.25, 0.0], [0.0, 0.0]], [1.0, 2.0])]),
    }
    out = []
    for (q, p), net in nets.items():
        ql, qu = task.state_grid.cell_bounds(q)
        pl, pu = task.controller_grid.bounds(p)
        out.append(certify_entry(net, q, p, ql[0], qu[0], pl[0], pu[0], do_project=True).record)
    return out


def test_certificate_golden_bytes() -> None:
    data = certificate_bytes(_toy_entries(), "0" * 64, "1" * 64, {"project": True})
    data = data.replace(b'"version":"0.1.0"', b'"version":"X"')
    assert data == (GOLDEN / "certificate_toy.json").read_bytes()


def test_certificate_matches_schema() -> None:
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads((ROOT / "certificates" / "schema" / "certificate.schema.json").read_text())
    doc = json.loads(certificate_bytes(_toy_entries(), "0" * 64, "1" * 64, {}))
    jsonschema.validate(doc, schema)
    doc["entries"][0]["regions"][0]["K"][0][0] = "0.5"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(doc, schema)


def test_check_library_project_then_recheck(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    task = load_task(ROOT / "specs" / "dubins.toml")
    pairs = [(q, p) for q in (0, 55, 799) for p in (3, 100, 239)]
    pairs, nets = random_library(task.state_grid, task.controller_grid, (6,), pairs, seed=3)
    save_library(tmp_path / "lib", task.state_grid, task.controller_grid, pairs, nets, task.sha256)
    spec = str(ROOT / "specs" / "dubins.toml")
    assert main(["check-library", str(tmp_path / "lib"), "--spec", spec]) == 1
    assert "violates" in capsys.readouterr().out
    assert main(["check-library", str(tmp_path / "lib"), "--spec", spec, "--project",
                 "-o", str(tmp_path / "fixed"), "--workers", "2"]) == 0
    cert = json.loads((tmp_path / "fixed" / "certificate.json").read_text())
    fixed = load_library(tmp_path / "fixed")
    assert cert["library_sha256"] == fixed.sha256 and cert["grids_sha256"] == fixed.grids_sha256
    assert {e["status"] for e in cert["entries"]} <= {"certified", "projected-and-certified"}
    original = load_library(tmp_path / "lib")
    for i in range(len(fixed)):  # hidden layers are never touched
        assert np.array_equal(fixed.network(i).weights[0], original.network(i).weights[0])
    assert main(["check-library", str(tmp_path / "fixed"), "--spec", spec,
                 "--certificate", str(tmp_path / "again.json")]) == 0
    again = json.loads((tmp_path / "again.json").read_text())
    assert {e["status"] for e in again["entries"]} == {"certified"}


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [(["check-library", "/nonexistent", "--spec", str(TOY)], "is not a folder"),
     (["check-library", str(Path(__file__).parent / "assets" / "bad_libraries" / "hash_mismatch"),
       "--spec", str(TOY)], "does not match the manifest"),
     (["check-library", "x", "--spec", str(TOY), "--project"], "--project needs -o"),
     (["check-library", "x", "--spec", "/nonexistent.toml"], "cannot read the spec")],
)
def test_check_library_bad_input(argv: list[str], fragment: str,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err


def test_check_library_resumes_from_its_checkpoint(tmp_path: Path) -> None:
    task = load_task(ROOT / "specs" / "dubins.toml")
    pairs = [(q, p) for q in (3, 90) for p in (7, 200, 51)]
    pairs, nets = random_library(task.state_grid, task.controller_grid, (6,), pairs, seed=8)
    save_library(tmp_path / "lib", task.state_grid, task.controller_grid, pairs, nets, task.sha256)
    spec = str(ROOT / "specs" / "dubins.toml")
    full = ["check-library", str(tmp_path / "lib"), "--spec", spec, "--project"]
    assert main([*full, "-o", str(tmp_path / "a")]) == 0
    # an interrupted run: the process dies after three finished entries
    import subprocess
    import sys

    code = ("import sys; from nsverify.commands import library as L\n"
            "orig = L._append\n"
            "count = [0]\n"
            "def stop(h, i, r):\n"
            "    orig(h, i, r); count[0] += 1\n"
            "    if count[0] == 3: raise SystemExit(9)\n"
            "L._append = stop\n"
            "from nsverify.cli import main\n"
            f"sys.exit(main({[*full, '-o', str(tmp_path / 'c')]!r}))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=False)
    assert proc.returncode == 9
    partial = tmp_path / "c" / "certificate.json.partial"
    assert len(partial.read_text().splitlines()) == 4
    assert main([*full, "-o", str(tmp_path / "c")]) == 0
    assert not partial.exists()
    first = json.loads((tmp_path / "a" / "certificate.json").read_text())
    resumed = json.loads((tmp_path / "c" / "certificate.json").read_text())
    assert first["entries"] == resumed["entries"]
    assert first["library_sha256"] == resumed["library_sha256"]
