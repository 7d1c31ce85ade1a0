"""The projection LP: every K̂ in P, Prop. 1 respected, hidden layers untouched."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsverify.nn import ReluNetwork
from nsverify.verify import LPStatus, certify_entry, enumerate_regions, exact_K, project


@st.composite
def cases(draw: st.DrawFn) -> tuple[ReluNetwork, np.ndarray, np.ndarray, np.ndarray,
                                    np.ndarray]:
    n, m = draw(st.integers(1, 3)), draw(st.integers(1, 2))
    depth = draw(st.integers(1, 2))
    sizes = [n] + [draw(st.integers(1, 5)) for _ in range(depth)] + [m]
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    net = ReluNetwork.from_layers([(rng.normal(0, 1, (sizes[i + 1], sizes[i])),
                                    rng.normal(0, 0.5, sizes[i + 1]))
                                   for i in range(len(sizes) - 1)])
    qlo = rng.uniform(-1, 0, n)
    qhi = qlo + rng.uniform(0.2, 1.0, n)
    center = rng.normal(0, 0.2, (m, n + 1))
    width = rng.uniform(0.05, 0.5, (m, n + 1))
    # K' boxes that contain 0 keep the all-off region feasible
    plo = np.where(np.arange(n + 1) < n, np.minimum(center - width, -1e-3), center - width)
    phi = np.where(np.arange(n + 1) < n, np.maximum(center + width, 1e-3), center + width)
    return net, qlo, qhi, plo, phi


@given(cases())
@settings(max_examples=80, deadline=None)
def test_projection_lands_in_P_and_respects_prop1(case) -> None:  # type: ignore[no-untyped-def]
    net, qlo, qhi, plo, phi = case
    regions = enumerate_regions(net, qlo, qhi)
    proj = project(net, regions, plo, phi, margin=0.0)
    assert proj.status is LPStatus.OPTIMAL and proj.weight is not None and proj.bias is not None
    fixed = net.with_output_layer(proj.weight, proj.bias)
    assert all(np.array_equal(a, b) for a, b in zip(fixed.weights[:-1], net.weights[:-1],
                                                     strict=True)), "hidden layers changed"
    for r in regions:
        k = proj.weight @ np.hstack([r.hidden_A, r.hidden_c[:, None]])
        k[:, -1] += proj.bias
        assert np.all(k >= plo - 1e-7) and np.all(k <= phi + 1e-7)
    pts = np.vstack([r.vertices for r in regions] +
                    [np.random.default_rng(0).uniform(qlo, qhi, (500, len(qlo)))])
    change = np.abs(fixed(pts) - net(pts)).sum(axis=1)
    assert np.all(change <= proj.objective + 1e-7), "Prop. 1 bound violated"


@given(cases())
@settings(max_examples=40, deadline=None)
def test_certify_entry_repairs_exactly(case) -> None:  # type: ignore[no-untyped-def]
    net, qlo, qhi, plo, phi = case
    result = certify_entry(net, 0, 0, qlo, qhi, plo, phi, do_project=True)
    status = result.record["status"]
    assert status in ("certified", "projected-and-certified"), result.record["reason"]
    final = net if result.new_weight is None else net.with_output_layer(result.new_weight,
                                                                        result.new_bias)
    for region in result.record["regions"]:
        k = exact_K(final, region["pattern"])
        assert [[f"{v.numerator}/{v.denominator}" for v in row] for row in k] == region["K"]
        for r, row in enumerate(k):
            for d, v in enumerate(row):
                assert Fraction(float(plo[r, d])) <= v <= Fraction(float(phi[r, d]))


def test_infeasible_names_the_all_off_region() -> None:
    """K' of the all-off region is 0 whatever the output layer; 0 outside P's K' range."""
    net = ReluNetwork.from_layers([(np.array([[1.0]]), np.array([0.0])),
                                   (np.array([[1.0]]), np.array([0.0]))])
    regions = enumerate_regions(net, np.array([-1.0]), np.array([1.0]))
    proj = project(net, regions, np.array([[0.5, -1.0]]), np.array([[1.0, 1.0]]), margin=0.0)
    assert proj.status is LPStatus.INFEASIBLE
    assert "region 0" in (proj.reason or "") and "whatever the output layer" in (proj.reason or "")
    result = certify_entry(net, 0, 0, np.array([-1.0]), np.array([1.0]),
                           np.array([[0.5, -1.0]]), np.array([[1.0, 1.0]]), do_project=True)
    assert result.record["status"] == "infeasible"


def test_jointly_infeasible_is_reported() -> None:
    """K' = -w1, w2 - w1, w2 on three regions: each alone fits [0.6, 1], not all three."""
    net = ReluNetwork.from_layers([(np.array([[-1.0], [1.0]]), np.array([0.5, 0.5])),
                                   (np.array([[1.0, 1.0]]), np.array([0.0]))])
    regions = enumerate_regions(net, np.array([-1.0]), np.array([1.0]))
    assert len(regions) == 3
    proj = project(net, regions, np.array([[0.6, -10.0]]), np.array([[1.0, 10.0]]), margin=0.0)
    assert proj.status is LPStatus.INFEASIBLE
    assert "all 3 regions inside P together" in (proj.reason or "")


def test_certified_network_is_left_alone() -> None:
    net = ReluNetwork.from_layers([(np.array([[1.0]]), np.array([0.0])),
                                   (np.array([[0.1]]), np.array([0.0]))])
    result = certify_entry(net, 0, 0, np.array([0.0]), np.array([1.0]),
                           np.array([[0.0, -1.0]]), np.array([[0.2, 1.0]]), do_project=True)
    assert result.record["status"] == "certified" and result.new_weight is None
    assert result.record["projection_objective"] is None


@pytest.mark.parametrize("value", [0.1, 1e-300, -3.0])
def test_lipschitz_is_an_upper_bound(value: float) -> None:
    net = ReluNetwork.from_layers([(np.array([[value, 2 * value]]), np.array([0.0]))])
    result = certify_entry(net, 0, 0, np.zeros(2), np.ones(2), np.array([[-10.0, -10.0, -1.0]]),
                           np.array([[10.0, 10.0, 1.0]]), do_project=False)
    num, den = (int(v) for v in result.record["lipschitz"].split("/"))
    k2 = Fraction(value) ** 2 + Fraction(2 * value) ** 2
    assert Fraction(num, den) ** 2 >= k2
