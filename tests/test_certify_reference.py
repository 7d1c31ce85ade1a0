"""The producer is bit for bit the one before its integer / direct-HiGHS rewrite.

``tests/certify_reference.py`` is the producer of commit 32e902d (Fractions, row-by-row
LPs solved by ``scipy.optimize.linprog``, proofs by Fraction elimination).  For random
networks, cells and partitions -- one and two hidden layers, certified, projected,
violating and infeasible entries -- the certificate record (every region, K, proof and
the Lipschitz bound) and the repaired output layer must be the same.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsverify.nn import ReluNetwork, random_library
from nsverify.spec import load_task
from nsverify.verify import certify_entry
from nsverify.verify.highs import linprog_highs
from tests import certify_reference as reference

ROOT = Path(__file__).resolve().parents[1]


def _same(a, b) -> None:  # type: ignore[no-untyped-def]
    assert a.record == b.record
    assert a.regions == b.regions
    for x, y in ((a.new_weight, b.new_weight), (a.new_bias, b.new_bias)):
        assert (x is None) == (y is None)
        if x is not None:
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes()


@st.composite
def cases(draw: st.DrawFn) -> tuple[ReluNetwork, np.ndarray, np.ndarray, np.ndarray,
                                    np.ndarray]:
    n, m = draw(st.integers(1, 3)), draw(st.integers(1, 2))
    sizes = [n] + [draw(st.integers(1, 5)) for _ in range(draw(st.integers(1, 2)))] + [m]
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    net = ReluNetwork.from_layers([(rng.normal(0, 1, (sizes[i + 1], sizes[i])),
                                    rng.normal(0, 0.5, sizes[i + 1]))
                                   for i in range(len(sizes) - 1)])
    qlo = rng.uniform(-1, 0, n)
    qhi = qlo + rng.uniform(0.2, 1.0, n)
    center = rng.normal(0, 0.3, (m, n + 1))
    width = rng.uniform(0.02, 0.5, (m, n + 1))
    if draw(st.booleans()):  # a partition split at 0, as the shipped grids have
        center[:, :n] = np.where(rng.random((m, n)) < 0.5, -width[:, :n], width[:, :n])
    return net, qlo, qhi, center - width, center + width


@given(cases(), st.booleans())
@settings(max_examples=120, deadline=None)
def test_same_entries_as_the_reference_producer(case, do_project: bool) -> None:  # type: ignore[no-untyped-def]
    net, qlo, qhi, plo, phi = case
    _same(certify_entry(net, 3, 7, qlo, qhi, plo, phi, do_project),
          reference.certify_entry(net, 3, 7, qlo, qhi, plo, phi, do_project))


@pytest.mark.parametrize(("hidden", "seed"), [((6,), 0), ((6, 6), 1)])
def test_same_entries_on_dubins_cells(hidden: tuple[int, ...], seed: int) -> None:
    """The shipped Dubins grid, whose partitions split K' at 0 (most entries need the
    closed box, and some the pinned weights)."""
    task = load_task(ROOT / "specs" / "dubins.toml")
    grid, ctrl = task.state_grid, task.controller_grid
    rng = np.random.default_rng(seed)
    picked = rng.choice(grid.n_cells * ctrl.n_partitions, 12, replace=False)
    pairs = sorted((int(r // ctrl.n_partitions), int(r % ctrl.n_partitions)) for r in picked)
    pairs, nets = random_library(grid, ctrl, hidden, pairs, seed=seed)
    for (q, p), net in zip(pairs, nets, strict=True):
        ql, qu = grid.cell_bounds(q)
        pl, pu = ctrl.bounds(p)
        _same(certify_entry(net, q, p, ql[0], qu[0], pl[0], pu[0], True),
              reference.certify_entry(net, q, p, ql[0], qu[0], pl[0], pu[0], True))


def test_direct_highs_is_linprog_bit_for_bit() -> None:
    """The projection's LPs through nsverify.verify.highs and through linprog itself."""
    rng = np.random.default_rng(5)
    for _ in range(40):
        rows, cols = int(rng.integers(5, 60)), int(rng.integers(2, 12))
        a = rng.normal(0, 1, (rows, cols)) * (rng.random((rows, cols)) < 0.6)
        b = rng.normal(0, 1, rows) + (0 if rng.random() < 0.3 else 3)
        cost = rng.normal(0, 1, cols)
        lower, upper = np.full(cols, -10.0), np.full(cols, 10.0)
        lower[rng.random(cols) < 0.3] = -np.inf
        pinned = rng.random(cols) < 0.2
        lower[pinned] = upper[pinned] = 0.0
        options = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
        fast = linprog_highs(cost, a, b, lower, upper, options)
        slow = linprog_highs(cost, a, b, lower, upper, options, direct=False)
        assert fast[0] == slow[0]
        assert (fast[1] is None) == (slow[1] is None)
        if fast[1] is not None:
            assert fast[1].tobytes() == slow[1].tobytes()
