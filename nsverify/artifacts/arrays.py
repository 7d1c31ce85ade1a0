"""Arrays inside canonical JSON: dtype, shape, base64 of little-endian C-order bytes,
and the sha256 of those bytes (docs/formats.md).

>>> import numpy as np
>>> record = encode_array(np.array([[1, -1]], dtype=np.int32))
>>> record["dtype"], record["shape"], record["data"]
('<i4', [1, 2], 'AQAAAP////8=')
>>> decode_array(record, "policy").tolist()
[[1, -1]]
"""

from __future__ import annotations

import base64
import binascii
from typing import Any

import numpy as np

from nsverify.artifacts.canonical import sha256_hex
from nsverify.errors import PlanError

__all__ = ["decode_array", "encode_array"]

_DTYPES = {"<i4", "<f8", "<i8"}


def encode_array(array: np.ndarray) -> dict[str, Any]:
    little = np.ascontiguousarray(array, dtype=array.dtype.newbyteorder("<"))
    data = little.tobytes(order="C")
    return {"dtype": little.dtype.str, "shape": list(little.shape),
            "data": base64.b64encode(data).decode("ascii"), "sha256": sha256_hex(data)}


def decode_array(record: Any, name: str) -> np.ndarray:
    """Decode and hash-check one array; a mismatch is a PlanError naming the array."""
    if not isinstance(record, dict) or set(record) != {"dtype", "shape", "data", "sha256"}:
        raise PlanError(f"array check failed: {name} is not a {{dtype, shape, data, sha256}} "
                        "record")
    if record["dtype"] not in _DTYPES:
        raise PlanError(f"array check failed: {name} has unsupported dtype {record['dtype']!r}")
    try:
        data = base64.b64decode(record["data"], validate=True)
    except (binascii.Error, TypeError, ValueError):
        raise PlanError(f"array check failed: {name} data is not base64") from None
    if sha256_hex(data) != record["sha256"]:
        raise PlanError(f"hash check failed: the bytes of {name} do not match its sha256")
    dtype = np.dtype(record["dtype"])
    shape = tuple(int(v) for v in record["shape"])
    if int(np.prod(shape)) * dtype.itemsize != len(data):
        raise PlanError(f"array check failed: {name} has {len(data)} bytes for shape {shape}")
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()
