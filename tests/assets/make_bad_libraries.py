"""Regenerate the corrupt-library corpus: python tests/assets/make_bad_libraries.py

Each folder holds one defect and an ``expect.txt`` with a fragment of the message that
``load_library`` must give for it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
from safetensors.numpy import save_file

from nsverify.artifacts import sha256_hex
from nsverify.nn import random_library, save_library
from nsverify.spec import load_task

HERE = Path(__file__).parent / "bad_libraries"
SPEC = Path(__file__).resolve().parents[2] / "specs" / "toy_t1.toml"


def _base(name: str) -> Path:
    task = load_task(SPEC)
    pairs, nets = random_library(task.state_grid, task.controller_grid, (3,), seed=1)
    folder = HERE / name
    shutil.rmtree(folder, ignore_errors=True)
    save_library(folder, task.state_grid, task.controller_grid, pairs, nets, task.sha256)
    return folder


def _rewrite_manifest(folder: Path, change) -> None:  # type: ignore[no-untyped-def]
    manifest = json.loads((folder / "manifest.json").read_text())
    change(manifest)
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True))


def _rewrite_weights(folder: Path, change) -> None:  # type: ignore[no-untyped-def]
    from safetensors.numpy import load_file

    tensors = load_file(str(folder / "weights.safetensors"))
    change(tensors)
    save_file(tensors, str(folder / "weights.safetensors"))
    digest = sha256_hex((folder / "weights.safetensors").read_bytes())
    _rewrite_manifest(folder, lambda m: m.update(weights_sha256=digest))


def main() -> None:
    cases = {}
    f = _base("missing_manifest")
    (f / "manifest.json").unlink()
    cases[f] = "manifest.json is missing"
    f = _base("missing_weights")
    (f / "weights.safetensors").unlink()
    cases[f] = "cannot read the weights"
    f = _base("hash_mismatch")
    data = bytearray((f / "weights.safetensors").read_bytes())
    data[-1] ^= 1
    (f / "weights.safetensors").write_bytes(bytes(data))
    cases[f] = "does not match the manifest's"
    f = _base("shape_mismatch")
    _rewrite_manifest(f, lambda m: m["architecture"].update(hidden=[4]))
    cases[f] = "tensor layers.0.weight should be float64[12, 4, 2]"
    f = _base("nan_weights")
    _rewrite_weights(f, lambda t: t["layers.1.weight"].__setitem__((5, 0, 1), np.nan))
    cases[f] = "tensor layers.1.weight has NaN or infinite values (entry 5)"
    f = _base("entry_outside")
    _rewrite_manifest(f, lambda m: m["entries"][3].update(q=6))
    cases[f] = "entry 3 (q=6, P=1) is outside the grids (6 cells, 2 partitions)"
    f = _base("duplicate_entries")
    _rewrite_manifest(f, lambda m: m["entries"][4].update(q=0, P=0))
    cases[f] = "entry 4 duplicates (q=0, P=0)"
    f = _base("bad_json")
    (f / "manifest.json").write_text("{not json")
    cases[f] = "cannot read it as JSON"
    f = _base("wrong_format")
    _rewrite_manifest(f, lambda m: m.update(format="other/1"))
    cases[f] = "format is not 'nsverify-library/1'"
    f = _base("float32_weights")
    _rewrite_weights(
        f, lambda t: t.update({"layers.0.bias": t["layers.0.bias"].astype(np.float32)}))
    cases[f] = "tensor layers.0.bias should be float64[12, 3]"
    f = _base("extra_tensor")
    _rewrite_weights(f, lambda t: t.update({"layers.9.weight": np.zeros((12, 1, 1))}))
    cases[f] = "unexpected tensors ['layers.9.weight']"
    for folder, text in cases.items():
        (folder / "expect.txt").write_text(text + "\n")


if __name__ == "__main__":
    main()
