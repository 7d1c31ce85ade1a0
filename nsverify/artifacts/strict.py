"""Strict readers for the documents the trusted base reads: one meaning per byte string.

Python's ``json`` module accepts duplicate keys (the last one wins), ``NaN`` and
``Infinity``, and raises ``RecursionError`` on deeply nested input; ``tomllib`` accepts
``nan`` and ``inf``.  Two readers that resolve such input differently would see
different content under one hash, so every reader here refuses it:

* :func:`loads_json` rejects duplicate keys, ``NaN``/``Infinity``, nesting deeper
  than :data:`MAX_DEPTH` (checked before parsing, without recursion), integers of more
  than :data:`MAX_DIGITS` digits, and bytes that are not UTF-8;
* :func:`loads_toml` rejects ``nan``/``inf`` and nesting deeper than :data:`MAX_DEPTH`.

Both raise :class:`StrictError` (a ``ValueError``) whose message says what and where.

>>> loads_json(b'{"a": 1}')
{'a': 1}
>>> loads_json(b'{"a": 1, "a": 2}')
Traceback (most recent call last):
...
nsverify.artifacts.strict.StrictError: duplicate key 'a' in a JSON object
>>> loads_json(b'[NaN]')
Traceback (most recent call last):
...
nsverify.artifacts.strict.StrictError: NaN has no JSON spelling and is not accepted
"""

from __future__ import annotations

import json
import math
import tomllib
from typing import Any

import numpy as np

__all__ = ["MAX_DEPTH", "MAX_DIGITS", "StrictError", "loads_json", "loads_toml"]

MAX_DEPTH = 800  # below what json's recursive decoder survives; a split-tree proof nests
#                  at most two levels per hidden neuron
MAX_DIGITS = 4000


class StrictError(ValueError):
    """A document that a strict reader refuses; the message says why."""


def _pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out = dict(pairs)  # one C call; fewer keys than pairs means a key came twice
    if len(out) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise StrictError(f"duplicate key {key!r} in a JSON object")
            seen.add(key)
    return out


def _constant(name: str) -> Any:
    raise StrictError(f"{name} has no JSON spelling and is not accepted")


def _integer(text: str) -> int:
    if len(text.lstrip("-")) > MAX_DIGITS:
        raise StrictError(f"an integer of {len(text)} digits is longer than the "
                          f"{MAX_DIGITS} accepted")
    return int(text)


def _float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise StrictError(f"the number {text[:40]} overflows a float64")
    return value


_DELTA = np.zeros(256, dtype=np.int64)
_DELTA[[0x5B, 0x7B]], _DELTA[[0x5D, 0x7D]] = 1, -1  # [ { open, ] } close
_STRUCTURAL = np.zeros(256, dtype=bool)
_STRUCTURAL[[0x5B, 0x7B, 0x5D, 0x7D, 0x22, 0x5C]] = True  # brackets, quote, backslash
_CHUNK = 1 << 22


def _json_depth(data: bytes) -> int:
    """The deepest nesting of arrays/objects outside strings, in one linear vectorised
    pass over the structural characters (chunks of 4 MiB, so memory stays small): a
    quote counts unless an odd run of backslashes precedes it, a bracket counts where an
    even number of counted quotes precedes it, and the depth is the running sum over
    the counted brackets.  Exact for valid JSON; json.loads rejects the rest anyway."""
    best = depth = parity = carry = 0  # carry: backslashes ending the previous chunk
    for start in range(0, len(data), _CHUNK):
        arr = np.frombuffer(data, np.uint8, min(_CHUNK, len(data) - start), start)
        pos = np.flatnonzero(_STRUCTURAL[arr])
        if not len(pos):
            carry = 0
            continue
        chars = arr[pos]
        quotes = (chars == 0x22) & (_backslashes_before(arr, pos, carry) % 2 == 0)
        inside = (np.cumsum(quotes) + parity) % 2 == 1
        level = np.cumsum(np.where(inside, 0, _DELTA[chars])) + depth
        best, depth, parity = max(best, int(level.max())), int(level[-1]), int(inside[-1])
        carry = _trailing_backslashes(arr, carry)
    return best


def _backslashes_before(arr: np.ndarray, pos: np.ndarray, carry: int) -> np.ndarray:
    """For each position, the length of the run of backslashes just before it."""
    if carry == 0 and not (arr[pos] == 0x5C).any():
        return np.zeros(len(pos), dtype=np.int64)
    idx = np.arange(len(arr), dtype=np.int64)
    last = np.maximum.accumulate(np.where(arr != 0x5C, idx, -1 - carry))
    before = np.concatenate(([-1 - carry], last[:-1]))  # last non-backslash before i
    return (pos - 1 - before[pos])  # type: ignore[no-any-return]


def _trailing_backslashes(arr: np.ndarray, carry: int) -> int:
    tail = len(arr) - len(arr.tobytes().rstrip(b"\\"))
    return tail + carry if tail == len(arr) else tail


def loads_json(data: bytes) -> Any:
    """Parse JSON bytes strictly (see the module docstring)."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StrictError(f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    if _json_depth(data) > MAX_DEPTH:
        raise StrictError(f"nested deeper than {MAX_DEPTH} levels")
    try:
        return json.loads(text, object_pairs_hook=_pairs, parse_constant=_constant,
                          parse_int=_integer, parse_float=_float)
    except json.JSONDecodeError as exc:
        raise StrictError(f"not valid JSON: {exc}") from None
    except RecursionError:
        raise StrictError(f"nested deeper than {MAX_DEPTH} levels") from None


def _check_toml(value: Any, where: str, depth: int) -> None:
    if depth > MAX_DEPTH:
        raise StrictError(f"nested deeper than {MAX_DEPTH} levels")
    if isinstance(value, float) and not math.isfinite(value):
        raise StrictError(f"{where or 'a value'} is {value}, which is not a finite number")
    if isinstance(value, dict):
        for key, item in value.items():
            _check_toml(item, f"{where}.{key}" if where else key, depth + 1)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _check_toml(item, f"{where}[{i}]", depth + 1)


def loads_toml(data: bytes) -> dict[str, Any]:
    """Parse TOML bytes strictly (see the module docstring)."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StrictError(f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StrictError(f"not valid TOML: {exc}") from None
    except ValueError as exc:  # e.g. an integer of more than 4,300 digits
        raise StrictError(f"not usable TOML: {exc}") from None
    except RecursionError:
        raise StrictError(f"nested deeper than {MAX_DEPTH} levels") from None
    _check_toml(doc, "", 0)
    return doc
