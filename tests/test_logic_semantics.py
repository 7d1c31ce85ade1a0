"""The reference evaluator on hand-computed cases (it is the oracle, so it is tested too)."""

from __future__ import annotations

import pytest

from nsverify.errors import FormulaError
from nsverify.logic import holds

E, A, B, AB = frozenset(), frozenset({"a"}), frozenset({"b"}), frozenset({"a", "b"})


@pytest.mark.parametrize(
    ("formula", "word", "loop", "expected"),
    [
        ("a", [A], 0, True),
        ("a", [E, A], 1, False),
        ("X a", [E, A], 1, True),
        ("X X a", [E, A, E], 2, False),
        ("F a", [E, E, A], 2, True),
        ("F a", [E, B], 0, False),
        ("F[0,1] a", [E, E, A], 2, False),
        ("F[2,2] a", [E, E, A], 2, True),
        ("F[1,2] a", [A, E, E], 1, False),
        ("G[0,2] a", [A, A, A, E], 3, True),
        ("G[0,3] a", [A, A, A, E], 3, False),
        ("G[1,2] a", [E, A, A, E], 3, True),
        ("a U b", [A, A, B], 2, True),
        ("a U b", [A, E, B], 2, False),
        ("a U b", [B], 0, True),
        # left must hold from i, also before the lower bound
        ("a U[2,3] b", [A, A, B], 2, True),
        ("a U[2,3] b", [A, E, B], 2, False),
        ("a U[2,3] b", [A, B, E], 2, False),
        ("a R b", [B, B, AB], 2, True),
        ("a R b", [B, E], 1, False),
        ("false R[0,1] b", [B, B, E], 2, True),
        ("G !a", [E, B], 0, True),
        ("G !a", [E, B, A], 1, False),
        ("F G a", [E, A], 1, True),
        ("G F a", [E, A, E], 1, True),
        ("G F a", [A, E], 1, False),
        ("a -> b", [A], 0, False),
        ("a <-> b", [AB], 0, True),
        ("a <-> b", [B], 0, False),
    ],
)
def test_hand_cases(formula: str, word: list[frozenset[str]], loop: int, expected: bool) -> None:
    assert holds(formula, word, loop) is expected


def test_loop_must_leave_a_period() -> None:
    with pytest.raises(FormulaError, match="loop"):
        holds("a", [A], 1)
