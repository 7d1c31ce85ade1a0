"""The local process pool: results in order, and forked workers inherit the items."""

from __future__ import annotations

import multiprocessing

import pytest

from nsverify.parallel import _INHERITED, ordered_map


def test_results_in_item_order() -> None:
    items = list(range(-50, 50))
    assert list(ordered_map(abs, items, workers=2)) == [abs(v) for v in items]


@pytest.mark.skipif(multiprocessing.get_start_method() != "fork", reason="fork only")
def test_forked_workers_inherit_unpicklable_items() -> None:
    """Lambdas cannot be pickled: the map works only because nothing but indices goes to
    the workers, and nothing is left registered afterwards."""
    items = [lambda k=k: k * k for k in range(40)]
    assert list(ordered_map(lambda f: f(), items, workers=2)) == [k * k for k in range(40)]
    assert not _INHERITED


def test_an_abandoned_map_leaves_nothing_registered() -> None:
    results = ordered_map(abs, list(range(100)), workers=2)
    assert next(results) == 0
    results.close()
    assert not _INHERITED
