"""Hypothesis strategies shared by the test suite."""

from __future__ import annotations

from hypothesis import strategies as st

from nsverify.logic import ast

PROPS3 = ("a", "b", "c")
PROPS4 = ("a", "b", "c", "d")


def _bounds(unbounded_ok: bool) -> st.SearchStrategy[tuple[int, int | None]]:
    bounded = st.tuples(st.integers(0, 2), st.integers(0, 2)).map(
        lambda t: (min(t), max(t)))
    if not unbounded_ok:
        return bounded
    return st.one_of(bounded, st.just((0, None)))


def _temporal(kind: str, left: ast.Formula, right: ast.Formula,
              bound: tuple[int, int | None]) -> ast.Formula:
    lo, hi = bound
    return {
        "U": lambda: ast.until(left, right, lo, hi),
        "R": lambda: ast.release(left, right, lo, hi),
        "F": lambda: ast.eventually(right, lo, hi),
        "G": lambda: ast.always(right, lo, hi),
    }[kind]()


@st.composite
def cosafe_formulas(draw: st.DrawFn, props: tuple[str, ...] = PROPS3, depth: int = 5,
                    positive: bool = True) -> ast.Formula:
    """Random co-safe formulas with negations anywhere.

    ``positive`` is the polarity of the position being generated: unbounded ``F``/``U``
    are drawn only where they end up positive after NNF, unbounded ``G``/``R`` only
    where they end up negative, so the NNF never has an unbounded G or R.
    """
    leaf = st.one_of(st.sampled_from(props).map(ast.atom), st.sampled_from([ast.TRUE, ast.FALSE]))
    if depth <= 0:
        return draw(leaf)
    choice = draw(st.sampled_from(["leaf", "not", "and", "or", "X", "U", "R", "F", "G"]))
    sub = lambda pos=positive: cosafe_formulas(props, depth - 1, pos)  # noqa: E731
    if choice == "leaf":
        return draw(leaf)
    if choice == "not":
        return ast.neg(draw(sub(not positive)))
    if choice in ("and", "or"):
        build = ast.conj if choice == "and" else ast.disj
        return build(draw(sub()), draw(sub()))
    if choice == "X":
        return ast.nxt(draw(sub()))
    weak = choice in ("R", "G")
    bound = draw(_bounds(unbounded_ok=weak != positive))
    return _temporal(choice, draw(sub()), draw(sub()), bound)


@st.composite
def non_cosafe_formulas(draw: st.DrawFn, props: tuple[str, ...] = PROPS3) -> ast.Formula:
    """A co-safe formula combined with an unbounded G or R (or a negated F/U) that stays."""
    core = draw(cosafe_formulas(props, depth=2))
    other = draw(cosafe_formulas(props, depth=1))
    bad = draw(st.sampled_from(["G", "R", "notF", "notU"]))
    p = ast.atom(draw(st.sampled_from(props)))
    offender = {
        "G": ast.Release(ast.FALSE, p, 0, None),
        "R": ast.Release(p, ast.Until(ast.TRUE, ast.atom(props[0]), 0, 2), 0, None),
        "notF": ast.Not(ast.Until(ast.TRUE, p, 0, None)),
        "notU": ast.Not(ast.Until(p, ast.atom(props[-1]), 0, None)),
    }[bad]
    return ast.Or((core, offender)) if draw(st.booleans()) else ast.And((offender, other))


@st.composite
def lasso_words(draw: st.DrawFn, letters: list[frozenset[str]],
                max_len: int = 8) -> tuple[list[frozenset[str]], int]:
    """A lasso word over ``letters``: (word, loop) with a non-empty periodic part."""
    word = draw(st.lists(st.sampled_from(letters), min_size=1, max_size=max_len))
    loop = draw(st.integers(0, len(word) - 1))
    return word, loop


def powerset(props: tuple[str, ...]) -> list[frozenset[str]]:
    return [frozenset(p for i, p in enumerate(props) if m >> i & 1) for m in range(1 << len(props))]


@st.composite
def state_grids(draw: st.DrawFn, max_dim: int = 3):
    """Random uniform grids (some axes periodic)."""
    from nsverify.geometry import StateGrid

    n = draw(st.integers(1, max_dim))
    lower = [draw(st.floats(-10, 10, allow_nan=False)) for _ in range(n)]
    span = [draw(st.floats(0.1, 10, allow_nan=False)) for _ in range(n)]
    cells = tuple(draw(st.integers(1, 7)) for _ in range(n))
    periodic = tuple(draw(st.booleans()) for _ in range(n))
    return StateGrid(tuple(lower), tuple(a + s for a, s in zip(lower, span, strict=True)),
                     cells, periodic)


@st.composite
def lattice_boxes(draw: st.DrawFn, n: int, steps: int = 8):
    """Boxes with corners on the lattice {0, 1/4, ..., steps/4}^n."""
    from nsverify.geometry import Box

    lo, hi = [], []
    for _ in range(n):
        a = draw(st.integers(0, steps - 1))
        b = draw(st.integers(a + 1, steps))
        lo.append(a / 4)
        hi.append(b / 4)
    return Box(tuple(lo), tuple(hi))


_SPACE = st.sampled_from(["", " ", "  ", "\t", "\n", " \r\n "])


@st.composite
def formula_texts(draw: st.DrawFn, depth: int = 4, atoms: list[str] | None = None) -> str:
    """Source text from the whole formula grammar, with random white space everywhere
    (inside bounds too) and every atom used once, so no simplification can drop one."""
    atoms = atoms if atoms is not None else [f"p{i}" for i in range(40)]
    ws = lambda: draw(_SPACE)  # noqa: E731
    if depth <= 0 or draw(st.integers(0, 5)) == 0:
        return atoms.pop(0) if atoms else "true"

    def bound() -> str:
        if not draw(st.booleans()):
            return ""
        a = draw(st.integers(0, 3))
        return f"[{ws()}{a}{ws()},{ws()}{a + draw(st.integers(0, 3))}{ws()}]"

    sub = lambda: draw(formula_texts(depth - 1, atoms))  # noqa: E731
    kind = draw(st.sampled_from(["!", "X", "F", "G", "&", "|", "->", "<->", "U", "R", "()"]))
    if kind == "!":
        return f"!{ws()}{sub()}"
    if kind in ("X", "F", "G"):  # an operator letter may not touch a name: "Xa" is an error
        return f"{kind}{ws()}{bound() if kind != 'X' else ''}{ws()}({sub()})"
    if kind == "()":
        return f"({ws()}{sub()}{ws()})"
    op = f"{kind}{bound()}" if kind in ("U", "R") else kind
    return f"(({sub()}){ws()}{op}{ws()}({sub()}))"
