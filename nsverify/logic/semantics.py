"""The reference semantics: truth of a formula on an ultimately periodic word.

This evaluator is deliberately independent of the DFA compiler (it shares only the
AST): it reads the semantics of docs/spec.md literally, so the property test "formula truth ==
automaton acceptance" compares two unrelated implementations.

A lasso word is ``word[:loop] · word[loop:]^ω``.  The suffix at an infinite index
``j`` depends only on its position in the lasso, so truth values are memoised per
(subformula, position).

>>> holds("F[0,2] a", [set(), set(), {"a"}], loop=2)
True
>>> holds("!obs U goal", [set(), {"obs"}, {"goal"}], loop=2)
False
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

from nsverify.errors import FormulaError
from nsverify.logic import ast
from nsverify.logic.parser import parse

__all__ = ["holds"]


class _Lasso:
    def __init__(self, word: Sequence[frozenset[str]], loop: int) -> None:
        self.word = word
        self.loop = loop
        self.memo: dict[tuple[ast.Formula, int], bool] = {}

    def position(self, j: int) -> int:
        if j < len(self.word):
            return j
        period = len(self.word) - self.loop
        return self.loop + (j - self.loop) % period

    def horizon(self, start: int) -> int:
        """An index after which no new position can be visited from ``start``."""
        return start + len(self.word) + 1


def _check_word(word: Iterable[Iterable[str]], loop: int) -> list[frozenset[str]]:
    letters = [frozenset(letter) for letter in word]
    if not 0 <= loop < len(letters):
        raise FormulaError(
            f"a lasso word needs 0 <= loop < len(word); got loop={loop}, len(word)={len(letters)}",
            hint="the periodic part word[loop:] must be non-empty.",
        )
    return letters


def holds(formula: ast.Formula | str, word: Iterable[Iterable[str]], loop: int) -> bool:
    """Whether ``word[:loop] · word[loop:]^ω`` satisfies ``formula`` at index 0.

    Any formula of the grammar is accepted (co-safe or not); letters are sets of the
    propositions that hold.
    """
    f = parse(formula) if isinstance(formula, str) else formula
    lasso = _Lasso(_check_word(word, loop), loop)
    return _sat(f, 0, lasso)


def _sat(f: ast.Formula, j: int, lasso: _Lasso) -> bool:
    key = (f, lasso.position(j))
    if key not in lasso.memo:
        lasso.memo[key] = _eval(f, key[1], lasso)
    return lasso.memo[key]


def _eval(f: ast.Formula, i: int, lasso: _Lasso) -> bool:
    if isinstance(f, ast.Const):
        return f.value
    if isinstance(f, ast.Atom):
        return f.name in lasso.word[i]
    if isinstance(f, ast.Not):
        return not _sat(f.child, i, lasso)
    if isinstance(f, ast.Next):
        return _sat(f.child, i + 1, lasso)
    if isinstance(f, ast.And):
        return all(_sat(c, i, lasso) for c in f.children)
    if isinstance(f, ast.Or):
        return any(_sat(c, i, lasso) for c in f.children)
    if isinstance(f, ast.Until):
        return _until(i, f, lasso, lambda k: _sat(f.left, k, lasso),
                      lambda k: _sat(f.right, k, lasso))
    assert isinstance(f, ast.Release)
    # left R right  ==  !(!left U !right)
    return not _until(i, f, lasso, lambda k: not _sat(f.left, k, lasso),
                      lambda k: not _sat(f.right, k, lasso))


def _until(i: int, f: ast.Until | ast.Release, lasso: _Lasso,
           left: Callable[[int], bool], right: Callable[[int], bool]) -> bool:
    """∃ j ∈ [i+lo, i+hi]: right(j) and left(k) for all i <= k < j."""
    last = i + f.hi if f.hi is not None else lasso.horizon(i + f.lo)
    for j in range(i, last + 1):
        if j >= i + f.lo and right(j):
            return True
        if not left(j):
            return False
    return False
