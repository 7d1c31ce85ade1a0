"""Reading the three inputs of a check -- certificate, library, spec -- independently.

The checker parses what it needs itself (JSON, safetensors, TOML from the standard
library); it shares no loading code with the producer.  A file that cannot be read or
does not have the documented form is an :class:`InputProblem` (exit status 2).
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nsverify.artifacts import canonical_json

__all__ = ["Grid", "InputProblem", "LibraryData", "SpecData", "read_certificate",
           "read_library", "read_spec"]


class InputProblem(Exception):
    """An input file cannot be used at all (as opposed to a claim that fails)."""


@dataclass(frozen=True)
class Grid:
    """Per-axis edges ``lower + i * ((upper - lower) / cells)``, last edge ``upper``."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    cells: tuple[int, ...]

    def edges(self, d: int) -> list[float]:
        step = (self.upper[d] - self.lower[d]) / self.cells[d]
        out = [self.lower[d] + i * step for i in range(self.cells[d])]
        return [*out, self.upper[d]]

    @property
    def size(self) -> int:
        total = 1
        for c in self.cells:
            total *= c
        return total

    def box(self, index: int) -> tuple[list[float], list[float]]:
        """Lower and upper corner of cell ``index`` (row-major)."""
        lo, hi = [], []
        for d in reversed(range(len(self.cells))):
            index, i = divmod(index, self.cells[d])
            edges = self.edges(d)
            lo.append(edges[i])
            hi.append(edges[i + 1])
        return lo[::-1], hi[::-1]


@dataclass(frozen=True)
class LibraryData:
    manifest: dict[str, Any]
    sha256: str
    tensors: dict[str, np.ndarray]
    state_grid: Grid
    controller_grid: Grid  # flattened over the m x (n+1) parameters
    m: int
    n: int

    def layers(self, i: int) -> list[tuple[np.ndarray, np.ndarray]]:
        count = len(self.manifest["architecture"]["hidden"]) + 1
        return [(self.tensors[f"layers.{k}.weight"][i], self.tensors[f"layers.{k}.bias"][i])
                for k in range(count)]


@dataclass(frozen=True)
class SpecData:
    sha256: str
    raw: dict[str, Any]
    state_grid: Grid
    controller_grid: Grid
    formula: str
    propositions: dict[str, list[tuple[list[float], list[float]]]]


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputProblem(f"cannot read {path} as JSON: {exc}") from None


def read_certificate(path: Path) -> tuple[dict[str, Any], str]:
    """The certificate document and the sha256 of its bytes."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputProblem(f"cannot read the certificate {path}: {exc.strerror}") from None
    doc = _json(path)
    if not isinstance(doc, dict) or doc.get("format") != "nsverify-certificate/1":
        raise InputProblem(f"{path} is not an nsverify-certificate/1 document")
    for key in ("library_sha256", "spec_sha256", "entries"):
        if key not in doc:
            raise InputProblem(f"{path}: the key {key!r} is missing")
    if not isinstance(doc["entries"], list):
        raise InputProblem(f"{path}: entries must be a list")
    return doc, hashlib.sha256(data).hexdigest()


def _flat_grid(record: dict[str, Any], nested: bool) -> Grid:
    def flat(v: Any) -> tuple[Any, ...]:
        return tuple(x for row in v for x in row) if nested else tuple(v)

    return Grid(tuple(float(x) for x in flat(record["lower"])),
                tuple(float(x) for x in flat(record["upper"])),
                tuple(int(x) for x in flat(record["cells"])))


def read_library(folder: Path) -> LibraryData:
    from safetensors.numpy import load

    manifest = _json(folder / "manifest.json")
    try:
        weights = (folder / str(manifest["weights"])).read_bytes()
    except (OSError, KeyError, TypeError) as exc:
        raise InputProblem(f"cannot read the library weights in {folder}: {exc}") from None
    try:
        tensors = load(weights)
        state = _flat_grid(manifest["state_grid"], nested=False)
        ctrl = _flat_grid(manifest["controller_grid"], nested=True)
        m = len(manifest["controller_grid"]["lower"])
        n = len(manifest["state_grid"]["lower"])
    except Exception as exc:
        raise InputProblem(f"{folder}: not a readable library: {exc}") from None
    if hashlib.sha256(weights).hexdigest() != manifest.get("weights_sha256"):
        raise InputProblem(f"{folder}: the weights do not match the manifest's weights_sha256")
    sha = hashlib.sha256(canonical_json(manifest)).hexdigest()
    return LibraryData(manifest, sha, tensors, state, ctrl, m, n)


def read_spec(path: Path) -> SpecData:
    try:
        data = path.read_bytes()
        raw = tomllib.loads(data.decode("utf-8"))
        state = _flat_grid(raw["state_space"], nested=False)
        ctrl = _flat_grid(raw["controller_space"], nested=True)
        formula = str(raw["task"]["formula"])
        props = {str(name): [([float(v) for v in b["lower"]], [float(v) for v in b["upper"]])
                             for b in boxes] for name, boxes in raw["propositions"].items()}
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, KeyError, TypeError,
            ValueError) as exc:
        raise InputProblem(f"cannot read the spec {path}: {exc}") from None
    return SpecData(hashlib.sha256(data).hexdigest(), raw, state, ctrl, formula, props)
