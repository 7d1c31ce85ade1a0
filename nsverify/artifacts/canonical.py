"""Canonical JSON (docs/formats.md) and sha256 helpers.

Canonical JSON is UTF-8 with sorted keys, no insignificant white space, floats in
Python's shortest round-trip form, and no NaN or infinity (they are rejected, since
they have no JSON spelling).  Rationals are written by the caller as "p/q" strings.

>>> canonical_json({"b": [1, 2.5], "a": "é"})
b'{"a":"\\xc3\\xa9","b":[1,2.5]}'
>>> sha256_hex(b"")[:16]
'e3b0c44298fc1c14'
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

__all__ = ["canonical_json", "sha256_hex"]


def canonical_json(value: Any) -> bytes:
    """The canonical JSON bytes of ``value`` (dicts, lists, str, int, float, bool, None)."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False)
    return text.encode("utf-8")


def sha256_hex(data: bytes) -> str:
    """The lower-case hex sha256 digest of ``data``."""
    return hashlib.sha256(data).hexdigest()
