"""Theorem 1/2 constants on hand-computed examples, their monotonicity and ordering."""

from __future__ import annotations

import math
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsverify.bounds import SQRT_2_OVER_PI, theorem_constants
from nsverify.checker.bounds import recompute_bound
from nsverify.checker.inputs import read_spec
from nsverify.spec import load_task, loads_task

ROOT = Path(__file__).resolve().parents[1]


def line_spec(cells: int = 4, k_cells: int = 2, b_cells: int = 2, sigma: float = 0.1) -> str:
    return f"""
name = "line"
[state_space]
lower = [0.0]
upper = [2.0]
cells = [{cells}]
[controller_space]
lower = [[-0.5, -1.0]]
upper = [[0.5, 1.0]]
cells = [[{k_cells}, {b_cells}]]
[dynamics]
model = "integrator"
params = {{ B = [[2.0]] }}
noise_std = [{sigma}]
[propositions]
goal = [ {{ lower = [1.5], upper = [2.0] }} ]
[task]
formula = "F[0,3] goal"
horizon = 5
initial = [ {{ lower = [0.0], upper = [0.5] }} ]
probability = 0.5
"""


def test_integrator_constants_by_hand() -> None:
    task = loads_task(line_spec())
    c = theorem_constants(task, {0: Fraction(1, 4), 1: Fraction(1, 2)}, dfa_states=3)
    assert c is not None
    # by hand: cells of width 0.5 -> eta_q = 0.25; partition sides 0.5 and 1.0 -> eta_P = 1
    assert float(c.eta_q) == pytest.approx(0.25) and float(c.eta_P) == pytest.approx(1.0)
    assert float(c.L_X) == pytest.approx(math.sqrt(4 + 1)) and float(c.L_X_paper) == 2.0
    # L_P = sup ||[K' | b']||_F over the controller box, the bias included (the paper's)
    l_p = math.sqrt(0.5**2 + 1.0**2)
    assert float(c.L_P) == pytest.approx(l_p) and Fraction(5, 4) <= c.L_P ** 2
    k = math.sqrt(2 / math.pi) / 0.1
    lam, b = k * 1.0, k * 2.0  # Lip_x f = 1, Lip_u f = ||B|| = 2
    nn = lam * 0.25 + b * 0.5 * 0.25 + math.sqrt(2) * math.sqrt(5) * b * 1.0
    star = lam * 0.25 + b * l_p * 0.25 + 2 * math.sqrt(2) * math.sqrt(5) * b * 1.0
    assert float(c.delta_nn) == pytest.approx(nn, rel=1e-9)
    assert c.delta_nn >= Fraction(nn) * (1 - Fraction(1, 10**12))
    assert float(c.delta_star) == pytest.approx(star, rel=1e-9)
    assert c.worst_cell == 1 and Fraction(1, 2) == c.L
    assert float(c.bound_theorem1) == pytest.approx(5 * 3 * nn, rel=1e-9)
    assert c.bound_z_free <= c.bound_theorem1 <= c.bound_theorem2


def test_dubins_cell_constants() -> None:
    task = load_task(ROOT / "specs" / "dubins.toml")
    c = theorem_constants(task, {0: Fraction(1, 10)}, dfa_states=83)
    assert c is not None
    a = 0.3
    lip_x = (a + math.sqrt(a * a + 4)) / 2
    assert float(c.Lambda) == pytest.approx(math.sqrt(2 / math.pi) / 0.05 * lip_x, rel=1e-9)
    assert float(c.B) == pytest.approx(math.sqrt(2 / math.pi) / 0.05 * 1.0, rel=1e-9)
    half_diag = math.sqrt(0.25**2 + 0.25**2 + (math.pi / 8) ** 2)
    assert float(c.eta_q) == pytest.approx(half_diag, rel=1e-12)
    assert Fraction(math.sqrt(2 / math.pi)) < SQRT_2_OVER_PI
    # the paper's L_P: sup over the whole [K' | b'] box, bias column included
    assert float(c.L_P) == pytest.approx(math.sqrt(3 * 0.1**2 + 1.5**2), rel=1e-12)
    star = c.Lambda * c.eta_q + c.B * c.L_P * c.eta_q + \
        2 * math.sqrt(4) * float(c.L_X) * float(c.B) * float(c.eta_P)
    assert float(c.delta_star) == pytest.approx(float(star), rel=1e-9)


@given(st.floats(0, 1), st.fractions(0, 2, max_denominator=10**6), st.floats(0, 1))
@settings(deadline=None)
def test_reported_lower_bounds_and_margins_round_down(value: float, bound: Fraction,
                                                      p: float) -> None:
    """A guaranteed lower bound printed as a float must not exceed the exact one."""
    from types import SimpleNamespace

    from nsverify.commands.bound import initial_rows

    task = SimpleNamespace(x0=np.array([7]), probability=p)
    (row,) = initial_rows(task, np.array([value]), bound)  # type: ignore[arg-type]
    assert Fraction(row["lower_bound"]) <= Fraction(value) - bound
    assert Fraction(row["margin"]) <= Fraction(value) - bound - Fraction(p)
    assert Fraction(row["lower_bound"]) > Fraction(value) - bound - Fraction(1, 2**40)


@pytest.mark.parametrize(("coarse", "fine"), [((4, 2, 2), (8, 2, 2)), ((4, 2, 2), (4, 4, 4))])
def test_monotone_in_grid_sizes(coarse: tuple[int, int, int], fine: tuple[int, int, int]) -> None:
    a = theorem_constants(loads_task(line_spec(*coarse)),
                          {q: Fraction(1, 4) for q in range(coarse[0])}, 3)
    b = theorem_constants(loads_task(line_spec(*fine)),
                          {q: Fraction(1, 4) for q in range(fine[0])}, 3)
    assert a is not None and b is not None
    assert b.delta_nn < a.delta_nn and b.delta_star < a.delta_star


def test_checker_recomputes_the_z_free_bound(tmp_path: Path) -> None:
    path = tmp_path / "line.toml"
    path.write_text(line_spec())
    task = load_task(path)
    lips = {0: Fraction(1, 4), 1: Fraction(1, 2)}
    c = theorem_constants(task, lips, 3)
    checked = recompute_bound(read_spec(path), lips)
    assert c is not None and checked.certified
    assert abs(checked.bound_z_free - c.bound_z_free) <= c.bound_z_free * Fraction(1, 10**9)


def test_user_model_without_lipschitz_is_not_certified(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(Path(__file__).parent / "assets"))
    text = line_spec().replace('model = "integrator"\nparams = { B = [[2.0]] }',
                               'model = "usermodels:drift"')
    task = loads_task(text)
    assert theorem_constants(task, {0: Fraction(1)}, 3) is None


def test_bound_cli_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from nsverify.cli import main
    from tests.libraries import project_library, random_saved_library

    spec = ROOT / "specs" / "toy_t1.toml"
    random_saved_library(tmp_path / "lib", spec, (3,), 2)
    assert project_library(tmp_path / "lib", spec, tmp_path / "fixed") == 0
    capsys.readouterr()
    assert main(["bound", str(spec), "--library", str(tmp_path / "fixed"), "--certificate",
                 str(tmp_path / "fixed" / "certificate.json"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for key in ("eta_q", "eta_P", "L_X", "L_X_paper", "L_P", "Lambda", "B", "L", "delta_nn",
                "delta_star", "H", "Z", "n", "m", "bound_theorem1", "bound_theorem2",
                "bound_z_free", "vacuous", "initial"):
        assert key in doc, key
    assert doc["bound_z_free"] <= doc["bound_theorem1"] <= doc["bound_theorem2"]
    assert doc["checker"]["agrees"] and doc["vacuous"] == (doc["bound_theorem1"] >= 1)
    assert doc["initial"][0]["q"] == 0 and 0.0 <= doc["initial"][0]["value"] <= 1.0
    assert main(["bound", str(spec), "--library", str(tmp_path / "fixed"), "--certificate",
                 str(tmp_path / "fixed" / "certificate.json"), "--target-epsilon", "0.1"]) == 0
    assert "divide η_q and η_P by" in capsys.readouterr().out
    assert doc["imdp"]["verified"] and doc["initial"][0]["sound_lower"] is not None
    assert main(["bound", str(spec), "--library", str(tmp_path / "fixed"), "--certificate",
                 str(tmp_path / "fixed" / "certificate.json"), "--json", "--no-interval"]) == 0
    bare = json.loads(capsys.readouterr().out)
    assert bare["imdp"] is None and bare["bound_theorem1"] == doc["bound_theorem1"]
    assert all(r["sound_lower"] is None and r["sound_upper"] is None for r in bare["initial"])
    assert main(["bound", str(spec), "--all-pairs", "--no-interval"]) == 2


FACE_SPEC = """
name = "face"
[state_space]
lower = [0.0]
upper = [1.0]
cells = [100]
periodic = [true]
[controller_space]
lower = [[-0.01, -0.01]]
upper = [[0.01, 0.01]]
cells = [[1, 1]]
[dynamics]
model = "integrator"
noise_std = [0.5]
[propositions]
o = [ { lower = [0.49], upper = [0.5] } ]
[task]
formula = "G[0,1] !o"
horizon = 1
initial = [ { lower = [0.5], upper = [0.51] } ]
probability = 0.5
"""


def test_no_guarantee_for_an_initial_cell_whose_face_is_in_the_obstacle(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The review's repro: x0 = 0.5 is in X0 and in the closed obstacle, so Pr = 0 from it;
    cell 50 must be labelled o and `bound` must not print a positive lower bound for it."""
    import json

    from nsverify.cli import main
    from nsverify.nn import ReluNetwork, save_library

    spec = tmp_path / "face.toml"
    spec.write_text(FACE_SPEC)
    task = load_task(spec)
    assert task.x0.tolist() == [50] and "o" in task.labelling.letter(50)
    pairs = [(q, 0) for q in range(100)]
    nets = [ReluNetwork.from_layers([([[1.0]], [0.0]), ([[0.0]], [0.0])]) for _ in pairs]
    save_library(tmp_path / "lib", task.state_grid, task.controller_grid, pairs, nets)
    assert main(["check-library", str(tmp_path / "lib"), "--spec", str(spec)]) == 0
    capsys.readouterr()
    assert main(["bound", str(spec), "--library", str(tmp_path / "lib"), "--certificate",
                 str(tmp_path / "lib" / "certificate.json"), "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["initial"]
    assert row["q"] == 50 and row["value"] == 0.0 and row["lower_bound"] <= 0.0


EXTREME = sorted((Path(__file__).parent / "assets" / "extreme_specs").glob("*.toml"))


@pytest.mark.parametrize("path", EXTREME, ids=[p.stem for p in EXTREME])
def test_bounds_terminate_on_extreme_specs(path: Path) -> None:
    """The review's hangs: X = [0, 1e-170] looped forever in the producer's square root,
    B = 1e-200 I in the checker's spectral bound; B = 1e200 I overflowed a float."""
    task = load_task(path)
    lips = {q: Fraction(1) for q in range(task.state_grid.n_cells)}
    c = theorem_constants(task, lips, 3)
    assert c is not None and c.eta_q >= 0 and c.bound_theorem1 >= 0
    checked = recompute_bound(read_spec(path), lips)
    assert checked.certified and checked.bound_z_free >= c.bound_z_free * (1 - Fraction(1, 10**6))


@settings(max_examples=300, deadline=None)
@given(num=st.integers(-10**400, 10**400), den=st.integers(1, 10**400))
def test_round_up_and_down_bracket_every_rational(num: int, den: int) -> None:
    from nsverify.bounds import round_down, round_up

    value = Fraction(num, den)
    up, down = round_up(value), round_down(value)
    top = Fraction(sys.float_info.max)
    if math.isfinite(up):  # the smallest float at or above the value
        below = math.nextafter(up, -math.inf)
        assert Fraction(up) >= value and (not math.isfinite(below) or value > Fraction(below))
    else:
        assert value > top
    if math.isfinite(down):  # the largest float at or below it
        above = math.nextafter(down, math.inf)
        assert Fraction(down) <= value and (not math.isfinite(above) or value < Fraction(above))
    else:
        assert value < -top
