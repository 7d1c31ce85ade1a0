"""The checker's own formula reader agrees with the grammar (nsverify/logic/grammar.lark):
it accepts exactly the texts lark accepts, white space anywhere included, and reads the
same polarities as the producer's parser + negation normal form."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from nsverify.checker.labelling import polarities as checker_polarities
from nsverify.geometry.labelling import polarities as producer_polarities
from nsverify.logic import parse
from nsverify.logic.parser import _parser
from tests.strategies import formula_texts

NAMES = {"positive": {True}, "negative": {False}, "both": {True, False}}


@given(formula_texts())
@settings(max_examples=400, deadline=None)
def test_the_two_polarity_readers_agree(text: str) -> None:
    producer = {k: NAMES[v] for k, v in producer_polarities(parse(text)).items()}
    assert checker_polarities(text) == producer


def _lark_accepts(text: str) -> bool:
    import lark

    try:
        _parser().parse(text)
    except lark.exceptions.LarkError:
        return False
    return True


def _checker_accepts(text: str) -> bool:
    try:
        checker_polarities(text)
    except ValueError:
        return False
    return True


@given(formula_texts(depth=3), st.data())
@settings(max_examples=400, deadline=None)
def test_both_readers_accept_the_same_texts(text: str, data: st.DataObject) -> None:
    """Mutations of valid formulas (a character deleted, doubled or replaced)."""
    i = data.draw(st.integers(0, max(len(text) - 1, 0)))
    alphabet = st.sampled_from([*"()[],!&|-<>XFGURtrue_fa019 \t\nZ~.", "\u00a0", "\v"])
    mutant = data.draw(st.sampled_from([
        text[:i] + text[i + 1:], text[:i] + text[i:i + 1] * 2 + text[i + 1:],
        text[:i] + data.draw(alphabet) + text[i + 1:]]))
    assert _checker_accepts(mutant) == _lark_accepts(mutant), repr(mutant)


def test_spaces_inside_bounds() -> None:
    """The review's example: F[0, 3] goal was accepted by the spec loader but not by the
    checker, so a valid spec could not be planned."""
    assert checker_polarities("F[0, 3] goal & G[ 0 ,3 ]\t!obs") == {"goal": {True},
                                                                    "obs": {False}}
