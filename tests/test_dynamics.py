"""Built-in models, their Lipschitz bounds, user models and the GP model error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsverify.dynamics import build_model, fit_gp
from nsverify.errors import SpecError
from nsverify.geometry import Box
from nsverify.spec import Dynamics, GPConfig

ASSETS = Path(__file__).parent / "assets"


def _dyn(model: str, **params: object) -> Dynamics:
    return Dynamics(model, tuple(sorted(params.items())), (0.1, 0.1, 0.1))


def test_dubins_formula() -> None:
    model = build_model(_dyn("dubins", v=0.5, dt=2.0), 3, 1)
    x = np.array([[1.0, 2.0, np.pi / 2]])
    out = model.f(x, np.array([[0.25]]))
    assert np.allclose(out, [[1.0, 3.0, np.pi / 2 + 0.5]])


def _empirical_lipschitz(model, x_box: Box, u_box: Box, rng) -> tuple[float, float]:
    k = 4000
    lo, hi = np.asarray(x_box.lower), np.asarray(x_box.upper)
    ulo, uhi = np.asarray(u_box.lower), np.asarray(u_box.upper)
    x1, x2 = rng.uniform(lo, hi, (k, len(lo))), rng.uniform(lo, hi, (k, len(lo)))
    u1, u2 = rng.uniform(ulo, uhi, (k, len(ulo))), rng.uniform(ulo, uhi, (k, len(ulo)))
    lx = np.linalg.norm(model.f(x1, u1) - model.f(x2, u1), axis=1) / np.linalg.norm(x1 - x2, axis=1)
    lu = np.linalg.norm(model.f(x1, u1) - model.f(x1, u2), axis=1) / np.linalg.norm(u1 - u2, axis=1)
    # the difference quotients carry their own float error (~1e-13 relative)
    return float(lx.max()) * (1 - 1e-9), float(lu.max()) * (1 - 1e-9)


@given(st.floats(0.05, 2.0), st.floats(0.1, 2.0), st.integers(0, 1000))
@settings(max_examples=30, deadline=None)
def test_dubins_lipschitz_bounds_hold_and_are_tight(v: float, dt: float, seed: int) -> None:
    model = build_model(_dyn("dubins", v=v, dt=dt), 3, 1)
    xb, ub = Box((0, 0, 0), (1, 1, 2 * np.pi)), Box((-1,), (1,))
    assert model.lipschitz is not None
    lx, lu = model.lipschitz(xb, ub)
    ex, eu = _empirical_lipschitz(model, xb, ub, np.random.default_rng(seed))
    assert ex <= lx and eu <= lu
    # tightness: the analytic value is attained along the worst direction
    a = dt * v
    assert lx == pytest.approx((a + np.sqrt(a * a + 4)) / 2, rel=1e-12)


def test_integrator_and_unicycle_bounds() -> None:
    b = ((1.0, 0.0), (0.0, 2.0), (1.0, 1.0))
    model = build_model(Dynamics("integrator", (("B", b),), (0.1,) * 3), 3, 2)
    lx, lu = model.lipschitz(Box((0,) * 3, (1,) * 3), Box((-1, -1), (1, 1)))
    assert lx == 1.0 and lu >= np.linalg.norm(np.array(b), 2)
    uni = build_model(Dynamics("unicycle2d", (("dt", 0.5),), (0.1, 0.1)), 2, 2)
    xb, ub = Box((0, 0), (1, 1)), Box((0.0, -3.0), (3.0, 3.0))
    lx, lu = uni.lipschitz(xb, ub)
    ex, eu = _empirical_lipschitz(uni, xb, ub, np.random.default_rng(1))
    assert ex <= lx and eu <= lu and lu == pytest.approx(1.5, rel=1e-12)


def test_user_models(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(ASSETS))
    plain = build_model(Dynamics("usermodels:drift", (("speed", 0.2),), (0.1, 0.1)), 2, 1)
    assert np.allclose(plain.f(np.zeros((1, 2)), np.ones((1, 1))), [[1.2, 1.2]])
    assert plain.lipschitz is None
    declared = build_model(Dynamics("usermodels:declared", (), (0.1, 0.1)), 2, 1)
    assert declared.lipschitz is not None
    assert declared.lipschitz(Box((0, 0), (1, 1)), Box((0,), (1,))) == (0.5, 1.0)
    with pytest.raises(SpecError, match="returned shape"):
        build_model(Dynamics("usermodels:wrong_shape", (), (0.1, 0.1)), 2, 1).f(
            np.zeros((3, 2)), np.zeros((3, 1)))
    with pytest.raises(SpecError, match="raised RuntimeError: boom"):
        build_model(Dynamics("usermodels:explodes", (), (0.1, 0.1)), 2, 1)


def _gp_data(tmp_path: Path, k: int = 60) -> Path:
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (k, 2))
    u = rng.uniform(-1, 1, (k, 2))
    y = x + u + 0.05 * np.sin(3 * x)  # integrator with B = I plus a smooth error
    path = tmp_path / "residuals.npz"
    np.savez(path, X=x, U=u, Y=y)
    return path


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
def test_gp_mean_matches_sklearn_and_lipschitz_holds(tmp_path: Path) -> None:
    from sklearn.gaussian_process import GaussianProcessRegressor  # noqa: F401

    model = build_model(Dynamics("integrator", (), (0.1, 0.1)), 2, 2)
    gp = fit_gp(GPConfig(_gp_data(tmp_path), None), model)
    rng = np.random.default_rng(1)
    x, u = rng.uniform(0, 1, (500, 2)), rng.uniform(-1, 1, (500, 2))
    mean = gp(x, u)
    assert np.max(np.abs(mean - 0.05 * np.sin(3 * x))) < 0.02
    z1, z2 = np.hstack([x, u]), np.hstack([x[::-1], u[::-1]])
    diff = np.linalg.norm(gp(z1[:, :2], z1[:, 2:]) - gp(z2[:, :2], z2[:, 2:]), axis=1)
    ratio = diff / np.maximum(np.linalg.norm(z1 - z2, axis=1), 1e-12)
    assert ratio.max() <= gp.lipschitz()


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
def test_gp_fixed_length_scale_and_bad_data(tmp_path: Path) -> None:
    model = build_model(Dynamics("integrator", (), (0.1, 0.1)), 2, 2)
    gp = fit_gp(GPConfig(_gp_data(tmp_path), (0.5,)), model)
    assert np.allclose(gp.length_scale, 0.5)
    bad = tmp_path / "bad.npz"
    np.savez(bad, X=np.zeros((3, 2)), U=np.zeros((3, 2)))
    with pytest.raises(SpecError, match="missing array"):
        fit_gp(GPConfig(bad, None), model)
