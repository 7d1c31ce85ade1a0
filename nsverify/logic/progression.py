"""Formula progression over disjunctive normal forms.

Progression (a Brzozowski derivative for LTL) maps a formula ``f`` and a letter ``σ``
to a formula ``f/σ`` with ``σ·w ⊨ f  iff  w ⊨ f/σ``.  A *state* is a DNF: a frozenset
of clauses, each a frozenset of NNF formulas that are not ``And``/``Or`` (the
*leaves*).  ``frozenset()`` is false and ``frozenset({frozenset()})`` is true.  Clauses
that contain a complementary pair of literals are dropped and clauses subsumed by a
smaller clause are removed, so the set of reachable states is finite for co-safe input
(the leaves are the temporal subformulas with their bounds shifted, finitely many).

Progression is exact, so the DFA built from it is correct whatever simplification is
missed; missed simplifications only cost states, which minimisation removes.

>>> from nsverify.logic.parser import parse_cosafe
>>> state = dnf(parse_cosafe("F[0,1] a"))
>>> show(progress(state, frozenset(), Memo()))
'F[0,0] a'
>>> progress(state, frozenset({"a"}), Memo()) == TRUE_DNF
True
"""

from __future__ import annotations

from nsverify.logic import ast

__all__ = ["FALSE_DNF", "TRUE_DNF", "Memo", "State", "dnf", "progress", "show"]

Clause = frozenset[ast.Formula]
State = frozenset[Clause]

TRUE_DNF: State = frozenset({frozenset()})
FALSE_DNF: State = frozenset()


class Memo:
    """Per-compilation caches: DNF of formulas and progression of leaves by letter."""

    def __init__(self) -> None:
        self.dnf: dict[ast.Formula, State] = {}
        self.leaf: dict[tuple[ast.Formula, frozenset[str]], State] = {}

    @staticmethod
    def relevant(leaf: ast.Formula, letter: frozenset[str]) -> frozenset[str]:
        """The part of ``letter`` that the leaf's propositions can see."""
        return letter & ast.propositions(leaf)


def _compatible(x: Clause, y: Clause) -> bool:
    """Whether ``x | y`` has no complementary pair of literals (x, y each consistent)."""
    return not (any(type(f) is ast.Not and f.child in x for f in y)
                or any(type(f) is ast.Not and f.child in y for f in x))


def _antichain(clauses: set[Clause]) -> State:
    """Remove the clauses that strictly contain another clause.

    Distinct clauses of equal size never contain each other, so each clause is only
    compared with the kept clauses that are strictly smaller.
    """
    sizes = {len(c) for c in clauses}
    if len(sizes) <= 1:
        return frozenset(clauses)
    kept: list[Clause] = []
    for size in sorted(sizes):
        smaller = list(kept)
        kept.extend(c for c in clauses
                    if len(c) == size and not any(s <= c for s in smaller))
    return frozenset(kept)


def and_dnf(a: State, b: State) -> State:
    """Conjunction of two DNFs."""
    if not a or not b:
        return FALSE_DNF
    if a == TRUE_DNF:
        return b
    if b == TRUE_DNF:
        return a
    if len(a) == 1 and len(b) == 1:
        (x,), (y,) = a, b
        return frozenset((x | y,)) if _compatible(x, y) else FALSE_DNF
    return _antichain({x | y for x in a for y in b if _compatible(x, y)})


def or_dnf(a: State, b: State) -> State:
    """Disjunction of two DNFs."""
    if not a or b == TRUE_DNF:
        return b
    if not b or a == TRUE_DNF:
        return a
    if a <= b:
        return b
    if b <= a:
        return a
    return _antichain(set(a) | set(b))


def dnf(f: ast.Formula, memo: Memo | None = None) -> State:
    """The DNF of an NNF formula over its leaves."""
    memo = memo if memo is not None else Memo()
    found = memo.dnf.get(f)
    if found is None:
        found = _dnf(f, memo)
        memo.dnf[f] = found
    return found


def _dnf(f: ast.Formula, memo: Memo) -> State:
    if isinstance(f, ast.Const):
        return TRUE_DNF if f.value else FALSE_DNF
    if isinstance(f, ast.And):
        result = TRUE_DNF
        for child in f.children:
            result = and_dnf(result, dnf(child, memo))
        return result
    if isinstance(f, ast.Or):
        result = FALSE_DNF
        for child in f.children:
            result = or_dnf(result, dnf(child, memo))
        return result
    return frozenset({frozenset({f})})


def _shift(f: ast.Until | ast.Release, lo: int) -> ast.Formula:
    """The same operator one step later: bounds [lo, hi-1]."""
    hi = None if f.hi is None else f.hi - 1
    build = ast.until if isinstance(f, ast.Until) else ast.release
    return build(f.left, f.right, lo, hi)


def _progress_leaf(f: ast.Formula, letter: frozenset[str], memo: Memo) -> State:
    if isinstance(f, ast.Atom):
        return TRUE_DNF if f.name in letter else FALSE_DNF
    if isinstance(f, ast.Not):
        assert isinstance(f.child, ast.Atom), "progression needs negation normal form"
        return FALSE_DNF if f.child.name in letter else TRUE_DNF
    if isinstance(f, ast.Next):
        return dnf(f.child, memo)
    if isinstance(f, ast.And | ast.Or | ast.Const):
        return progress(dnf(f, memo), letter, memo)
    assert isinstance(f, ast.Until | ast.Release)
    left = progress(dnf(f.left, memo), letter, memo)
    if f.lo > 0:
        later = dnf(_shift(f, f.lo - 1), memo)
        return and_dnf(left, later) if isinstance(f, ast.Until) else or_dnf(left, later)
    right = progress(dnf(f.right, memo), letter, memo)
    later = dnf(_shift(f, 0), memo)
    if isinstance(f, ast.Until):
        return or_dnf(right, and_dnf(left, later))
    return and_dnf(right, or_dnf(left, later))


def progress(state: State, letter: frozenset[str], memo: Memo) -> State:
    """The progression of a DNF state through one letter."""
    result = FALSE_DNF
    for clause in state:
        part = TRUE_DNF
        for leaf in clause:
            key = (leaf, memo.relevant(leaf, letter))
            step = memo.leaf.get(key)
            if step is None:
                step = _progress_leaf(leaf, letter, memo)
                memo.leaf[key] = step
            part = and_dnf(part, step)
            if not part:
                break
        result = or_dnf(result, part)
        if result == TRUE_DNF:
            break
    return result


def show(state: State) -> str:
    """A readable formula for a state (used for DOT labels)."""
    return str(ast.disj(*(ast.conj(*clause) for clause in state)))
