"""The ``qp`` projection backend: in P, Euclidean-closest, canonicalised once, certified."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nsverify.nn import ReluNetwork
from nsverify.verify import LPStatus, certify_entry, enumerate_regions, project
from nsverify.verify.certify import projector
from nsverify.verify.projection_qp import _compiled, project_qp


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
    center = rng.normal(0, 0.2, (m, n + 1))
    width = rng.uniform(0.05, 0.5, (m, n + 1))
    plo = np.where(np.arange(n + 1) < n, np.minimum(center - width, -1e-3), center - width)
    phi = np.where(np.arange(n + 1) < n, np.maximum(center + width, 1e-3), center + width)
    return net, qlo, qhi, plo, phi


def _theta(weight: np.ndarray, bias: np.ndarray) -> np.ndarray:
    return np.concatenate([weight.ravel(), bias])


@given(cases())
@settings(max_examples=40, deadline=None)
def test_qp_lands_in_P_no_farther_than_the_lp(case) -> None:  # type: ignore[no-untyped-def]
    """The Euclidean projection: feasible, and at most as far from θ_0 as the LP's answer
    (which is feasible for the same constraints)."""
    net, qlo, qhi, plo, phi = case
    regions = enumerate_regions(net, qlo, qhi)
    qp = project_qp(net, regions, plo, phi, margin=1e-4)
    lp = project(net, regions, plo, phi, margin=1e-4)
    assert qp.status is lp.status or LPStatus.OPTIMAL not in (qp.status, lp.status)
    if qp.status is not LPStatus.OPTIMAL or lp.status is not LPStatus.OPTIMAL:
        return
    assert qp.weight is not None and qp.bias is not None
    assert lp.weight is not None and lp.bias is not None
    for r in regions:
        k = qp.weight @ np.hstack([r.hidden_A, r.hidden_c[:, None]])
        k[:, -1] += qp.bias
        assert np.all(k >= plo - 1e-7) and np.all(k <= phi + 1e-7)
    start = _theta(net.weights[-1], net.biases[-1])
    assert np.linalg.norm(_theta(qp.weight, qp.bias) - start) <= \
        np.linalg.norm(_theta(lp.weight, lp.bias) - start) + 1e-6
    fixed = net.with_output_layer(qp.weight, qp.bias)
    pts = np.vstack([r.vertices for r in regions])
    assert np.all(np.abs(fixed(pts) - net(pts)).sum(axis=1) <= qp.objective + 1e-7)


@given(cases())
@settings(max_examples=30, deadline=None)
def test_certify_entry_with_qp_is_exact(case) -> None:  # type: ignore[no-untyped-def]
    net, qlo, qhi, plo, phi = case
    result = certify_entry(net, 0, 0, qlo, qhi, plo, phi, do_project=True, projection="qp")
    assert result.record["status"] in ("certified", "projected-and-certified"), result.record


def test_canonicalised_once_per_shape() -> None:
    """Re-solving for new networks of one architecture reuses the compiled problem."""
    rng = np.random.default_rng(0)
    plo, phi = np.array([[-0.2, -0.2, -1.0]]), np.array([[0.2, 0.2, 1.0]])
    _compiled.cache_clear()
    for _ in range(12):
        net = ReluNetwork.from_layers([(rng.normal(0, 1, (3, 2)), rng.normal(0, 0.3, 3)),
                                       (rng.normal(0, 1, (1, 3)), rng.normal(0, 1, 1))])
        regions = enumerate_regions(net, np.zeros(2), np.ones(2))
        assert project_qp(net, regions, plo, phi).status is LPStatus.OPTIMAL
    info = _compiled.cache_info()
    assert info.misses <= 2 and info.hits >= 10, info  # row capacities 64 (and maybe 128)


def test_unknown_backend_is_refused() -> None:
    assert projector("lp") is project and projector("qp") is project_qp
    try:
        projector("simplex")
    except ValueError as exc:
        assert "'simplex'" in str(exc)
    else:
        raise AssertionError("an unknown backend must be refused")
