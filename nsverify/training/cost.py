"""The state-action cost ``c(x, u)`` of the training reward (numpy only, no torch).

``"energy"`` is ``c(x, u) = ||u||²``.  A user cost ``"package.module:function"`` is called
as docs/spec.md says, ``c(x, u) -> float`` for one state ``x`` [n] and one input ``u`` [m];
a function with the attribute ``vectorized = True`` is instead called once per batch,
``c(X [k, n], U [k, m]) -> [k]``, which is much faster.  Either way the result here is a
batched function; a wrong shape or a non-finite value is a :class:`SpecError`.

>>> cost = build_cost("energy")
>>> cost(np.zeros((2, 3)), np.array([[1.0, 2.0], [0.0, -3.0]])).tolist()
[5.0, 9.0]
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

import numpy as np

from nsverify.errors import SpecError

__all__ = ["ENERGY", "CostFn", "build_cost"]

ENERGY = "energy"
CostFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _energy(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    return np.sum(np.square(u), axis=-1)  # type: ignore[no-any-return]


def _load(name: str) -> Callable[..., object]:
    module_name, _, attr = name.partition(":")
    if not module_name or not attr:
        raise SpecError(f"[training].cost = {name!r} is neither 'energy' nor "
                        "'package.module:function'")
    try:
        fn = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise SpecError(f"[training].cost = {name!r}: cannot load the function: {exc}",
                        hint="the module must be importable (on PYTHONPATH) and define "
                             "it.") from None
    if not callable(fn):
        raise SpecError(f"[training].cost = {name!r} is not callable")
    return fn  # type: ignore[no-any-return]


def _checked(name: str, fn: Callable[..., object]) -> CostFn:
    vectorized = bool(getattr(fn, "vectorized", False))

    def cost(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        try:
            raw = fn(x, u) if vectorized else [fn(xi, ui) for xi, ui in zip(x, u, strict=True)]
            out = np.asarray(raw, dtype=np.float64)
        except SpecError:
            raise
        except Exception as exc:  # the user's code: report whatever it raised
            raise SpecError(f"[training].cost = {name!r} raised {type(exc).__name__}: "
                            f"{exc}") from None
        if out.shape != (len(x),):
            raise SpecError(f"[training].cost = {name!r} returned shape {out.shape} for "
                            f"{len(x)} states (expected one number per state)",
                            hint="c(x, u) returns a float; with vectorized = True it takes "
                                 "[k, n] and [k, m] arrays and returns [k].")
        if not np.all(np.isfinite(out)):
            raise SpecError(f"[training].cost = {name!r} returned NaN or infinity")
        return out

    return cost


def build_cost(name: str) -> CostFn:
    """The batched cost ``c(X [k, n], U [k, m]) -> [k]`` named by ``[training].cost``."""
    if name == ENERGY:
        return _energy
    return _checked(name, _load(name))
