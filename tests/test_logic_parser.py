"""Parser: located errors, co-safety check, printing round trip."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsverify.errors import FormulaError
from nsverify.logic import ast, parse, parse_cosafe
from tests.strategies import cosafe_formulas


@pytest.mark.parametrize(
    ("text", "line", "column", "fragment"),
    [
        ("a & & b", 1, 5, "unexpected '&'"),
        ("a &", 1, 4, "ends too early"),
        ("(a | b", 1, 7, "ends too early"),
        ("Goal", 1, 1, "unexpected character 'G'"),
        ("a U", 1, 4, "ends too early"),
        ("F[3,1] a", 1, 3, "bound [3,1] is empty"),
        ("F[0,x] a", 1, 5, "unexpected 'x'"),
        ("a\n& #", 2, 3, "unexpected character '#'"),
        ("", 1, 1, "empty"),
        ("a b", 1, 3, "unexpected 'b'"),
        ("aUb", 1, 2, "unexpected character 'U'"),
        ("A", 1, 1, "unexpected character 'A'"),
    ],
)
def test_located_errors(text: str, line: int, column: int, fragment: str) -> None:
    with pytest.raises(FormulaError) as info:
        parse(text)
    err = info.value
    assert (err.line, err.column) == (line, column)
    assert fragment in err.message
    assert err.snippet.splitlines()[-1].index("^") == column - 1


@pytest.mark.parametrize(
    ("text", "column", "operator"),
    [
        ("G !obs", 1, "'G'"),
        ("F goal & G !obs", 10, "'G'"),
        ("!F goal", 2, "'F'"),
        ("!(a U b)", 5, "'U'"),
        ("a R b", 3, "'R'"),
        ("(F a) -> b", 2, "'F'"),
        ("a <-> F b", 7, "'F'"),
    ],
)
def test_not_cosafe_names_the_operator(text: str, column: int, operator: str) -> None:
    with pytest.raises(FormulaError) as info:
        parse_cosafe(text)
    assert info.value.column == column
    assert operator in info.value.message and "not co-safe" in info.value.message
    assert "G[0,H]" in (info.value.hint or "")


@pytest.mark.parametrize(
    "text", ["G[0,5] !obs", "!G a", "!(a R b)", "F[0,2] a -> b", "G a -> b", "a U b"])
def test_cosafe_accepted(text: str) -> None:
    parse_cosafe(text)


def test_precedence() -> None:
    assert parse("a | b & c") is ast.disj(ast.atom("a"), ast.conj(ast.atom("b"), ast.atom("c")))
    a, b, c = (ast.atom(x) for x in "abc")
    assert parse("a U b U c") is ast.until(a, ast.until(b, c))
    assert parse("!a U b") is ast.until(ast.neg(a), b)
    assert parse("a & b U c") is ast.conj(a, ast.until(b, c))
    assert parse("a -> b -> c") is parse("a -> (b -> c)")
    assert parse("F[0,2] a U b") is ast.until(ast.eventually(a, 0, 2), b)


@given(cosafe_formulas())
@settings(max_examples=300, deadline=None)
def test_print_parse_round_trip(f: ast.Formula) -> None:
    assert parse(str(f)) is f


_FUZZ = st.text(alphabet="abXFGUR!&|-<>()[]0123, \n_truefals#", max_size=25)


@given(_FUZZ)
@settings(max_examples=1500, deadline=None)
def test_fuzz_only_formula_errors(text: str) -> None:
    try:
        parse_cosafe(text)
    except FormulaError as err:
        lines = text.split("\n")
        assert 1 <= err.line <= len(lines)
        assert 1 <= err.column <= len(lines[err.line - 1]) + 1
        assert err.diagnostics().startswith("error: formula, line")
