"""Compiling co-safe formulas into minimal good-prefix DFAs.

The pipeline has four small stages, each a function over plain data:

1. :func:`_explore` -- breadth-first formula progression over the given letters
   (never over ``2^|AP|`` when an alphabet is given); states are DNFs of formulas.
2. :func:`_good_states` -- the least fixed point of "true, or every successor is
   good": exactly the states from which *every* infinite continuation over the
   alphabet satisfies the formula (finite branching and König's lemma).
3. :func:`_absorb` -- all good states become one absorbing accepting state.
4. :func:`minimize` -- Hopcroft's partition refinement, then a canonical
   breadth-first renumbering (initial state 0, letters in alphabet order).

The result accepts a finite word iff every infinite extension of it over the alphabet
satisfies the formula (docs/spec.md, "Formulas").  It is complete, minimal, reachable, and
its accepting states are absorbing.

>>> dfa = compile_dfa("F[0,2] goal & G[0,2] !obs")
>>> dfa.n_states
7
>>> dfa.accepts([{"goal"}, set(), set()])
True
>>> dfa.accepts([{"goal"}, set(), {"obs"}])
False
"""

from __future__ import annotations

import functools
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from itertools import combinations
from typing import Any

import networkx as nx

from nsverify.errors import AlphabetError, FormulaError
from nsverify.logic import ast
from nsverify.logic.parser import check_cosafe, parse_cosafe
from nsverify.logic.progression import TRUE_DNF, Memo, State, dnf, progress, show

__all__ = ["DFA", "DFA_FORMAT", "MAX_FULL_PROPOSITIONS", "compile_dfa", "full_alphabet",
           "minimize"]

DFA_FORMAT = "nsverify-dfa/1"
MAX_FULL_PROPOSITIONS = 12
DEFAULT_MAX_STATES = 500_000

Letter = frozenset[str]


@dataclass(frozen=True)
class DFA:
    """A complete deterministic automaton over an explicit list of letters.

    ``delta[s][i]`` is the successor of state ``s`` on ``letters[i]``.  ``graph`` is the
    same automaton as a networkx ``DiGraph`` whose edges carry the set of letter
    indices (``letters``) that lead from one state to the other.
    """

    formula: str
    propositions: tuple[str, ...]
    letters: tuple[Letter, ...]
    initial: int
    accepting: frozenset[int]
    delta: tuple[tuple[int, ...], ...]
    states: tuple[State, ...] = field(default=(), compare=False, repr=False)
    _index: dict[Letter, int] = field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_index", {letter: i for i, letter in enumerate(self.letters)})

    @functools.cached_property
    def graph(self) -> nx.DiGraph:
        """The automaton as a networkx ``DiGraph`` (built on first use)."""
        return _to_graph(self)

    @functools.cached_property
    def state_labels(self) -> tuple[str, ...]:
        """For each state, the formula it stands for: ``true`` for the accepting state,
        ``false`` for the rejecting sink (an empty disjunction)."""
        return tuple("true" if s in self.accepting else "false" if not state else show(state)
                     for s, state in enumerate(self.states))

    @property
    def n_states(self) -> int:
        return len(self.delta)

    @property
    def is_full_alphabet(self) -> bool:
        """Whether ``letters`` is the whole powerset of ``propositions`` in mask order."""
        return self.letters == full_alphabet(self.propositions)

    def letter_index(self, letter: Iterable[str]) -> int:
        """The index of ``letter``, restricted to the DFA's propositions."""
        key = frozenset(letter) & frozenset(self.propositions)
        if key not in self._index:
            raise AlphabetError(
                f"the letter {_show_letter(key)} is not in this DFA's alphabet",
                hint="compile the DFA over an alphabet that contains every letter you feed it.",
            )
        return self._index[key]

    def step(self, state: int, letter: Iterable[str]) -> int:
        return self.delta[state][self.letter_index(letter)]

    def run(self, word: Iterable[Iterable[str]]) -> int:
        """The state reached from the initial state after reading ``word``."""
        state = self.initial
        for letter in word:
            state = self.step(state, letter)
        return state

    def accepts(self, word: Iterable[Iterable[str]]) -> bool:
        """Whether the finite ``word`` is a good prefix."""
        return self.run(word) in self.accepting

    def accepts_lasso(self, word: Sequence[Iterable[str]], loop: int) -> bool:
        """Whether some prefix of ``word[:loop] · word[loop:]^ω`` is accepted."""
        state, seen, j = self.initial, set(), 0
        while (state, j) not in seen:
            if state in self.accepting:
                return True
            seen.add((state, j))
            state = self.step(state, word[j])
            j = j + 1 if j + 1 < len(word) else loop
        return state in self.accepting

    def to_dict(self) -> dict[str, Any]:
        """The DFA JSON of docs/formats.md.

        Over the full powerset ``delta`` is indexed by letter mask (bit i means
        ``propositions[i]`` holds) and there is no ``letters`` key; over any other
        alphabet a ``letters`` key lists the letters ``delta`` is indexed by.
        """
        out: dict[str, Any] = {
            "format": DFA_FORMAT,
            "formula": self.formula,
            "propositions": list(self.propositions),
            "initial": self.initial,
            "accepting": sorted(self.accepting),
            "delta": [list(row) for row in self.delta],
        }
        if not self.is_full_alphabet:
            out["letters"] = [sorted(letter) for letter in self.letters]
        return out

    def to_dot(self) -> str:
        """Graphviz DOT text: accepting states doubly circled, edges labelled by letters."""
        lines = ["digraph dfa {", "  rankdir=LR;", '  init [shape=point, label=""];']
        for s in range(self.n_states):
            shape = "doublecircle" if s in self.accepting else "circle"
            tip = self.state_labels[s] if self.states else ""
            lines.append(f'  {s} [shape={shape}, label="{s}", tooltip="{_dot_escape(tip)}"];')
        lines.append(f"  init -> {self.initial};")
        for src, dst, data in sorted(self.graph.edges(data=True)):
            label = _edge_label([self.letters[i] for i in sorted(data["letters"])])
            lines.append(f'  {src} -> {dst} [label="{_dot_escape(label)}"];')
        lines.append("}")
        return "\n".join(lines) + "\n"


def _show_letter(letter: Iterable[str]) -> str:
    return "{" + ",".join(sorted(letter)) + "}"


def _dot_escape(text: str) -> str:
    return text.replace("\\", "\\\\").replace('"', '\\"')


def _edge_label(letters: list[Letter], limit: int = 6) -> str:
    shown = [_show_letter(letter) for letter in letters[:limit]]
    if len(letters) > limit:
        shown.append(f"... ({len(letters)} letters)")
    return "\\n".join(shown)


def _to_graph(dfa: DFA) -> nx.DiGraph:
    graph = nx.DiGraph()
    for s in range(dfa.n_states):
        graph.add_node(s, accepting=s in dfa.accepting, initial=s == dfa.initial)
    for s, row in enumerate(dfa.delta):
        for i, t in enumerate(row):
            if graph.has_edge(s, t):
                graph.edges[s, t]["letters"].add(i)
            else:
                graph.add_edge(s, t, letters={i})
    for _, _, data in graph.edges(data=True):
        data["letters"] = frozenset(data["letters"])
    return graph


def full_alphabet(props: Sequence[str]) -> tuple[Letter, ...]:
    """All ``2^k`` letters over ``props``, letter ``mask`` at index ``mask``.

    >>> [sorted(x) for x in full_alphabet(["a", "b"])]
    [[], ['a'], ['b'], ['a', 'b']]
    """
    return tuple(frozenset(p for bit, p in enumerate(props) if mask >> bit & 1)
                 for mask in range(1 << len(props)))


def _normalise_alphabet(
    alphabet: Iterable[Iterable[str]] | None, props: Sequence[str]
) -> tuple[tuple[str, ...], tuple[Letter, ...]]:
    if alphabet is None:
        if len(props) > MAX_FULL_PROPOSITIONS:
            raise AlphabetError(
                f"the formula has {len(props)} propositions; the full alphabet of "
                f"2^{len(props)} letters is too large (limit {MAX_FULL_PROPOSITIONS})",
                hint="pass the letters that can actually occur (e.g. from the grid labelling).",
            )
        return tuple(props), full_alphabet(props)
    letters = [_check_letter(letter, i) for i, letter in enumerate(alphabet)]
    if not letters:
        raise AlphabetError("the alphabet is empty", hint="give at least one letter.")
    duplicates = [_show_letter(x) for x, y in combinations(letters, 2) if x == y]
    if duplicates:
        raise AlphabetError(f"the alphabet lists the letter {duplicates[0]} more than once",
                            hint="give each letter once.")
    names = sorted(set(props).union(*letters))
    return tuple(names), tuple(letters)


def _check_letter(letter: Iterable[str], index: int) -> Letter:
    if isinstance(letter, str):
        raise AlphabetError(
            f"letter {index} of the alphabet is the string {letter!r}, not a set of names",
            hint="write letters as sets, e.g. [set(), {'goal'}, {'obs'}].",
        )
    result = frozenset(letter)
    for name in result:
        if not isinstance(name, str) or not name or not _is_identifier(name):
            raise AlphabetError(
                f"letter {index} contains {name!r}, which is not a proposition name",
                hint="proposition names match [a-z_][a-z0-9_]*.")
    return result


def _is_identifier(name: str) -> bool:
    head, tail = name[0], name[1:]
    ok_head = head == "_" or "a" <= head <= "z"
    return ok_head and all(c == "_" or "a" <= c <= "z" or "0" <= c <= "9" for c in tail)


def _explore(
    start: State, letters: Sequence[Letter], max_states: int
) -> tuple[list[State], list[list[int]]]:
    """Breadth-first progression; returns the states and the transition table."""
    memo = Memo()
    index: dict[State, int] = {start: 0}
    states, delta = [start], []
    queue = deque([start])
    while queue:
        state = queue.popleft()
        row = []
        for letter in letters:
            succ = progress(state, letter, memo)
            if succ not in index:
                if len(states) >= max_states:
                    raise FormulaError(
                        f"the automaton exceeds {max_states} states during construction",
                        hint="use smaller time bounds, or raise max_states if you need them.",
                    )
                index[succ] = len(states)
                states.append(succ)
                queue.append(succ)
            row.append(index[succ])
        delta.append(row)
    return states, delta


def _good_states(states: Sequence[State], delta: Sequence[Sequence[int]]) -> set[int]:
    """States all of whose infinite paths reach the syntactically true state."""
    predecessors: list[list[int]] = [[] for _ in states]
    pending = [len(set(row)) for row in delta]
    for s, row in enumerate(delta):
        for t in set(row):
            predecessors[t].append(s)
    good = {s for s, state in enumerate(states) if state == TRUE_DNF}
    queue = deque(good)
    while queue:
        t = queue.popleft()
        for s in predecessors[t]:
            if s in good:
                continue
            pending[s] -= 1
            if pending[s] == 0:
                good.add(s)
                queue.append(s)
    return good


def _absorb(delta: Sequence[Sequence[int]], good: set[int], initial: int) -> tuple[
        list[list[int]], set[int], list[int]]:
    """Merge the good states into one absorbing state; keep only reachable states."""
    k = len(delta[0])
    order, seen = [initial], {initial}
    queue = deque([initial])
    while queue:
        s = queue.popleft()
        if s in good:
            continue
        for t in delta[s]:
            if t not in seen:
                seen.add(t)
                order.append(t)
                queue.append(t)
    sink = next((s for s in order if s in good), None)
    renum = {s: i for i, s in enumerate(s for s in order if s not in good)}
    if sink is not None:
        renum[sink] = len(renum)
        for s in order:
            renum.setdefault(s, renum[sink])
    new_delta = [[renum[t] for t in delta[s]] for s in order if s not in good]
    accepting = set()
    if sink is not None:
        new_delta.append([renum[sink]] * k)
        accepting.add(renum[sink])
    origin = [s for s in order if s not in good] + ([sink] if sink is not None else [])
    return new_delta, accepting, origin


def minimize(delta: Sequence[Sequence[int]], accepting: set[int]) -> list[int]:
    """Hopcroft's algorithm: the block of each state in the coarsest stable partition.

    >>> minimize([[1, 2], [1, 2], [2, 2]], {2})
    [0, 0, 1]
    """
    n, k = len(delta), len(delta[0])
    inverse: list[list[list[int]]] = [[[] for _ in range(n)] for _ in range(k)]
    for s, row in enumerate(delta):
        for a, t in enumerate(row):
            inverse[a][t].append(s)
    blocks = [b for b in (set(accepting), set(range(n)) - set(accepting)) if b]
    block_of = [0] * n
    for i, block in enumerate(blocks):
        for s in block:
            block_of[s] = i
    work = {min(range(len(blocks)), key=lambda i: len(blocks[i]))} if len(blocks) == 2 else set()
    while work:
        splitter = set(blocks[work.pop()])
        for a in range(k):
            pre = {s for t in splitter for s in inverse[a][t]}
            _refine(pre, blocks, block_of, work)
    return _canonical_blocks(block_of)


def _refine(pre: set[int], blocks: list[set[int]], block_of: list[int], work: set[int]) -> None:
    touched: dict[int, set[int]] = {}
    for s in pre:
        touched.setdefault(block_of[s], set()).add(s)
    for b, inside in touched.items():
        if len(inside) == len(blocks[b]):
            continue
        outside = blocks[b] - inside
        blocks[b] = inside
        blocks.append(outside)
        new = len(blocks) - 1
        for s in outside:
            block_of[s] = new
        if b in work:
            work.add(new)
        else:
            work.add(b if len(inside) <= len(outside) else new)


def _canonical_blocks(block_of: list[int]) -> list[int]:
    renum: dict[int, int] = {}
    return [renum.setdefault(b, len(renum)) for b in block_of]


def _quotient(delta: Sequence[Sequence[int]], accepting: set[int], block_of: list[int],
              initial: int) -> tuple[list[list[int]], set[int], list[int]]:
    """The quotient automaton, renumbered breadth-first from the initial block."""
    rep: dict[int, int] = {}
    for s, b in enumerate(block_of):
        rep.setdefault(b, s)
    order, index = [block_of[initial]], {block_of[initial]: 0}
    queue = deque(order)
    while queue:
        b = queue.popleft()
        for t in delta[rep[b]]:
            if block_of[t] not in index:
                index[block_of[t]] = len(order)
                order.append(block_of[t])
                queue.append(block_of[t])
    new_delta = [[index[block_of[t]] for t in delta[rep[b]]] for b in order]
    new_accepting = {index[block_of[s]] for s in accepting}
    return new_delta, new_accepting, [rep[b] for b in order]


def _as_nnf(formula: ast.Formula | str) -> tuple[str, ast.Formula]:
    if isinstance(formula, str):
        return formula, parse_cosafe(formula)
    if isinstance(formula, ast.Formula):
        return str(formula), check_cosafe(formula)
    raise FormulaError(f"a formula must be a string or a Formula, not {type(formula).__name__}")


def compile_dfa(
    formula: ast.Formula | str,
    alphabet: Iterable[Iterable[str]] | None = None,
    *,
    max_states: int = DEFAULT_MAX_STATES,
) -> DFA:
    """Compile a co-safe formula into its minimal good-prefix DFA.

    Parameters
    ----------
    formula : str or Formula
        A co-safe BLTL/scLTL formula (an unbounded ``G``/``R`` after NNF is rejected).
    alphabet : list of sets of proposition names, optional
        The letters the automaton reads, in the order ``delta`` is indexed by.  ``None``
        means all ``2^k`` letters over the formula's ``k <= 12`` propositions, in mask
        order.  Names a letter holds that the formula does not mention are ignored.
    max_states : int
        A guard against runaway constructions (huge time bounds).

    Examples
    --------
    >>> dfa = compile_dfa("!obs U goal", [set(), {"obs"}, {"goal"}])
    >>> dfa.n_states, sorted(dfa.accepting)
    (3, [2])
    >>> dfa.delta
    ((0, 1, 2), (1, 1, 1), (2, 2, 2))
    """
    text, normal = _as_nnf(formula)
    props, letters = _normalise_alphabet(alphabet, sorted(ast.propositions(normal)))
    states, delta = _explore(dnf(normal), letters, max_states)
    good = _good_states(states, delta)
    absorbed, accepting, origin = _absorb(delta, good, 0)
    block_of = minimize(absorbed, accepting)
    final, final_accepting, reps = _quotient(absorbed, accepting, block_of, 0)
    return DFA(
        formula=text,
        propositions=props,
        letters=letters,
        initial=0,
        accepting=frozenset(final_accepting),
        delta=tuple(tuple(row) for row in final),
        states=tuple(states[origin[r]] for r in reps),
    )
