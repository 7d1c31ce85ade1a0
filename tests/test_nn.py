"""Networks, torch and ONNX conversion, and the library folder format."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nsverify.errors import LibraryError
from nsverify.nn import ReluNetwork, load_library, random_library, save_library
from nsverify.spec import load_task

ROOT = Path(__file__).resolve().parents[1]
BAD = sorted(p for p in (Path(__file__).parent / "assets" / "bad_libraries").iterdir()
             if p.is_dir())


def _net(seed: int = 0, sizes: tuple[int, ...] = (3, 5, 4, 2)) -> ReluNetwork:
    rng = np.random.default_rng(seed)
    return ReluNetwork.from_layers([(rng.normal(size=(sizes[i + 1], sizes[i])),
                                     rng.normal(size=sizes[i + 1])) for i in range(len(sizes) - 1)])


def test_evaluation_is_relu_then_affine() -> None:
    net = _net()
    x = np.random.default_rng(1).normal(size=(7, 3))
    h = np.maximum(x @ net.weights[0].T + net.biases[0], 0)
    h = np.maximum(h @ net.weights[1].T + net.biases[1], 0)
    assert np.allclose(net(x), h @ net.weights[2].T + net.biases[2])
    assert net.hidden == (5, 4) and net.inputs == 3 and net.outputs == 2


def test_torch_round_trip_is_exact() -> None:
    torch = pytest.importorskip("torch")
    net = _net()
    module = net.to_torch()
    x = np.random.default_rng(2).normal(size=(5, 3))
    assert np.allclose(module(torch.from_numpy(x)).detach().numpy(), net(x), atol=1e-12)
    back = ReluNetwork.from_torch(module)
    assert all(np.array_equal(a, b) for a, b in zip(back.weights, net.weights, strict=True))


def test_onnx_round_trip_is_exact(tmp_path: Path) -> None:
    pytest.importorskip("onnx", reason="onnx not installed: pip install onnx")
    from nsverify.nn.onnx_io import export_onnx, import_onnx

    net = _net(3)
    export_onnx(net, tmp_path / "net.onnx")
    back = import_onnx(tmp_path / "net.onnx")
    assert all(np.array_equal(a, b) for a, b in zip(back.weights, net.weights, strict=True))
    assert all(np.array_equal(a, b) for a, b in zip(back.biases, net.biases, strict=True))
    (tmp_path / "junk.onnx").write_bytes(b"junk")
    with pytest.raises(LibraryError, match="cannot read the ONNX model"):
        import_onnx(tmp_path / "junk.onnx")


def test_library_round_trip(tmp_path: Path) -> None:
    task = load_task(ROOT / "specs" / "toy_t1.toml")
    pairs, nets = random_library(task.state_grid, task.controller_grid, (4, 3), seed=5)
    lib = save_library(tmp_path / "lib", task.state_grid, task.controller_grid, pairs, nets,
                       task.sha256)
    back = load_library(tmp_path / "lib", task.state_grid, task.controller_grid)
    assert back.sha256 == lib.sha256 and back.entries == pairs
    x = np.random.default_rng(0).normal(size=(4, 2))
    for i in range(len(back)):
        assert np.array_equal(back.network(i)(x), nets[i](x))
    manifest = json.loads((tmp_path / "lib" / "manifest.json").read_text())
    assert manifest["architecture"] == {"inputs": 2, "hidden": [4, 3], "outputs": 2}
    other = load_task(ROOT / "specs" / "integrator_n2.toml")
    with pytest.raises(LibraryError, match="differs from the spec's"):
        load_library(tmp_path / "lib", other.state_grid, other.controller_grid)


@pytest.mark.parametrize("folder", BAD, ids=[p.name for p in BAD])
def test_corrupt_libraries_are_rejected(folder: Path) -> None:
    expected = (folder / "expect.txt").read_text().strip()
    with pytest.raises(LibraryError) as info:
        load_library(folder)
    assert expected in info.value.message


def test_not_a_folder(tmp_path: Path) -> None:
    with pytest.raises(LibraryError, match="is not a folder"):
        load_library(tmp_path / "nothing")


def test_random_libraries_need_the_projection() -> None:
    """On the toy spec (a K' range centred on 0) the output layer used to be exactly 0, so
    every network was a constant and --project had nothing to do."""
    from nsverify.verify.certify import certify_entry

    task = load_task(ROOT / "specs" / "toy_t1.toml")
    pairs, nets = random_library(task.state_grid, task.controller_grid, (4,), seed=1)
    assert all(np.abs(net.weights[-1]).max() > 0 for net in nets)
    statuses = []
    for (q, p), net in zip(pairs, nets, strict=True):
        ql, qu = task.state_grid.cell_bounds(q)
        pl, pu = task.controller_grid.bounds(p)
        statuses.append(certify_entry(net, q, p, ql[0], qu[0], pl[0], pu[0], False)
                        .record["status"])
    assert "violates" in statuses and "certified" in statuses
