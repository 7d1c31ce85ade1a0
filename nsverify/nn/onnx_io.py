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


def _gemm(node: Any, init: dict[str, np.ndarray], where: str) -> tuple[np.ndarray, np.ndarray]:
    attrs = {a.name: a for a in node.attribute}
    if len(node.input) != 3 or node.input[1] not in init or node.input[2] not in init:
        raise LibraryError(f"{where}: Gemm node {node.name!r} needs constant weight and bias "
                           "initialisers")
    w = init[node.input[1]]
    trans_b = attrs["transB"].i if "transB" in attrs else 0
    if "transA" in attrs and attrs["transA"].i:
        raise LibraryError(f"{where}: ONNX Gemm with transA = 1 is not supported")
    for name in ("alpha", "beta"):
        if name in attrs and attrs[name].f != 1.0:
            raise LibraryError(f"{where}: ONNX Gemm with {name} != 1 is not supported")
    return (w if trans_b else w.T), init[node.input[2]].reshape(-1)


class _Chain:
    """Walks the graph as a chain input -> (linear, Relu)* -> linear -> output; after a
    linear layer (``relu_ok``) only a Relu or the end may follow, so two linear layers never
    meet without the ReLU the network semantics puts between them."""

    def __init__(self, where: str, first: str) -> None:
        self.where, self.current, self.relu_ok = where, first, False
        self.layers: list[tuple[np.ndarray, np.ndarray]] = []
        self.pending: tuple[np.ndarray, str] | None = None

    def consume(self, node: Any, name: str) -> None:
        if name != self.current:
            raise LibraryError(f"{self.where}: node {node.name or node.op_type!r} reads "
                               f"{name!r}, not the previous output {self.current!r}: only a "
                               "chain of Gemm / MatMul+Add and Relu layers is accepted")
        self.current = node.output[0]

    def step(self, node: Any, init: dict[str, np.ndarray]) -> None:
        kind = node.op_type
        if kind in ("Gemm", "MatMul") and self.pending is None and not self.relu_ok:
            self.consume(node, node.input[0])
            if kind == "Gemm":
                self.layers.append(_gemm(node, init, self.where))
                self.relu_ok = True
            elif node.input[1] in init:
                self.pending = (init[node.input[1]].T, node.output[0])
            else:
                raise LibraryError(f"{self.where}: MatMul needs a constant weight initialiser")
        elif kind == "Add" and self.pending is not None:
            bias = next((i for i in node.input if i in init), None)
            if bias is None or self.pending[1] not in node.input:
                raise LibraryError(f"{self.where}: Add must add a constant bias to the MatMul")
            self.consume(node, self.pending[1])
            self.layers.append((self.pending[0], init[bias].reshape(-1)))
            self.pending, self.relu_ok = None, True
        elif kind == "Relu" and self.relu_ok and self.pending is None:
            self.consume(node, node.input[0])
            self.relu_ok = False
        elif kind in ("Flatten", "Reshape") and not self.layers and self.pending is None:
            self.consume(node, node.input[0])
        else:
            raise LibraryError(f"{self.where}: ONNX operator {kind!r} is not supported here",
                               hint="only Gemm / MatMul+Add layers with Relu between them "
                                    "are accepted (VNN-COMP conventions).")


def import_onnx(path: str | Path) -> ReluNetwork:
    """Read a Gemm/MatMul+Add/Relu ONNX chain back into a :class:`ReluNetwork` (float32
    weights are widened exactly to float64; the float64 network is what is certified)."""
    import onnx
    from onnx import numpy_helper

    try:
        model = onnx.load(str(path))
    except Exception as exc:
        raise LibraryError(f"cannot read the ONNX model {path}: {exc}") from None
    graph = model.graph
    init = {t.name: numpy_helper.to_array(t).astype(np.float64) for t in graph.initializer}
    inputs = [i.name for i in graph.input if i.name not in init]
    if len(inputs) != 1 or len(graph.output) != 1:
        raise LibraryError(f"{path}: the model must have one input and one output, it has "
                           f"{len(inputs)} and {len(graph.output)}")
    chain = _Chain(str(path), inputs[0])
    for node in graph.node:
        chain.step(node, init)
    if chain.pending is not None or not chain.layers or not chain.relu_ok or \
            chain.current != graph.output[0].name:
        raise LibraryError(f"{path}: the graph does not end with a linear layer producing "
                           f"its output {graph.output[0].name!r}")
    try:
        return ReluNetwork(tuple(w for w, _ in chain.layers), tuple(b for _, b in chain.layers))
    except ValueError as exc:
        raise LibraryError(f"{path}: the layers do not fit together: {exc}") from None
