"""Language equivalence with Spot 2.13 on random co-safe formulas (skipped without Spot)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings

from nsverify.logic import ast, compile_dfa
from nsverify.logic.interop import to_hoa, to_spot
from tests.strategies import PROPS3, cosafe_formulas

spot = pytest.importorskip("spot", reason="Spot not installed: pip install spottl==2.13.0.1")


@given(cosafe_formulas(PROPS3, depth=4))
@settings(max_examples=300, deadline=None)
def test_language_equals_spot(f: ast.Formula) -> None:
    dfa = compile_dfa(f)
    ours = spot.automaton(to_hoa(dfa))
    assert spot.are_equivalent(ours, spot.formula(to_spot(f))), str(f)


def test_bridge_detects_a_wrong_automaton() -> None:
    dfa = compile_dfa("F[0,2] a")
    wrong = compile_dfa("F[0,1] a")
    right = spot.formula(to_spot(ast.eventually(ast.atom("a"), 0, 2)))
    assert spot.are_equivalent(spot.automaton(to_hoa(dfa)), right)
    assert not spot.are_equivalent(spot.automaton(to_hoa(wrong)), spot.formula("F[0..2] a"))
