"""The DP planner against a straightforward materialised-product implementation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from nsverify.abstraction import FiniteMDP, build_mdp
from nsverify.logic import compile_dfa
from nsverify.planning import dp_plan, initial_values, label_successors, task_dfa
from nsverify.spec import load_task
from tests.strategies import cosafe_formulas

ROOT = Path(__file__).resolve().parents[1]


def naive_dp(t: np.ndarray, dfa, labels: np.ndarray, horizon: int):  # type: ignore[no-untyped-def]
    """Materialise t̂⊗ over (q, s) and recurse with plain loops."""
    n, m, _ = t.shape
    z = dfa.n_states
    value = np.array([[1.0 if s in dfa.accepting else 0.0 for s in range(z)] for _ in range(n)])
    policy = np.full((horizon, n, z), -1)
    for k in range(horizon - 1, -1, -1):
        new = value.copy()
        for q in range(n):
            for s in range(z):
                if s in dfa.accepting:
                    new[q, s] = 1.0
                    continue
                best, arg = -1.0, -1
                for p in range(m):
                    total = sum(t[q, p, q2] * value[q2, dfa.delta[s][labels[q2]]]
                                for q2 in range(n))
                    if total > best:
                        best, arg = total, p
                new[q, s], policy[k, q, s] = best, arg
        value = new
    return policy, value


@st.composite
def random_mdps(draw: st.DrawFn):  # type: ignore[no-untyped-def]
    n, m = draw(st.integers(1, 5)), draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    t = rng.uniform(0, 1, (n, m, n)) * (rng.uniform(0, 1, (n, m, n)) < 0.6)
    t /= np.maximum(t.sum(axis=2, keepdims=True), 1e-12) * rng.uniform(1.0, 1.3, (n, m, 1))
    t = np.round(t, 3)  # distinct sums: exact ties only where the rows really are equal
    return t


def _explicit(t: np.ndarray, formula):  # type: ignore[no-untyped-def]
    """A FiniteMDP from a dense [N, M, N] kernel, and the formula's DFA over {}, {a}, {b}."""
    n, m, _ = t.shape
    dfa = compile_dfa(formula, [frozenset(), frozenset({"a"}), frozenset({"b"})])
    mdp = FiniteMDP(sp.csr_array(t.reshape(n * m, n)), 1 - t.reshape(n * m, n).sum(1),
                    np.zeros(n * m), np.ones(n * m, dtype=bool), n, m)
    return mdp, dfa


@given(random_mdps(), cosafe_formulas(("a", "b"), depth=3), st.integers(1, 5), st.data())
@settings(max_examples=80, deadline=None)
def test_dp_equals_naive(t: np.ndarray, formula, horizon: int, data) -> None:  # type: ignore[no-untyped-def]
    n, m, _ = t.shape
    labels = np.array([data.draw(st.integers(0, 2)) for _ in range(n)])
    mdp, dfa = _explicit(t, formula)
    ours = dp_plan(mdp, dfa, labels, horizon, keep_history=True)
    _policy, value = naive_dp(t, dfa, labels, horizon)
    assert np.allclose(ours.values, value, atol=1e-12, rtol=0)
    assert np.all((ours.values >= 0) & (ours.values <= 1 + 1e-12))
    assert ours.history is not None
    for k in range(horizon):  # the chosen partition attains V̂_k, and is the lowest such
        nxt = ours.history[k + 1]
        for q in range(n):
            for s in range(dfa.n_states):
                if s in dfa.accepting:
                    assert ours.policy[k, q, s] == -1
                    continue
                qs = [sum(t[q, p, q2] * nxt[q2, dfa.delta[s][labels[q2]]] for q2 in range(n))
                      for p in range(m)]
                chosen = ours.policy[k, q, s]
                assert abs(qs[chosen] - ours.history[k][q, s]) < 1e-12
                assert all(qs[p] < qs[chosen] + 1e-12 for p in range(chosen))


def test_values_monotone_in_horizon() -> None:
    task = load_task(ROOT / "specs" / "integrator_n2.toml")
    mdp, dfa = build_mdp(task), task_dfa(task)
    labels = task.labelling.cell_letter
    short = dp_plan(mdp, dfa, labels, 5, keep_history=True)
    long = dp_plan(mdp, dfa, labels, 10)
    assert np.all(long.values >= short.values - 1e-12)
    assert short.history is not None and short.history.shape == (6, task.state_grid.n_cells,
                                                                 dfa.n_states)


@pytest.mark.parametrize(("spec", "first"), [("toy_t1", 0), ("toy_t2", 0), ("toy_t3", 0)])
def test_toy_example_selections(spec: str, first: int) -> None:
    """Fig. 1: from q1 each task is satisfied (probability ~1); in T1 the planner selects
    NN_(q1, P1), as the paper's text says."""
    task = load_task(ROOT / "specs" / f"{spec}.toml")
    mdp, dfa = build_mdp(task), task_dfa(task)
    labels = task.labelling.cell_letter
    result = dp_plan(mdp, dfa, labels, task.horizon)
    assert initial_values(result, dfa, labels, task.x0)[0] > 0.999
    s0 = label_successors(dfa, labels)[dfa.initial, 0]
    assert result.policy[0, 0, s0] == first


def test_unavailable_rows_are_never_chosen() -> None:
    task = load_task(ROOT / "specs" / "toy_t1.toml")
    dfa = task_dfa(task)
    labels = task.labelling.cell_letter
    only_up = {q: [1] for q in range(6)}
    result = dp_plan(build_mdp(task, partitions=only_up), dfa, labels, task.horizon)
    live = [s for s in range(dfa.n_states) if s not in dfa.accepting]
    assert np.all(result.policy[:, :, live] == 1)


@given(random_mdps(), cosafe_formulas(("a", "b"), depth=3), st.integers(1, 4), st.data())
@settings(max_examples=60, deadline=None)
def test_few_built_rows_give_the_dense_result_bit_for_bit(t: np.ndarray, formula, horizon: int,
                                                          data) -> None:  # type: ignore[no-untyped-def]
    """The DP over the built rows only (taken when at most half are built) is the same
    arithmetic as the dense pass with the unbuilt rows masked, bit for bit."""
    n, m, _ = t.shape
    labels = np.array([data.draw(st.integers(0, 2)) for _ in range(n)])
    mdp, dfa = _explicit(t, formula)
    built = np.array([data.draw(st.booleans()) for _ in range(n * m)])
    built[: n * m // 2 + 1] &= data.draw(st.booleans())  # mostly unbuilt some of the time
    partial = FiniteMDP(mdp.matrix.multiply(built[:, None]).tocsr(), mdp.lost, mdp.outside,
                        built, n, m)
    ours = dp_plan(partial, dfa, labels, horizon, compact=True)
    other = dp_plan(partial, dfa, labels, horizon, compact=False)
    assert np.array_equal(ours.values.view(np.uint64), other.values.view(np.uint64))
    assert np.array_equal(ours.policy, other.policy)


@given(random_mdps(), cosafe_formulas(("a", "b"), depth=3), st.integers(1, 4), st.data())
@settings(max_examples=25, deadline=None)
def test_dp_equals_storm(t: np.ndarray, formula, horizon: int, data) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("stormpy", reason="Storm not installed: pip install stormpy==2.0.0")
    import tempfile

    from nsverify.planning.storm import explicit_product, storm_values

    n, _m, _ = t.shape
    labels = np.array([data.draw(st.integers(0, 2)) for _ in range(n)])
    mdp, dfa = _explicit(t, formula)
    ours = dp_plan(mdp, dfa, labels, horizon)
    with tempfile.TemporaryDirectory() as tmp:
        model = explicit_product(mdp, dfa, labels, f"{tmp}/product.drn")
        theirs = storm_values(model, n, dfa.n_states, horizon)
    assert np.allclose(ours.values, theirs, atol=1e-12, rtol=0)


def test_toy_equals_storm(tmp_path: Path) -> None:
    pytest.importorskip("stormpy", reason="Storm not installed: pip install stormpy==2.0.0")
    from nsverify.planning.storm import explicit_product, storm_values

    task = load_task(ROOT / "specs" / "toy_t2.toml")
    mdp, dfa = build_mdp(task), task_dfa(task)
    labels = task.labelling.cell_letter
    ours = dp_plan(mdp, dfa, labels, task.horizon)
    model = explicit_product(mdp, dfa, labels, str(tmp_path / "toy.drn"))
    theirs = storm_values(model, mdp.n_cells, dfa.n_states, task.horizon)
    assert np.allclose(ours.values, theirs, atol=1e-12, rtol=0)


@st.composite
def sparse_mdps(draw: st.DrawFn):  # type: ignore[no-untyped-def]
    """Kernels with few entries per row, so that many product states cannot reach
    acceptance and the DP's restriction to the possible states removes rows and entries."""
    n, m = draw(st.integers(2, 8)), draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    t = rng.uniform(0, 1, (n, m, n)) * (rng.uniform(0, 1, (n, m, n)) < 0.2)
    t /= np.maximum(t.sum(axis=2, keepdims=True), 1e-12) * rng.uniform(1.0, 1.3, (n, m, 1))
    return np.round(t, 3)


@pytest.mark.parametrize("runs_per_thread", [64, 0])  # runs of cells in place / rows copied
@given(sparse_mdps(), cosafe_formulas(("a", "b"), depth=3), st.integers(1, 5), st.data())
@settings(max_examples=80, deadline=None)
def test_restriction_to_possible_states_changes_no_bit(runs_per_thread: int, t: np.ndarray,
                                                       formula, horizon: int,
                                                       data) -> None:  # type: ignore[no-untyped-def]
    """The dense DP skips, step by step, the product states that cannot be positive yet,
    the entries that can only add +0.0, and the steps whose input repeats the step
    before (issue 15); the per-row pass over every built row does none of this, and the
    two agree bit for bit, for any number of threads."""
    from nsverify.planning import dp

    n, _m, _ = t.shape
    labels = np.array([data.draw(st.integers(0, 2)) for _ in range(n)])
    mdp, dfa = _explicit(t, formula)
    saved, dp.RUNS_PER_THREAD = dp.RUNS_PER_THREAD, runs_per_thread
    try:
        dense = dp_plan(mdp, dfa, labels, horizon, compact=False, keep_history=True)
    finally:
        dp.RUNS_PER_THREAD = saved
    for other in (dp_plan(mdp, dfa, labels, horizon, compact=True, keep_history=True),
                  dp_plan(mdp, dfa, labels, horizon, compact=False, threads=3,
                          keep_history=True)):
        assert np.array_equal(dense.values.view(np.uint64), other.values.view(np.uint64))
        assert np.array_equal(dense.history.view(np.uint64), other.history.view(np.uint64))
        assert np.array_equal(dense.policy, other.policy)
    _policy, value = naive_dp(t, dfa, labels, horizon)
    assert np.allclose(dense.values, value, atol=1e-12, rtol=0)


def test_threaded_blocks_change_no_bit() -> None:
    """Blocks on several threads give the single-threaded result bit for bit."""
    task = load_task(ROOT / "specs" / "integrator_n2.toml")
    mdp, dfa = build_mdp(task), task_dfa(task)
    labels = task.labelling.cell_letter
    one = dp_plan(mdp, dfa, labels, 12, threads=1)
    for threads in (2, 5):
        other = dp_plan(mdp, dfa, labels, 12, threads=threads)
        assert np.array_equal(one.values.view(np.uint64), other.values.view(np.uint64))
        assert np.array_equal(one.policy, other.policy)


@pytest.mark.parametrize("spec", ["toy_t1", "integrator_n2", "integrator_n4"])
@pytest.mark.parametrize("built", [1.0, 0.3])
def test_same_plan_as_the_previous_dp_bit_for_bit(spec: str, built: float) -> None:
    """V̂ and Γ̂ are those of the DP before issue 15, bit for bit (full and partial MDPs)."""
    from tests.dp_reference import dp_plan as previous

    task = load_task(ROOT / "specs" / f"{spec}.toml")
    rng = np.random.default_rng(3)
    n, m = task.state_grid.n_cells, task.controller_grid.n_partitions
    parts = None if built == 1.0 else {
        q: sorted(rng.choice(m, max(1, int(built * m)), replace=False).tolist())
        for q in range(n) if rng.random() < 0.9}
    mdp, dfa = build_mdp(task, partitions=parts), task_dfa(task)
    labels = task.labelling.cell_letter
    ours, theirs = dp_plan(mdp, dfa, labels, task.horizon), previous(mdp, dfa, labels,
                                                                      task.horizon)
    assert np.array_equal(ours.values.view(np.uint64), theirs.values.view(np.uint64))
    assert np.array_equal(ours.policy, theirs.policy)


@given(sparse_mdps(), st.integers(1, 6), st.data())
@settings(max_examples=100, deadline=None)
def test_levels_are_the_breadth_first_distances(t: np.ndarray, horizon: int,
                                                data) -> None:  # type: ignore[no-untyped-def]
    """_levels is the graph distance to acceptance through the live state, and a value
    that is positive k steps from the horizon is never at a level above k."""
    from nsverify.planning.dp import _levels

    n = t.shape[0]
    mdp, dfa = _explicit(t, "!a U b")
    labels = np.array([data.draw(st.integers(0, 2)) for _ in range(n)])
    from nsverify.planning.dp import live_states
    from nsverify.planning.product import label_successors

    live = int(np.flatnonzero(live_states(dfa))[0])
    succ = label_successors(dfa, labels)[live]
    accepting = np.zeros(dfa.n_states, dtype=bool)
    accepting[list(dfa.accepting)] = True
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(3) as pool:
        level = _levels(mdp, succ, accepting, live, horizon, pool)
        for threads, forward in ((3, 8), (1, 1), (2, 2)):  # the search goes on over the
            assert np.array_equal(  # transposed graph after 1 or 2 levels
                _levels(mdp, succ, accepting, live, horizon, pool, threads, forward), level)
    expected = np.full(n, horizon + 1)
    reach = accepting[succ].copy()  # cells q' whose w can be positive
    for depth in range(1, horizon + 1):
        new = (t[:, :, reach] > 0).any(axis=(1, 2)) & (expected > horizon)
        expected[new] = depth
        reach |= new & (succ == live)
    assert np.array_equal(level, expected)
    history = dp_plan(mdp, dfa, labels, horizon, keep_history=True).history
    for k in range(horizon + 1):
        assert np.all(level[history[k][:, live] > 0] <= horizon - k)


def test_levels_ignore_explicit_zero_entries_past_the_products() -> None:
    """An explicitly stored 0.0 adds nothing to a product, so the transposed-graph search
    must not count it as an edge either (review of issue 15); forward = 0 still starts."""
    from concurrent.futures import ThreadPoolExecutor

    from nsverify.planning.dp import _levels, live_states
    from nsverify.planning.product import label_successors

    matrix = sp.csr_array((np.array([0.0, 0.5, 1.0]), np.array([1, 2, 2], np.int32),
                           np.array([0, 1, 2, 3], np.int32)), shape=(3, 3))
    mdp = FiniteMDP(matrix, np.zeros(3), np.zeros(3), np.ones(3, dtype=bool), 3, 1)
    dfa = compile_dfa("F b", [frozenset(), frozenset({"a"}), frozenset({"b"})])
    labels = np.array([0, 0, 2])
    live = int(np.flatnonzero(live_states(dfa))[0])
    succ = label_successors(dfa, labels)[live]
    accepting = np.zeros(dfa.n_states, dtype=bool)
    accepting[list(dfa.accepting)] = True
    with ThreadPoolExecutor(1) as pool:
        for forward in (0, 1, 8):
            assert _levels(mdp, succ, accepting, live, 3, pool, 1, forward).tolist() == [4, 1, 1]
    reference = dp_plan(mdp, dfa, labels, 3, compact=True).values
    assert np.array_equal(dp_plan(mdp, dfa, labels, 3).values, reference)
