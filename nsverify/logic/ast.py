"""Hash-consed, immutable formulas of BLTL / scLTL.

The core connectives are constants, atoms, ``Not``, ``And``, ``Or``, ``Next``,
``Until`` and ``Release``; ``F``, ``G``, ``->`` and ``<->`` are sugar
(``F[a,b] f = true U[a,b] f``, ``G[a,b] f = false R[a,b] f``).  A bound ``hi`` of
``None`` means unbounded.

Formulas are *hash-consed*: building the same formula twice returns the same object,
so equality is identity and progression can memoise on formulas cheaply.  The intern
table holds weak references only; it is a cache and never changes what a formula means.

The smart constructors (:func:`conj`, :func:`disj`, :func:`until`, ...) simplify as
they build: they flatten, sort and deduplicate ``And``/``Or``, absorb the constants,
and drop ``x & !x``.

>>> a, b = atom("a"), atom("b")
>>> conj(a, b) is conj(b, a, a)
True
>>> str(nnf(neg(eventually(a, 0, 3))))
'G[0,3] !a'
"""

from __future__ import annotations

import weakref
from collections.abc import Iterable
from typing import Any, ClassVar

__all__ = [
    "FALSE",
    "TRUE",
    "And",
    "Atom",
    "Const",
    "Formula",
    "Next",
    "Not",
    "Or",
    "Release",
    "Until",
    "always",
    "atom",
    "children",
    "conj",
    "depth",
    "disj",
    "eventually",
    "neg",
    "nnf",
    "nxt",
    "propositions",
    "release",
    "until",
]

_INTERN: weakref.WeakValueDictionary[tuple[Any, ...], Formula] = weakref.WeakValueDictionary()


class Formula:
    """Base class of all formulas: immutable and interned (equality is identity)."""

    __slots__ = ("__weakref__", "_args", "_props", "_text")
    _order: ClassVar[int] = 0

    def __new__(cls, *args: Any) -> Formula:
        key = (cls, *args)
        found = _INTERN.get(key)
        if found is not None:
            return found
        obj = object.__new__(cls)
        object.__setattr__(obj, "_args", args)
        _INTERN[key] = obj
        return obj

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable")

    # Equality and hashing are object identity (inherited from ``object``): interning
    # makes structurally equal formulas the same object.

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), self._args)

    def __repr__(self) -> str:
        return f"parse({str(self)!r})"

    def __str__(self) -> str:
        try:
            return self._text  # type: ignore[no-any-return]
        except AttributeError:
            text = _show(self, 0)
            object.__setattr__(self, "_text", text)
            return text

    def sort_key(self) -> str:
        """A deterministic key (the printed form) used to order children."""
        return str(self)


class Const(Formula):
    """``true`` or ``false``."""

    __slots__ = ()

    @property
    def value(self) -> bool:
        return bool(self._args[0])


class Atom(Formula):
    """An atomic proposition."""

    __slots__ = ()

    @property
    def name(self) -> str:
        return str(self._args[0])


class Not(Formula):
    __slots__ = ()

    @property
    def child(self) -> Formula:
        return self._args[0]  # type: ignore[no-any-return]


class Next(Formula):
    __slots__ = ()

    @property
    def child(self) -> Formula:
        return self._args[0]  # type: ignore[no-any-return]


class And(Formula):
    __slots__ = ()

    @property
    def children(self) -> tuple[Formula, ...]:
        return self._args[0]  # type: ignore[no-any-return]


class Or(Formula):
    __slots__ = ()

    @property
    def children(self) -> tuple[Formula, ...]:
        return self._args[0]  # type: ignore[no-any-return]


class _Temporal(Formula):
    __slots__ = ()

    @property
    def left(self) -> Formula:
        return self._args[0]  # type: ignore[no-any-return]

    @property
    def right(self) -> Formula:
        return self._args[1]  # type: ignore[no-any-return]

    @property
    def lo(self) -> int:
        return int(self._args[2])

    @property
    def hi(self) -> int | None:
        return self._args[3]  # type: ignore[no-any-return]


class Until(_Temporal):
    """``left U[lo,hi] right``: right at some j in [i+lo, i+hi], left on [i, j)."""

    __slots__ = ()


class Release(_Temporal):
    """``left R[lo,hi] right``, the dual: ``!(!left U[lo,hi] !right)``."""

    __slots__ = ()


TRUE: Formula = Const(True)
FALSE: Formula = Const(False)


def atom(name: str) -> Formula:
    """The atomic proposition ``name``."""
    return Atom(name)


def neg(f: Formula) -> Formula:
    """``!f`` with double negations and constants removed."""
    if isinstance(f, Const):
        return FALSE if f.value else TRUE
    if isinstance(f, Not):
        return f.child
    return Not(f)


def _is_complement(f: Formula, members: set[Formula]) -> bool:
    return isinstance(f, Not) and f.child in members


def _nary(cls: type[Formula], unit: Formula, zero: Formula, parts: Iterable[Formula]) -> Formula:
    flat: set[Formula] = set()
    for part in parts:
        if part is zero:
            return zero
        if part is unit:
            continue
        if isinstance(part, cls):
            flat.update(part._args[0])
        else:
            flat.add(part)
    if any(_is_complement(f, flat) for f in flat):
        return zero
    if not flat:
        return unit
    if len(flat) == 1:
        return next(iter(flat))
    return cls(tuple(sorted(flat, key=Formula.sort_key)))


def conj(*parts: Formula) -> Formula:
    """The conjunction of ``parts`` (flattened, sorted, deduplicated, simplified)."""
    return _nary(And, TRUE, FALSE, parts)


def disj(*parts: Formula) -> Formula:
    """The disjunction of ``parts`` (flattened, sorted, deduplicated, simplified)."""
    return _nary(Or, FALSE, TRUE, parts)


def nxt(f: Formula) -> Formula:
    """``X f`` (strong next; over infinite words strong and weak next coincide)."""
    if isinstance(f, Const):
        return f
    return Next(f)


def until(left: Formula, right: Formula, lo: int = 0, hi: int | None = None) -> Formula:
    """``left U[lo,hi] right`` with the simplifications that follow from the semantics."""
    if hi is not None and hi < lo:
        return FALSE
    if right is FALSE:
        return FALSE
    if lo == 0 and (right is TRUE or left is FALSE):
        return right
    if left is FALSE:
        return FALSE
    return Until(left, right, lo, hi)


def release(left: Formula, right: Formula, lo: int = 0, hi: int | None = None) -> Formula:
    """``left R[lo,hi] right`` (dual of :func:`until`)."""
    if hi is not None and hi < lo:
        return TRUE
    if right is TRUE:
        return TRUE
    if lo == 0 and (right is FALSE or left is TRUE):
        return right
    if left is TRUE:
        return TRUE
    return Release(left, right, lo, hi)


def eventually(f: Formula, lo: int = 0, hi: int | None = None) -> Formula:
    """``F[lo,hi] f = true U[lo,hi] f``."""
    return until(TRUE, f, lo, hi)


def always(f: Formula, lo: int = 0, hi: int | None = None) -> Formula:
    """``G[lo,hi] f = false R[lo,hi] f``."""
    return release(FALSE, f, lo, hi)


def nnf(f: Formula) -> Formula:
    """Negation normal form: negations only in front of atoms.

    >>> str(nnf(neg(until(atom("a"), atom("b"), 1, 2))))
    '!a R[1,2] !b'
    """
    return _nnf(f, False, {})


def _nnf(f: Formula, negated: bool, memo: dict[tuple[Formula, bool], Formula]) -> Formula:
    key = (f, negated)
    if key not in memo:
        memo[key] = _nnf_step(f, negated, memo)
    return memo[key]


def _nnf_step(f: Formula, negated: bool, memo: dict[tuple[Formula, bool], Formula]) -> Formula:
    if isinstance(f, Const | Atom):
        return neg(f) if negated else f
    if isinstance(f, Not):
        return _nnf(f.child, not negated, memo)
    if isinstance(f, Next):
        return nxt(_nnf(f.child, negated, memo))
    if isinstance(f, And | Or):
        parts = [_nnf(c, negated, memo) for c in f._args[0]]
        return disj(*parts) if isinstance(f, And) == negated else conj(*parts)
    assert isinstance(f, _Temporal)
    left, right = _nnf(f.left, negated, memo), _nnf(f.right, negated, memo)
    is_until = isinstance(f, Until) != negated
    return (until if is_until else release)(left, right, f.lo, f.hi)


def propositions(f: Formula) -> frozenset[str]:
    """The names of the atoms occurring in ``f`` (cached on the formula)."""
    try:
        return f._props  # type: ignore[no-any-return]
    except AttributeError:
        props = _collect_propositions(f)
        object.__setattr__(f, "_props", props)
        return props


def _collect_propositions(f: Formula) -> frozenset[str]:
    if isinstance(f, Atom):
        return frozenset((f.name,))
    parts = children(f)
    if not parts:
        return frozenset()
    if len(parts) == 1:
        return propositions(parts[0])
    return frozenset().union(*(propositions(c) for c in parts))


def depth(f: Formula) -> float:
    """The number of steps after which the truth of ``f`` is decided (``inf`` if unbounded).

    >>> depth(conj(eventually(atom("a"), 0, 4), nxt(atom("b"))))
    4
    """
    if isinstance(f, Const | Atom):
        return 0
    if isinstance(f, Not):
        return depth(f.child)
    if isinstance(f, Next):
        return 1 + depth(f.child)
    if isinstance(f, And | Or):
        return max(depth(c) for c in f.children)
    assert isinstance(f, _Temporal)
    if f.hi is None:
        return float("inf")
    return f.hi + max(depth(f.left), depth(f.right))


def children(f: Formula) -> tuple[Formula, ...]:
    """The immediate subformulas of ``f``."""
    if isinstance(f, And | Or):
        return f.children
    if isinstance(f, Not | Next):
        return (f.child,)
    if isinstance(f, _Temporal):
        return (f.left, f.right)
    return ()


# Printing: binding strength of each construct, mirroring the grammar's ladder.
_LEVEL_OR, _LEVEL_AND, _LEVEL_BIN, _LEVEL_UNARY = 1, 2, 3, 4


def _bound(f: _Temporal) -> str:
    if f.lo == 0 and f.hi is None:
        return ""
    if f.hi is None:
        return f"[{f.lo},inf]"
    return f"[{f.lo},{f.hi}]"


def _show(f: Formula, context: int) -> str:
    text, level = _show_level(f)
    return f"({text})" if level < context else text


def _show_level(f: Formula) -> tuple[str, int]:
    if isinstance(f, Const):
        return ("true" if f.value else "false"), 9
    if isinstance(f, Atom):
        return f.name, 9
    if isinstance(f, Not):
        return "!" + _show(f.child, _LEVEL_UNARY), _LEVEL_UNARY
    if isinstance(f, Next):
        return "X " + _show(f.child, _LEVEL_UNARY), _LEVEL_UNARY
    if isinstance(f, And | Or):
        level = _LEVEL_AND if isinstance(f, And) else _LEVEL_OR
        sep = " & " if isinstance(f, And) else " | "
        return sep.join(_show(c, level + 1) for c in f.children), level
    assert isinstance(f, _Temporal)
    if isinstance(f, Until) and f.left is TRUE:
        return f"F{_bound(f)} " + _show(f.right, _LEVEL_UNARY), _LEVEL_UNARY
    if isinstance(f, Release) and f.left is FALSE:
        return f"G{_bound(f)} " + _show(f.right, _LEVEL_UNARY), _LEVEL_UNARY
    op = "U" if isinstance(f, Until) else "R"
    left, right = _show(f.left, _LEVEL_BIN + 1), _show(f.right, _LEVEL_BIN)
    return f"{left} {op}{_bound(f)} {right}", _LEVEL_BIN
