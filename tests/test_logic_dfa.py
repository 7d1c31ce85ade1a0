"""The DFA compiler against the reference semantics, and its structural promises."""

from __future__ import annotations

from collections import deque

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsverify.errors import AlphabetError, FormulaError
from nsverify.logic import DFA, ast, compile_dfa, holds
from tests.strategies import (
    PROPS3,
    PROPS4,
    cosafe_formulas,
    lasso_words,
    non_cosafe_formulas,
    powerset,
)


def moore_classes(dfa: DFA) -> int:
    """Number of Myhill-Nerode classes by Moore refinement (independent of Hopcroft)."""
    label = [int(s in dfa.accepting) for s in range(dfa.n_states)]
    while True:
        signature = [(label[s], *(label[t] for t in dfa.delta[s])) for s in range(dfa.n_states)]
        names: dict[tuple[int, ...], int] = {}
        new = [names.setdefault(sig, len(names)) for sig in signature]
        if len(set(new)) == len(set(label)):
            return len(set(new))
        label = new


def assert_well_formed(dfa: DFA) -> None:
    k = len(dfa.letters)
    assert all(len(row) == k and all(0 <= t < dfa.n_states for t in row) for row in dfa.delta)
    for s in dfa.accepting:
        assert set(dfa.delta[s]) == {s}, "accepting states must be absorbing"
    seen, queue = {dfa.initial}, deque([dfa.initial])
    while queue:
        for t in dfa.delta[queue.popleft()]:
            if t not in seen:
                seen.add(t)
                queue.append(t)
    assert len(seen) == dfa.n_states, "every state must be reachable"
    assert moore_classes(dfa) == dfa.n_states, "the DFA must be minimal"


def rejecting_lasso(dfa: DFA, state: int) -> tuple[list[int], int] | None:
    """Letter indices of a lasso from ``state`` that never meets an accepting state."""
    parent: dict[int, tuple[int, int] | None] = {state: None}
    queue = deque([state])
    order = []
    while queue:
        s = queue.popleft()
        order.append(s)
        for i, t in enumerate(dfa.delta[s]):
            if t not in dfa.accepting and t not in parent:
                parent[t] = (s, i)
                queue.append(t)
    for s in order:
        for i, t in enumerate(dfa.delta[s]):
            if t in parent and t not in dfa.accepting:
                cycle = _path(parent, t, s) if _reaches(parent, t, s) else None
                if cycle is not None:
                    prefix = _path(parent, state, t)
                    return prefix + cycle + [i], len(prefix)
    return None


def _reaches(parent: dict[int, tuple[int, int] | None], ancestor: int, node: int) -> bool:
    while node != ancestor:
        step = parent[node]
        if step is None:
            return False
        node = step[0]
    return True


def _path(parent: dict[int, tuple[int, int] | None], start: int, end: int) -> list[int]:
    letters = []
    while end != start:
        step = parent[end]
        assert step is not None
        end, i = step
        letters.append(i)
    return letters[::-1]


@given(st.data(), cosafe_formulas(PROPS3))
@settings(max_examples=400, deadline=None)
def test_acceptance_equals_truth_full_alphabet(data: st.DataObject, f: ast.Formula) -> None:
    dfa = compile_dfa(f, powerset(PROPS3))
    assert_well_formed(dfa)
    for _ in range(5):
        word, loop = data.draw(lasso_words(powerset(PROPS3)))
        assert dfa.accepts_lasso(word, loop) == holds(f, word, loop), (str(f), word, loop)


@given(st.data(), cosafe_formulas(PROPS4, depth=4))
@settings(max_examples=200, deadline=None)
def test_acceptance_equals_truth_workspace_alphabet(data: st.DataObject, f: ast.Formula) -> None:
    letters = data.draw(st.lists(st.sampled_from(powerset(PROPS4)), min_size=1, max_size=6,
                                 unique=True))
    dfa = compile_dfa(f, letters)
    assert_well_formed(dfa)
    for _ in range(5):
        word, loop = data.draw(lasso_words(letters))
        assert dfa.accepts_lasso(word, loop) == holds(f, word, loop), (str(f), word, loop)


@given(cosafe_formulas(PROPS3))
@settings(max_examples=200, deadline=None)
def test_acceptance_is_not_late(f: ast.Formula) -> None:
    """From every non-accepting state some continuation violates the formula."""
    dfa = compile_dfa(f)
    for state in range(dfa.n_states):
        if state in dfa.accepting:
            continue
        to_state = _path(_bfs_tree(dfa), dfa.initial, state)
        lasso = rejecting_lasso(dfa, state)
        assert lasso is not None, f"state {state} of {f} is not accepting but cannot reject"
        tail, loop = lasso
        word = [dfa.letters[i] for i in to_state + tail]
        assert not holds(f, word, len(to_state) + loop), (str(f), state, word)


def _bfs_tree(dfa: DFA) -> dict[int, tuple[int, int] | None]:
    parent: dict[int, tuple[int, int] | None] = {dfa.initial: None}
    queue = deque([dfa.initial])
    while queue:
        s = queue.popleft()
        for i, t in enumerate(dfa.delta[s]):
            if t not in parent:
                parent[t] = (s, i)
                queue.append(t)
    return parent


@given(non_cosafe_formulas())
@settings(max_examples=200, deadline=None)
def test_non_cosafe_rejected(f: ast.Formula) -> None:
    with pytest.raises(FormulaError, match="not co-safe"):
        compile_dfa(str(f))


@pytest.mark.parametrize("horizon", [0, 1, 2, 5, 17, 40])
def test_size_bounded_reach_avoid(horizon: int) -> None:
    dfa = compile_dfa(f"F[0,{horizon}] a & G[0,{horizon}] !o")
    assert dfa.n_states == 2 * horizon + 3
    assert_well_formed(dfa)


@pytest.mark.parametrize("k", [1, 2, 3, 6, 9])
def test_size_sequencing(k: int) -> None:
    text = "".join(f"F(a{i} & " for i in range(1, k)) + f"F a{k}" + ")" * (k - 1)
    dfa = compile_dfa(text)
    assert dfa.n_states == k + 1
    assert_well_formed(dfa)


@pytest.mark.parametrize("k", [1, 2, 4, 8])
def test_size_reach_avoid(k: int) -> None:
    text = "(" + " & ".join(f"!o{i}" for i in range(1, k + 1)) + ") U goal"
    dfa = compile_dfa(text)
    assert dfa.n_states == 3
    assert_well_formed(dfa)


def test_workspace_alphabet_is_never_expanded() -> None:
    """40 propositions: the powerset is out of reach, a workspace alphabet is instant."""
    names = [f"o{i}" for i in range(40)]
    text = "(" + " & ".join(f"!{n}" for n in names) + ") U goal"
    letters = [set(), {"goal"}, *({n} for n in names)]
    dfa = compile_dfa(text, letters)
    assert dfa.n_states == 3
    with pytest.raises(AlphabetError, match="2\\^41"):
        compile_dfa(text)


def test_valid_state_accepts_early() -> None:
    dfa = compile_dfa("X X a | X X !a")
    assert dfa.n_states == 1 and dfa.accepting == {0}
    dfa = compile_dfa("X (X a | X !a) & F[0,1] b")
    assert dfa.accepts([{"b"}]) and not dfa.accepts([set()])


def test_json_layout() -> None:
    dfa = compile_dfa("!obs U goal")
    d = dfa.to_dict()
    assert d["propositions"] == ["goal", "obs"]
    assert d["delta"] == [[0, 1, 2, 1], [1, 1, 1, 1], [2, 2, 2, 2]]  # mask: bit0 goal, bit1 obs
    assert (d["initial"], d["accepting"], "letters" in d) == (0, [1], False)
    custom = compile_dfa("!obs U goal", [{"obs"}, set(), {"goal"}]).to_dict()
    assert custom["letters"] == [["obs"], [], ["goal"]]
    assert custom["delta"] == [[1, 0, 2], [1, 1, 1], [2, 2, 2]]


def test_dot_and_graph() -> None:
    dfa = compile_dfa("F[0,1] a")
    assert dfa.graph.number_of_nodes() == dfa.n_states
    assert sum(len(d["letters"]) for *_, d in dfa.graph.edges(data=True)) == 2 * dfa.n_states
    dot = dfa.to_dot()
    assert dot.startswith("digraph dfa {") and "doublecircle" in dot


@pytest.mark.parametrize(
    ("alphabet", "message"),
    [([], "empty"), ([set(), set()], "more than once"), (["goal"], "not a set"),
     ([{"Goal"}], "not a proposition name")],
)
def test_bad_alphabets(alphabet: list, message: str) -> None:
    with pytest.raises(AlphabetError, match=message):
        compile_dfa("F goal", alphabet)


def test_unknown_letter_is_an_error() -> None:
    dfa = compile_dfa("F goal | F obs", [set(), {"goal"}])
    assert dfa.step(0, {"goal", "unrelated"}) in dfa.accepting
    with pytest.raises(AlphabetError, match="not in this DFA's alphabet"):
        dfa.step(0, {"obs"})


def test_dot_names_the_rejecting_sink_false() -> None:
    """`nsverify dfa a --dot` used to call the rejecting sink "true" in its tooltip."""
    from nsverify.logic import compile_dfa

    dfa = compile_dfa("a")
    sink = next(s for s in range(dfa.n_states)
                if s not in dfa.accepting and all(t == s for t in dfa.delta[s]))
    dot = dfa.to_dot()
    assert f'{sink} [shape=circle, label="{sink}", tooltip="false"]' in dot
    assert all(f'label="{s}", tooltip="true"' in dot for s in dfa.accepting)
