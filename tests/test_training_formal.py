"""Alg. 1/2: every trained, projected or re-initialised network passes the exact checker,
failures are listed with their reason, and training lowers the cost J."""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nsverify.checker import check_certificate
from nsverify.geometry import kappa
from nsverify.nn import load_library
from nsverify.spec import load_task
from nsverify.training.formal import PairResult, TrainOptions, formal_train, reinitialised
from nsverify.training.transfer import write_library


def spec_text(n: int, cells: list[int], k_range: tuple[float, float],
              b_range: tuple[float, float], b_cells: int, hidden: list[int], episodes: int,
              max_iter: int, steps: int = 1, m: int = 1) -> str:
    """A small integrator task on [0, 2]^n with controllers u = K'x + b' (m inputs)."""
    ones = ", ".join(["2.0"] * n)
    zeros = ", ".join(["0.0"] * n)
    row_lo = ", ".join([str(k_range[0])] * n + [str(b_range[0])])
    row_hi = ", ".join([str(k_range[1])] * n + [str(b_range[1])])
    row_cells = ", ".join(["1"] * n + [str(b_cells)])
    b = ", ".join("[" + ", ".join("1.0" if i % m == j else "0.0" for j in range(m)) + "]"
                  for i in range(n))
    return f"""name = "small"
[state_space]
lower = [{zeros}]
upper = [{ones}]
cells = [{", ".join(map(str, cells))}]
[controller_space]
lower = [{", ".join([f"[{row_lo}]"] * m)}]
upper = [{", ".join([f"[{row_hi}]"] * m)}]
cells = [{", ".join([f"[{row_cells}]"] * m)}]
[dynamics]
model = "integrator"
params = {{ B = [{b}] }}
noise_std = [{", ".join(["0.05"] * n)}]
[propositions]
goal = [ {{ lower = [{zeros}], upper = [{ones}] }} ]
[task]
formula = "F[0,1] goal"
horizon = 1
initial = [ {{ lower = [{zeros}], upper = [{ones}] }} ]
probability = 0.5
[training]
hidden = {hidden}
episodes = {episodes}
max_iter = {max_iter}
steps = {steps}
"""


def _certified_library(folder: Path, spec: Path, results: list[PairResult]) -> Path:
    ok = [r for r in results if r.network is not None and r.record is not None]
    write_library(folder, load_task(spec), [(r.q, r.p) for r in ok],
                  [r.network for r in ok if r.network is not None],
                  [r.record for r in ok if r.record is not None], {})
    return folder


@st.composite
def small_specs(draw: st.DrawFn) -> str:
    n = draw(st.integers(1, 2))
    lo = draw(st.sampled_from([-0.5, 0.0, 0.2]))  # 0.2: P excludes K' = 0
    return spec_text(n, [draw(st.integers(1, 2)) for _ in range(n)],
                     (lo, lo + draw(st.sampled_from([0.3, 1.0]))),
                     (draw(st.sampled_from([-1.0, 0.5])), 2.0), draw(st.integers(1, 2)),
                     draw(st.sampled_from([[2], [4], [3, 3], [6]])), draw(st.integers(2, 6)),
                     draw(st.integers(1, 2)), draw(st.integers(1, 2)),
                     draw(st.sampled_from([1, 1, 2])) if n == 2 else 1)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_specs(), st.integers(0, 3))
def test_every_trained_network_passes_the_exact_checker(text: str, seed: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "small.toml"
        spec.write_text(text)
        task = load_task(spec)
        rng = np.random.default_rng(seed)
        total = task.state_grid.n_cells * task.controller_grid.n_partitions
        picked = sorted(rng.choice(total, min(3, total), replace=False))
        pairs = [(int(i // task.controller_grid.n_partitions),
                  int(i % task.controller_grid.n_partitions)) for i in picked]
        results = formal_train(task, pairs, replace(task.training, seed=seed), TrainOptions())
        for r in results:
            assert r.certified or r.reason, "a failure must say why"
        if not any(r.certified for r in results):
            return
        lib = _certified_library(Path(tmp) / "lib", spec, results)
        report = check_certificate(lib / "certificate.json", lib, spec)
        assert report.verified, report.failures()
        assert len(report.entries) == sum(r.certified for r in results)


def test_reinitialisation_repairs_what_projection_cannot(tmp_path: Path) -> None:
    """K' ∈ [0.5, 1]^2 excludes 0: random hidden layers leave regions no output layer can
    fix.  Both re-initialisations (pairs for width >= 2n, affine units for n <= width <
    2n) give certified networks; width < n is reported, never kept."""
    for hidden, expect in (([6], "certified"), ([3], "certified"), ([1], "failed")):
        spec = tmp_path / f"h{hidden[0]}.toml"
        spec.write_text(spec_text(2, [2, 1], (0.5, 1.0), (-1.0, 1.0), 1, hidden, 8, 2))
        task = load_task(spec)
        results = formal_train(task, [(0, 0), (1, 0)], task.training, TrainOptions())
        assert all(r.reinitialised for r in results), [r.record for r in results]
        if expect == "failed":
            assert not any(r.certified for r in results)
            assert all("hidden width 1 < n = 2" in (r.reason or "") for r in results)
            continue
        lib = _certified_library(tmp_path / f"lib{hidden[0]}", spec, results)
        report = check_certificate(lib / "certificate.json", lib, spec)
        assert report.verified and len(report.entries) == 2, report.failures()


def test_reinitialised_network_is_the_centre_controller(tmp_path: Path) -> None:
    """Before retraining, a re-initialised network equals κ(x) = ct(P)[x; 1] on q, with
    neuron pairs (widths >= 2n), affine units (n <= width < 2n) and deeper layers."""
    from nsverify.training.env import cells_of
    from nsverify.training.ppo import PPOOptions, init_learner, networks

    spec = tmp_path / "s.toml"
    spec.write_text(spec_text(2, [2, 2], (0.5, 1.0), (-1.0, 1.0), 2, [5, 4], 8, 2, m=2))
    task = load_task(spec)
    cells = cells_of(task, [(3, 2), (1, 3)])
    x_unit = np.random.default_rng(0).random((50, 2))
    for hidden in ((4,), (2, 3), (5, 4), (6, 6)):
        learner = init_learner([np.random.default_rng(i) for i in range(2)], 2, hidden, 2,
                               PPOOptions())
        for i, net in enumerate(networks(learner, cells)):
            fresh = reinitialised(net, cells, i)
            assert not isinstance(fresh, str) and fresh.hidden == hidden
            x = cells.lower[i] + x_unit * 2 * cells.half[i]
            np.testing.assert_allclose(fresh(x), kappa(x, cells.kappa[i][None]), atol=1e-12)


def test_training_lowers_the_cost_on_held_out_states(tmp_path: Path) -> None:
    """b' ∈ [1, 2] keeps κ large; trained networks stay in P with less energy ||u||²,
    measured here on fresh states against the centre controllers, all certified."""
    spec = tmp_path / "far.toml"
    spec.write_text(spec_text(2, [2, 2], (-0.1, 0.1), (1.0, 2.0), 2, [6], 400, 5))
    task = load_task(spec)
    pairs = [(q, p) for q in range(4) for p in range(2)]
    results = formal_train(task, pairs, task.training, TrainOptions())
    assert all(r.certified for r in results), [r.reason for r in results]
    lib_path = _certified_library(tmp_path / "lib", spec, results)
    assert check_certificate(lib_path / "certificate.json", lib_path, spec).verified
    lib = load_library(lib_path)
    rng = np.random.default_rng(12345)
    trained, centre = [], []
    for i, (q, p) in enumerate(lib.entries):
        lo, hi = task.state_grid.cell_bounds(q)
        x = lo + rng.random((500, 2)) * (hi - lo)
        trained.append(np.mean(np.sum(lib.network(i)(x) ** 2, axis=1)))
        centre.append(np.mean(np.sum(kappa(x, task.controller_grid.center(p)) ** 2, axis=1)))
    assert np.mean(trained) < 0.9 * np.mean(centre), (trained, centre)
    assert sum(t < c for t, c in zip(trained, centre, strict=True)) >= 6
