"""ONNX export and import of one network, following VNN-COMP conventions.

The graph has one input ``input`` of shape [1, n] (float64 here, to keep weights
exact), ``Gemm`` nodes with ``transB = 1`` (so initialisers hold W as [out, in], like
PyTorch), ``Relu`` between them, and one output ``output`` of shape [1, m].  Import
accepts exactly that structure (``Gemm`` or ``MatMul`` + ``Add``) and nothing else.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from nsverify.artifacts import write_atomic
from nsverify.errors import LibraryError
from nsverify.nn.network import ReluNetwork

__all__ = ["export_onnx", "import_onnx"]


def export_onnx(net: ReluNetwork, path: str | Path) -> None:
    """Write ``net`` as an ONNX model (atomically)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, inits, current = [], [], "input"
    for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        inits += [numpy_helper.from_array(w, f"W{i}"), numpy_helper.from_array(b, f"B{i}")]
        out = "output" if i == len(net.weights) - 1 else f"z{i}"
        nodes.append(helper.make_node("Gemm", [current, f"W{i}", f"B{i}"], [out], transB=1))
        if out != "output":
            nodes.append(helper.make_node("Relu", [out], [f"h{i}"]))
            current = f"h{i}"
    graph = helper.make_graph(
        nodes, "nsverify_relu_network",
        [helper.make_tensor_value_info("input", TensorProto.DOUBLE, [1, net.inputs])],
        [helper.make_tensor_value_info("output", TensorProto.DOUBLE, [1, net.outputs])],
        initializer=inits)
    model = helper.make_model(graph, producer_name="nsverify")
    onnx.checker.check_model(model)
    write_atomic(path, model.SerializeToString())


def _gemm(node: Any, init: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    attrs = {a.name: a for a in node.attribute}
    w = init[node.input[1]]
    trans_b = attrs["transB"].i if "transB" in attrs else 0
    if "transA" in attrs and attrs["transA"].i:
        raise LibraryError("ONNX Gemm with transA = 1 is not supported")
    for name in ("alpha", "beta"):
        if name in attrs and attrs[name].f != 1.0:
            raise LibraryError(f"ONNX Gemm with {name} != 1 is not supported")
    return (w if trans_b else w.T), init[node.input[2]].reshape(-1)


def import_onnx(path: str | Path) -> ReluNetwork:
    """Read a Gemm/MatMul+Add/Relu ONNX model back into a :class:`ReluNetwork`."""
    import onnx
    from onnx import numpy_helper

    try:
        model = onnx.load(str(path))
    except Exception as exc:
        raise LibraryError(f"cannot read the ONNX model {path}: {exc}") from None
    init = {t.name: numpy_helper.to_array(t).astype(np.float64) for t in model.graph.initializer}
    layers: list[tuple[np.ndarray, np.ndarray]] = []
    pending: np.ndarray | None = None
    for node in model.graph.node:
        if node.op_type == "Gemm":
            layers.append(_gemm(node, init))
        elif node.op_type == "MatMul":
            pending = init[node.input[1]].T
        elif node.op_type == "Add" and pending is not None:
            layers.append((pending, init[node.input[1]].reshape(-1)))
            pending = None
        elif node.op_type not in ("Relu", "Flatten", "Reshape"):
            raise LibraryError(f"{path}: ONNX operator {node.op_type!r} is not supported",
                               hint="only Gemm / MatMul+Add layers with Relu are accepted.")
    return ReluNetwork(tuple(w for w, _ in layers), tuple(b for _, b in layers))
