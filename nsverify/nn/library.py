"""Network libraries: a folder with ``manifest.json`` and ``weights.safetensors`` (DESIGN §5).

Entry ``i`` of ``manifest["entries"]`` is the local network NN_(q,P) whose layer ``l``
is ``layers.{l}.weight[i]`` / ``layers.{l}.bias[i]``.  The manifest records the sha256 of
the weights file, and the library's identity is the sha256 of the manifest's canonical
JSON, so one hash binds everything.  Loading verifies all of it and rejects, with a
:class:`~nsverify.errors.LibraryError`, anything inconsistent.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nsverify.artifacts import atomic_path, canonical_json, sha256_hex, write_atomic
from nsverify.errors import LibraryError
from nsverify.geometry import ControllerGrid, StateGrid
from nsverify.nn.network import ReluNetwork

__all__ = ["LIBRARY_FORMAT", "Library", "grids_record", "load_library", "random_library",
           "save_library"]

LIBRARY_FORMAT = "nsverify-library/1"
WEIGHTS = "weights.safetensors"


@dataclass(frozen=True, eq=False)
class Library:
    """A verified-on-load library: its manifest and stacked layer tensors."""

    manifest: dict[str, Any]
    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]

    @property
    def entries(self) -> list[tuple[int, int]]:
        return [(int(e["q"]), int(e["P"])) for e in self.manifest["entries"]]

    @property
    def sha256(self) -> str:
        return sha256_hex(canonical_json(self.manifest))

    def __len__(self) -> int:
        return len(self.manifest["entries"])

    def network(self, i: int) -> ReluNetwork:
        return ReluNetwork(tuple(w[i] for w in self.weights), tuple(b[i] for b in self.biases))

    def index(self) -> dict[tuple[int, int], int]:
        return {entry: i for i, entry in enumerate(self.entries)}


def grids_record(state: StateGrid, ctrl: ControllerGrid) -> dict[str, Any]:
    return {
        "state_grid": {"lower": list(state.lower), "upper": list(state.upper),
                       "cells": list(state.cells), "periodic": list(state.periodic)},
        "controller_grid": {"lower": [list(r) for r in ctrl.lower],
                            "upper": [list(r) for r in ctrl.upper],
                            "cells": [list(r) for r in ctrl.cells]},
    }


def save_library(folder: str | Path, state: StateGrid, ctrl: ControllerGrid,
                 entries: Sequence[tuple[int, int]], networks: Sequence[ReluNetwork],
                 spec_sha256: str | None = None) -> Library:
    """Write a library folder (weights first, then the manifest, each atomically)."""
    from safetensors.numpy import save_file

    if not networks or len(entries) != len(networks):
        raise LibraryError("a library needs one network per entry and at least one entry")
    first = networks[0]
    if any(n.hidden != first.hidden or n.inputs != first.inputs or n.outputs != first.outputs
           for n in networks):
        raise LibraryError("all networks of a library must share one architecture")
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    tensors = {}
    for layer in range(len(first.weights)):
        tensors[f"layers.{layer}.weight"] = np.stack([n.weights[layer] for n in networks])
        tensors[f"layers.{layer}.bias"] = np.stack([n.biases[layer] for n in networks])
    with atomic_path(out / WEIGHTS) as tmp:
        save_file(tensors, str(tmp))
        digest = sha256_hex(tmp.read_bytes())
    manifest = {
        "format": LIBRARY_FORMAT, "spec_sha256": spec_sha256, **grids_record(state, ctrl),
        "architecture": {"inputs": first.inputs, "hidden": list(first.hidden),
                         "outputs": first.outputs},
        "entries": [{"q": int(q), "P": int(p)} for q, p in entries],
        "weights": WEIGHTS, "weights_sha256": digest,
    }
    write_atomic(out / "manifest.json", json.dumps(manifest, indent=1, sort_keys=True).encode())
    return load_library(out)


def _read_manifest(folder: Path) -> dict[str, Any]:
    path = folder / "manifest.json"
    try:
        manifest = json.loads(path.read_text("utf-8"))
    except FileNotFoundError:
        raise LibraryError(f"{folder} is not a library: {path.name} is missing",
                           hint="a library folder holds manifest.json and "
                                "weights.safetensors.") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LibraryError(f"{path}: cannot read it as JSON: {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != LIBRARY_FORMAT:
        raise LibraryError(f"{path}: format is not {LIBRARY_FORMAT!r}")
    for key in ("state_grid", "controller_grid", "architecture", "entries", "weights",
                "weights_sha256"):
        if key not in manifest:
            raise LibraryError(f"{path}: the key {key!r} is missing")
    return manifest


def _read_tensors(folder: Path, manifest: dict[str, Any]) -> dict[str, np.ndarray]:
    from safetensors.numpy import load

    name = manifest["weights"]
    if not isinstance(name, str) or Path(name).name != name:
        raise LibraryError(f"{folder}: weights must name a file inside the folder, got {name!r}")
    path = folder / name
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LibraryError(f"{path}: cannot read the weights: {exc.strerror}") from None
    if sha256_hex(data) != manifest["weights_sha256"]:
        raise LibraryError(f"{path}: sha256 {sha256_hex(data)} does not match the manifest's "
                           f"{manifest['weights_sha256']}",
                           hint="the weights were changed after the manifest was written.")
    try:
        return load(data)
    except Exception as exc:
        raise LibraryError(f"{path}: not a valid safetensors file: {exc}") from None


def _check_shapes(folder: Path, manifest: dict[str, Any],
                  tensors: dict[str, np.ndarray]) -> tuple[tuple[np.ndarray, ...], ...]:
    arch = manifest["architecture"]
    sizes = [arch["inputs"], *arch["hidden"], arch["outputs"]]
    count = len(manifest["entries"])
    weights, biases = [], []
    for layer in range(len(sizes) - 1):
        for kind, shape in (("weight", (count, sizes[layer + 1], sizes[layer])),
                            ("bias", (count, sizes[layer + 1]))):
            key = f"layers.{layer}.{kind}"
            arr = tensors.get(key)
            if arr is None or arr.shape != shape or arr.dtype != np.float64:
                got = None if arr is None else f"{arr.dtype}{list(arr.shape)}"
                raise LibraryError(f"{folder}: tensor {key} should be float64{list(shape)} "
                                   f"(manifest architecture and entries), got {got}")
            if not np.all(np.isfinite(arr)):
                bad = int(np.argwhere(~np.isfinite(arr))[0][0])
                raise LibraryError(f"{folder}: tensor {key} has NaN or infinite values "
                                   f"(entry {bad})")
            (weights if kind == "weight" else biases).append(arr)
    if extra := sorted(set(tensors) - {f"layers.{i}.{k}" for i in range(len(sizes) - 1)
                                       for k in ("weight", "bias")}):
        raise LibraryError(f"{folder}: unexpected tensors {extra}")
    return tuple(weights), tuple(biases)


def _check_entries(folder: Path, manifest: dict[str, Any]) -> None:
    state, ctrl = manifest["state_grid"], manifest["controller_grid"]
    n_cells = int(np.prod(state["cells"]))
    n_parts = int(np.prod([c for row in ctrl["cells"] for c in row]))
    seen: set[tuple[int, int]] = set()
    for i, e in enumerate(manifest["entries"]):
        if not isinstance(e, dict) or type(e.get("q")) is not int or type(e.get("P")) is not int:
            raise LibraryError(f"{folder}: entry {i} must be {{'q': int, 'P': int}}, got {e!r}")
        q, p = e["q"], e["P"]
        if not (0 <= q < n_cells and 0 <= p < n_parts):
            raise LibraryError(f"{folder}: entry {i} (q={q}, P={p}) is outside the grids "
                               f"({n_cells} cells, {n_parts} partitions)")
        if (q, p) in seen:
            raise LibraryError(f"{folder}: entry {i} duplicates (q={q}, P={p})")
        seen.add((q, p))


def load_library(folder: str | Path, state: StateGrid | None = None,
                 ctrl: ControllerGrid | None = None) -> Library:
    """Load and verify a library; with grids given, require the library to use them."""
    path = Path(folder)
    if not path.is_dir():
        raise LibraryError(f"{path} is not a folder", hint="pass the library folder.")
    manifest = _read_manifest(path)
    _check_entries(path, manifest)
    weights, biases = _check_shapes(path, manifest, _read_tensors(path, manifest))
    if state is not None and ctrl is not None:
        expected = grids_record(state, ctrl)
        for key in ("state_grid", "controller_grid"):
            if manifest[key] != expected[key]:
                raise LibraryError(f"{path}: the library's {key} {manifest[key]} differs from "
                                   f"the spec's {expected[key]}",
                                   hint="use a library built for this spec's grids.")
    return Library(manifest, weights, biases)


def random_library(state: StateGrid, ctrl: ControllerGrid, hidden: Sequence[int] = (6,),
                   entries: Sequence[tuple[int, int]] | None = None, seed: int = 0,
                   output_scale: float = 0.5) -> tuple[list[tuple[int, int]], list[ReluNetwork]]:
    """Random networks for tests and benchmarks, one per entry (default: all (q, P)).

    Hidden layers get He-style weights with biases that put hyperplanes through the
    cell; the output layer is random around the partition's centre, so most networks
    violate their partition and some do not.
    """
    rng = np.random.default_rng(seed)
    pairs = list(entries) if entries is not None else [
        (q, p) for q in range(state.n_cells) for p in range(ctrl.n_partitions)]
    sizes = [state.n, *hidden, ctrl.m]
    nets = []
    for q, p in pairs:
        center = state.center(q)[0]
        layers = []
        for i in range(len(sizes) - 1):
            w = rng.normal(0, np.sqrt(2 / sizes[i]), (sizes[i + 1], sizes[i]))
            b = -w @ center + rng.normal(0, 0.3, sizes[i + 1]) if i == 0 else \
                rng.normal(0, 0.3, sizes[i + 1])
            layers.append((w, b))
        k = ctrl.center(p)[0]
        w_out = rng.normal(0, output_scale, (ctrl.m, sizes[-2])) * np.abs(k[:, :-1]).mean()
        layers[-1] = (w_out, k[:, -1] - w_out @ np.zeros(sizes[-2]))
        nets.append(ReluNetwork.from_layers(layers))
    return pairs, nets
