"""The independent checker: accepts what check-library produced, rejects every mutant."""

from __future__ import annotations

import json
import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsverify.artifacts import canonical_json, sha256_hex
from nsverify.checker import InputProblem, check_certificate
from nsverify.cli import main
from nsverify.nn import ReluNetwork, save_library
from nsverify.spec import load_task
from tests.libraries import project_library, random_saved_library
from tests.mutants import build_corpus

ROOT = Path(__file__).resolve().parents[1]
DUBINS = ROOT / "specs" / "dubins.toml"


@pytest.fixture(scope="module")
def certified(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A projected, certified 6-network Dubins library and its certificate."""
    folder = tmp_path_factory.mktemp("certified")
    pairs = [(0, 5), (11, 17), (55, 100), (400, 0), (401, 239), (799, 120)]
    random_saved_library(folder / "lib", DUBINS, (6,), 11, pairs)
    assert project_library(folder / "lib", DUBINS, folder / "fixed") == 0
    return folder / "fixed" / "certificate.json", folder / "fixed"


def test_valid_certificate_checks(certified: tuple[Path, Path]) -> None:
    cert, lib = certified
    report = check_certificate(cert, lib, DUBINS)
    assert report.verified, report.failures()
    assert len(report.entries) == 6 and all(e.seconds_z3 > 0 for e in report.entries)
    assert all("split-tree proof" in e.reason for e in report.entries)
    cross = check_certificate(cert, lib, DUBINS, use_z3=True)  # z3 agrees with the proofs
    assert cross.verified and all("and by z3" in e.reason for e in cross.entries)


def test_every_mutant_is_rejected_with_its_reason(certified: tuple[Path, Path],
                                                  tmp_path: Path) -> None:
    cert, lib = certified
    corpus = build_corpus(cert, lib, DUBINS, tmp_path)
    assert len(corpus) >= 27
    for name, mutant, library, expected in corpus:
        try:
            report = check_certificate(mutant, library, DUBINS)
        except InputProblem as exc:  # not a certificate of the documented form (exit 2)
            reasons = str(exc)
        else:
            assert not report.verified, f"mutant {name} was accepted"
            reasons = " | ".join(report.failures())
        assert expected in reasons, f"mutant {name}: expected {expected!r}, got {reasons}"


def _float_inside_exact_outside() -> tuple[float, float, float]:
    """a, b with fl(a*b) rounded down: the float product equals the bound, exact is above."""
    rng = np.random.default_rng(0)
    while True:
        a, b = float(rng.uniform(4, 5.5)), float(rng.uniform(4, 5.5))
        if Fraction(a) * Fraction(b) - Fraction(a * b) > Fraction(5, 10**16):
            return a, b, a * b


def test_float_inside_exact_outside_is_rejected(tmp_path: Path) -> None:
    a, b, hi = _float_inside_exact_outside()
    gap = float(Fraction(a) * Fraction(b) - Fraction(hi))
    assert 5e-16 < gap < 4e-15
    spec = tmp_path / "line.toml"
    spec.write_text(f"""
name = "line"
[state_space]
lower = [0.0]
upper = [1.0]
cells = [1]
[controller_space]
lower = [[0.0, -10.0]]
upper = [[{hi!r}, 10.0]]
cells = [[1, 1]]
[dynamics]
model = "integrator"
noise_std = [0.1]
[propositions]
goal = [ {{ lower = [0.9], upper = [1.0] }} ]
[task]
formula = "F[0,2] goal"
horizon = 2
initial = [ {{ lower = [0.0], upper = [1.0] }} ]
probability = 0.5
""")
    task = load_task(spec)
    net = ReluNetwork.from_layers([([[a]], [0.5]), ([[b]], [0.0])])
    k_float = net.weights[1] @ net.weights[0]
    assert k_float[0, 0] <= hi, "the float check says inside"
    save_library(tmp_path / "lib", task.state_grid, task.controller_grid, [(0, 0)], [net],
                 task.sha256)
    cert = tmp_path / "cert.json"
    assert main(["check-library", str(tmp_path / "lib"), "--spec", str(spec),
                 "--certificate", str(cert)]) == 1, "the producer must not certify it"
    doc = json.loads(cert.read_text())
    assert doc["entries"][0]["status"] == "violates"
    doc["entries"][0]["status"] = "certified"  # a forged claim
    cert.write_text(json.dumps(doc))
    report = check_certificate(cert, tmp_path / "lib", spec)
    assert not report.verified
    assert "above P's" in report.failures()[0] and f"by {gap:.3e}" in report.failures()[0]


@given(st.integers(0, 2**32 - 1), st.sampled_from([(4,), (6,), (3, 3)]))
@settings(max_examples=8, deadline=None)
def test_checker_accepts_what_check_library_produced(seed: int, hidden: tuple[int, ...]) -> None:
    import tempfile

    rng = np.random.default_rng(seed)
    pairs = [(int(rng.integers(800)), int(rng.integers(240))) for _ in range(3)]
    pairs = sorted(set(pairs))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        random_saved_library(folder / "lib", DUBINS, hidden, seed, pairs)
        code = project_library(folder / "lib", DUBINS, folder / "fixed")
        report = check_certificate(folder / "fixed" / "certificate.json", folder / "fixed",
                                   DUBINS)
        doc = json.loads((folder / "fixed" / "certificate.json").read_text())
        certified = {(e["q"], e["P"]) for e in doc["entries"]
                     if e["status"] in ("certified", "projected-and-certified")}
        verified = {(e.q, e.P) for e in report.entries if e.verified}
        assert certified == verified, report.failures()
        assert (code == 0) == (len(certified) == len(pairs))


def test_check_certificate_cli(certified: tuple[Path, Path], tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    cert, lib = certified
    assert main(["check-certificate", str(cert), "--library", str(lib), "--spec",
                 str(DUBINS), "--workers", "2"]) == 0
    assert "VERIFIED" in capsys.readouterr().out
    doc = json.loads(cert.read_text())
    doc["entries"][0]["lipschitz"] = "0/1"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    assert main(["check-certificate", str(bad), "--library", str(lib), "--spec",
                 str(DUBINS)]) == 1
    assert "lipschitz" in capsys.readouterr().out
    (tmp_path / "junk.json").write_text("{")
    assert main(["check-certificate", str(tmp_path / "junk.json"), "--library", str(lib),
                 "--spec", str(DUBINS)]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_lipschitz_psd_for_two_outputs() -> None:
    """K' = [[3, 0], [0, 4]] (over 2^1: scale 1 halves the integers): ||K'||_2 = 4."""
    from nsverify.checker.entries import Rejected, _check_lipschitz
    from nsverify.checker.network import Affine

    k = [Affine((6, 0), 0, 1), Affine((0, 8), 2, 1)]
    _check_lipschitz("4/1", [k])
    with pytest.raises(Rejected):
        _check_lipschitz(f"{math.floor(4 * 2**20) - 1}/{2**20}", [k])
    with pytest.raises(Rejected):  # one output: ||k'|| = 5 for k' = (3, 4)
        _check_lipschitz(f"{5 * 2**30 - 1}/{2**30}", [[Affine((3, 4), 0, 0)]])
    _check_lipschitz("5/1", [[Affine((3, 4), 7, 0)]])


@given(st.integers(0, 2**32 - 1), st.sampled_from([(3,), (4, 3), (2, 2, 2)]),
       st.integers(1, 3))
@settings(max_examples=60, deadline=None)
def test_integer_network_maps_equal_the_float_network(seed: int, hidden: tuple[int, ...],
                                                      m: int) -> None:
    """The checker's integer composition is the exact value of the float network: at
    random points, on every pattern there, it agrees with numpy to rounding, and its
    pre-activations' signs reproduce the pattern."""
    from nsverify.checker.network import ExactNetwork, Point

    rng = np.random.default_rng(seed)
    sizes = [2, *hidden, m]
    layers = [(rng.normal(size=(sizes[i + 1], sizes[i])), rng.normal(size=sizes[i + 1]))
              for i in range(len(sizes) - 1)]
    net = ReluNetwork.from_layers(layers)
    exact = ExactNetwork(layers, 2)
    for x in rng.uniform(-2, 2, size=(5, 2)):
        from nsverify.verify.regions import pattern_at

        pattern = pattern_at(net, x)[0]
        point = Point.of([Fraction(float(v)) for v in x])
        pre = exact.pre(pattern)
        assert all((f.sign_at(point) > 0) == (bit == "1") for f, bit in zip(pre, pattern,
                                                                             strict=True))
        values = [float(sum((f.coefficient(d) * Fraction(float(v)) for d, v in enumerate(x)),
                            f.coefficient(2))) for f in exact.output(pattern)]
        assert np.allclose(values, net(x[None, :])[0], atol=1e-9)


@given(st.integers(0, 2**32 - 1), st.sampled_from([(2,), (3, 2), (1, 2, 2)]),
       st.integers(1, 2))
@settings(max_examples=40, deadline=None)
def test_integer_output_map_is_the_rational_composition(seed: int, hidden: tuple[int, ...],
                                                        m: int) -> None:
    """On every pattern -- all-off last layers and zero weights included -- the output map
    equals the composition of the layers in Fraction arithmetic, entry for entry."""
    import itertools

    from nsverify.checker.network import ExactNetwork

    rng = np.random.default_rng(seed)
    sizes = [2, *hidden, m]
    layers = [(rng.normal(size=(sizes[i + 1], sizes[i])) * (rng.random((sizes[i + 1], sizes[i]))
                                                           < 0.7),
               rng.normal(size=sizes[i + 1]) * (rng.random() < 0.5))
              for i in range(len(sizes) - 1)]
    exact = ExactNetwork(layers, 2)
    for bits in itertools.product("01", repeat=sum(hidden)):
        pattern = "".join(bits)
        rows = [[Fraction(int(i == j)) for j in range(3)] for i in range(2)]  # [A | c]
        rows.append([Fraction(0), Fraction(0), Fraction(1)])
        start = 0
        for index, (w, b) in enumerate(layers):
            mapped = [[sum((Fraction(float(w[r][k])) * rows[k][d] for k in range(len(w[r]))),
                           Fraction(0)) + (Fraction(float(b[r])) if d == 2 else 0)
                       for d in range(3)] for r in range(len(w))]
            if index < len(hidden):
                on = pattern[start:start + len(w)]
                mapped = [row if bit == "1" else [Fraction(0)] * 3
                          for row, bit in zip(mapped, on, strict=True)]
                start += len(w)
            rows = mapped
        got = [[f.coefficient(d) for d in range(3)] for f in exact.output(pattern)]
        assert got == rows, pattern
    for bad in ("", "1" * (sum(hidden) + 1), "2" * sum(hidden)):
        with pytest.raises(ValueError, match="is not a pattern"):
            exact.output(bad)


def _line_task(tmp_path: Path) -> Path:
    spec = tmp_path / "line.toml"
    spec.write_text("""
name = "line"
[state_space]
lower = [0.0]
upper = [1.0]
cells = [2]
[controller_space]
lower = [[-1.0, -1.0]]
upper = [[1.0, 1.0]]
cells = [[1, 1]]
[dynamics]
model = "integrator"
noise_std = [0.1]
[propositions]
goal = [ { lower = [0.5], upper = [1.0] } ]
[task]
formula = "F[0,2] goal"
horizon = 2
initial = [ { lower = [0.0], upper = [0.5] } ]
probability = 0.5
""")
    return spec


def test_a_library_listing_one_pair_twice_is_refused(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """The review's repro: the manifest lists (0, 0) twice; network #0 is outside P and #1
    inside.  Indexing by (q, P) checked only #1, and set comparisons hid the duplicate."""
    spec = _line_task(tmp_path)
    task = load_task(spec)
    outside = ReluNetwork.from_layers([([[1.0]], [0.0]), ([[5.0]], [0.0])])  # K' = 5 > 1
    inside = ReluNetwork.from_layers([([[1.0]], [0.0]), ([[0.5]], [0.0])])
    save_library(tmp_path / "good", task.state_grid, task.controller_grid, [(0, 0)], [inside])
    assert main(["check-library", str(tmp_path / "good"), "--spec", str(spec)]) == 0
    save_library(tmp_path / "bad", task.state_grid, task.controller_grid, [(0, 0), (1, 0)],
                 [outside, inside])
    manifest = json.loads((tmp_path / "bad" / "manifest.json").read_text())
    manifest["entries"][1]["q"] = 0
    (tmp_path / "bad" / "manifest.json").write_text(json.dumps(manifest))
    cert = json.loads((tmp_path / "good" / "certificate.json").read_text())
    cert["library_sha256"] = sha256_hex(canonical_json(manifest))
    (tmp_path / "forged.json").write_bytes(canonical_json(cert))
    capsys.readouterr()
    for extra in ([], ["--z3"]):
        assert main(["check-certificate", str(tmp_path / "forged.json"), "--library",
                     str(tmp_path / "bad"), *extra]) == 2
        assert "entries[1]: duplicates (q=0, P=0)" in capsys.readouterr().err
    assert main(["bound", str(spec), "--library", str(tmp_path / "bad"), "--certificate",
                 str(tmp_path / "forged.json")]) == 2
    assert "duplicates (q=0, P=0)" in capsys.readouterr().err


BAD_LIBRARIES = sorted(p for p in (Path(__file__).parent / "assets" / "bad_libraries").iterdir()
                       if p.is_dir())


@pytest.mark.parametrize("folder", BAD_LIBRARIES, ids=[p.name for p in BAD_LIBRARIES])
def test_the_checker_applies_every_structural_rule_of_the_library(folder: Path) -> None:
    """Exactly the declared tensor set (a layers.2.* beyond the architecture is not
    ignored), float64, integer entries, no duplicate JSON keys: the checker's own reader
    refuses each corrupt library with the same reason as the loader."""
    from nsverify.checker.inputs import read_library

    expected = (folder / "expect.txt").read_text().strip()
    if expected == "manifest.json is missing":
        expected = "cannot read the library manifest"
    with pytest.raises(InputProblem) as info:
        read_library(folder)
    assert expected in str(info.value)


def test_duplicate_keys_nan_and_infinity_are_refused(certified: tuple[Path, Path],
                                                     tmp_path: Path) -> None:
    """One byte string, one meaning: json.loads lets the last duplicate win and reads NaN;
    the trusted base refuses both, in certificates and in specs."""
    from nsverify.checker.inputs import read_spec

    cert, lib = certified
    data = cert.read_bytes()
    assert data.count(b'"lipschitz":') >= 2
    cases = {
        "duplicate key 'lipschitz'": data.replace(b'"lipschitz":', b'"lipschitz":"0/1",'
                                                 b'"lipschitz":', 1),
        "NaN has no JSON spelling": data.replace(b'"projection_objective":', b'"x":NaN,'
                                                 b'"projection_objective":', 1),
        "Infinity has no JSON spelling": data.replace(b'"projection_objective":',
                                                      b'"x":-Infinity,"projection_objective":', 1),
    }
    for fragment, forged in cases.items():
        (tmp_path / "forged.json").write_bytes(forged)
        with pytest.raises(InputProblem, match=fragment):
            check_certificate(tmp_path / "forged.json", lib, DUBINS)
    spec = tmp_path / "nan.toml"
    spec.write_text(DUBINS.read_text().replace("noise_std = [0.05, 0.05, 0.05]",
                                               "noise_std = [0.05, nan, 0.05]"))
    with pytest.raises(InputProblem, match=r"noise_std\[1\] is nan"):
        read_spec(spec)


def test_a_certificate_binds_the_grids_not_the_task(certified: tuple[Path, Path],
                                                    tmp_path: Path) -> None:
    """A comment appended to the spec, or another obstacle, changes the task but not what
    the certificate proves, so it still verifies; other grids do not."""
    cert, lib = certified
    assert check_certificate(cert, lib).verified  # no spec at all
    changed = tmp_path / "changed.toml"
    changed.write_text(DUBINS.read_text().replace(
        "upper = [3.499999999, 2.999999999, 6.283185307179586]",
        "upper = [2.999999999, 2.999999999, 6.283185307179586]") + "\n# a comment\n")
    assert load_task(changed).sha256 != load_task(DUBINS).sha256
    assert check_certificate(cert, lib, changed).verified
    other = tmp_path / "other.toml"
    other.write_text(DUBINS.read_text().replace("cells = [10, 10, 8]", "cells = [10, 10, 16]"))
    report = check_certificate(cert, lib, other)
    assert not report.verified and "grids: the library's grids differ" in report.failures()[0]


def test_one_library_and_certificate_serve_every_workspace(certified: tuple[Path, Path],
                                                           tmp_path: Path) -> None:
    """The paper trains once and reveals the task at runtime: plans for the five runtime
    obstacle configurations reuse the same certificate, with no re-certification."""
    from nsverify.artifacts import keygen

    cert, lib = certified
    before = cert.read_bytes()
    specs = [ROOT / "specs" / f"dubins_c{config}.toml" for config in range(5)]
    assert len({load_task(spec).sha256 for spec in specs}) == 5
    for spec in specs:
        assert check_certificate(cert, lib, spec).verified
    keygen(tmp_path / "key")
    assert main(["plan", str(specs[0]), "--library", str(lib), "--certificate", str(cert),
                 "--key", str(tmp_path / "key"), "-o", str(tmp_path / "c0.plan")]) == 0
    assert main(["verify-plan", str(tmp_path / "c0.plan"), "--public-key",
                 str(tmp_path / "key.pub"), "--spec", str(specs[0]), "--library", str(lib),
                 "--certificate", str(cert)]) == 0
    assert cert.read_bytes() == before


@given(st.text(alphabet="0123456789-/+ .e\u0661\uff11", max_size=12))
@settings(max_examples=500, deadline=None)
def test_rationals_are_exactly_the_documented_form(text: str) -> None:
    """parse_ratio accepts exactly -?[0-9]+/[1-9][0-9]* (ASCII digits), nothing else."""
    import re

    from nsverify.checker.exact import RationalError, parse_ratio

    accepted = re.fullmatch(r"-?[0-9]+/[1-9][0-9]*", text, flags=re.ASCII) is not None
    try:
        p, q = parse_ratio(text)
    except RationalError:
        assert not accepted
    else:
        assert accepted and Fraction(p, q) == Fraction(*map(int, text.split("/")))


def test_rational_digit_limit_is_exact_on_both_sides() -> None:
    """Up to MAX_DIGITS digits a side parse; one more is refused, saying why; the
    certificate scan finds a run of MAX_DIGITS + 1 digits anywhere, and only such a run."""
    from nsverify.checker.exact import MAX_DIGITS, RationalError, parse_ratio
    from nsverify.checker.inputs import InputProblem, _digit_limit

    most = "9" * MAX_DIGITS
    assert parse_ratio(f"-{most}/{most}") == (-int(most), int(most))
    for text in (f"{most}9/1", f"1/{most}9"):
        with pytest.raises(RationalError, match="4,001 digits is longer"):
            parse_ratio(text)
    _digit_limit(f'["{most}/{most}", 1{"0" * (MAX_DIGITS - 1)}]'.encode(), "c")
    for data in (f'x{most}9', f'{most}9', f'["1/2", "-{most}7/3"]'):
        with pytest.raises(InputProblem, match="more than the 4,000 digits"):
            _digit_limit(data.encode(), "c")
