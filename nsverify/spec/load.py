"""Loading and validating TOML task specs.

Every problem is a :class:`~nsverify.errors.SpecError` whose message names the file, the
key (as a dotted path such as ``[state_space].cells[2]``) and the bad value.  The TOML
is read strictly (:mod:`nsverify.artifacts.strict`: no NaN or infinities, no nesting
deeper than 200 levels), and grids whose labelling could not fit in memory are refused
before any array is allocated (:mod:`nsverify.resources`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from nsverify import resources
from nsverify.artifacts import canonical_json, read_limited, sha256_hex
from nsverify.artifacts.strict import StrictError, loads_toml
from nsverify.errors import FormulaError, SpecError
from nsverify.geometry import Box, ControllerGrid, StateGrid, initial_cells, label_cells
from nsverify.geometry.labelling import did_you_mean, dual_labels
from nsverify.logic import ast, parse_cosafe
from nsverify.spec.model import BUILTIN_MODELS, Dynamics, GPConfig, Task, TrainingConfig

__all__ = ["SPEC_LIMIT", "load_task", "loads_task"]

SPEC_LIMIT = 1 << 26  # bytes (64 MiB): a spec is a few KiB of TOML

_TOP = {"name", "state_space", "controller_space", "dynamics", "propositions", "task"}
_BUILTIN_PARAMS = {"dubins": {"v", "dt"}, "integrator": {"B"}, "unicycle2d": {"dt"}}


_STEP_ULPS = 4  # a cell is wider than this many ulps of the axis magnitude (see axis)


class _Where:
    """The file being read, for messages."""

    def __init__(self, path: str) -> None:
        self.path = path

    def error(self, key: str, message: str, hint: str | None = None) -> SpecError:
        return SpecError(f"{self.path}: {key} {message}", hint=hint)

    def table(self, raw: Any, key: str, allowed: set[str], required: set[str]) -> dict[str, Any]:
        if not isinstance(raw, dict):
            raise self.error(key, f"must be a table, got {raw!r}")
        unknown = sorted(set(raw) - allowed)
        if unknown:
            guess = "".join(did_you_mean(str(u), allowed) for u in unknown)
            raise self.error(key, f"has unknown key(s) {unknown}{guess}",
                             hint=f"allowed keys: {', '.join(sorted(allowed))}.")
        missing = sorted(required - set(raw))
        if missing:
            raise self.error(key, f"is missing the key(s) {missing}")
        return raw

    def number(self, raw: Any, key: str) -> float:
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise self.error(key, f"must be a number, got {raw!r:.60}")
        try:
            value = float(raw)
        except OverflowError:
            raise self.error(key, f"= {str(raw)[:20]}... ({len(str(raw))} digits) does not fit "
                                  "a float64") from None
        if not math.isfinite(value):
            raise self.error(key, f"must be finite, got {raw!r}")
        return value

    def axis(self, key: str, d: int, lo: float, hi: float, cells: int) -> None:
        """An axis whose cells float64 can tell apart: a finite extent and strictly
        increasing float64 edges.  Each edge ``fl(lo + fl(i step))`` is within
        ``1.5 ulp(M)`` of ``lo + i step`` (M the largest of |lo|, |hi|, hi - lo), so a
        step above 4 ulp(M) keeps them apart; a smaller one could round two edges
        together, leaving a cell of width 0 that no point lies in."""
        step = (hi - lo) / cells
        if not math.isfinite(hi - lo) or not math.isfinite(step) or lo + step <= lo or \
                hi - step >= hi or not step > _STEP_ULPS * math.ulp(
                    max(abs(lo), abs(hi), hi - lo)):
            raise self.error(f"{key}[{d}]", f"= [{lo}, {hi}] in {cells} cells: the extent or "
                                            "the cell width is not a usable float64 (too wide, "
                                            "or cells narrower than float64 can separate)",
                             hint="rescale the axis or use fewer cells.")

    def integer(self, raw: Any, key: str, minimum: int) -> int:
        if type(raw) is not int:
            raise self.error(key, f"must be an integer, got {raw!r}")
        if raw < minimum:
            raise self.error(key, f"must be at least {minimum}, got {raw}")
        return raw

    def vector(self, raw: Any, key: str, length: int | None = None) -> tuple[float, ...]:
        if not isinstance(raw, list) or not raw:
            raise self.error(key, f"must be a non-empty list of numbers, got {raw!r}")
        if length is not None and len(raw) != length:
            raise self.error(key, f"must have {length} entries (one per state dimension), "
                                  f"got {len(raw)}: {raw!r}")
        return tuple(self.number(v, f"{key}[{i}]") for i, v in enumerate(raw))

    def matrix(self, raw: Any, key: str,
               shape: tuple[int, int] | None) -> tuple[tuple[float, ...], ...]:
        if not isinstance(raw, list) or not raw or not all(isinstance(r, list) for r in raw):
            raise self.error(key, f"must be a non-empty list of rows (lists), got {raw!r}")
        rows = tuple(self.vector(r, f"{key}[{i}]") for i, r in enumerate(raw))
        want = shape or (len(rows), len(rows[0]))
        if len(rows) != want[0] or any(len(r) != want[1] for r in rows):
            raise self.error(key, f"must be a {want[0]} x {want[1]} matrix, got rows of "
                                  f"lengths {[len(r) for r in rows]}")
        return rows

    def box(self, raw: Any, key: str, n: int) -> Box:
        t = self.table(raw, key, {"lower", "upper"}, {"lower", "upper"})
        lo = self.vector(t["lower"], f"{key}.lower", n)
        hi = self.vector(t["upper"], f"{key}.upper", n)
        for d, (a, b) in enumerate(zip(lo, hi, strict=True)):
            if a >= b:
                raise self.error(key, f"has lower[{d}] = {a} >= upper[{d}] = {b}",
                                 hint="every box needs lower < upper in each dimension.")
        return Box(lo, hi)


def _state_grid(w: _Where, raw: Any) -> StateGrid:
    key = "[state_space]"
    t = w.table(raw, key, {"lower", "upper", "cells", "periodic"}, {"lower", "upper", "cells"})
    lower = w.vector(t["lower"], f"{key}.lower")
    n = len(lower)
    upper = w.vector(t["upper"], f"{key}.upper", n)
    for d in range(n):
        if lower[d] >= upper[d]:
            raise w.error(f"{key}.lower[{d}]", f"= {lower[d]} is not below upper[{d}] = {upper[d]}")
    cells = t["cells"]
    if not isinstance(cells, list) or len(cells) != n:
        raise w.error(f"{key}.cells", f"must be a list of {n} positive integers, got {cells!r}")
    counts = tuple(w.integer(c, f"{key}.cells[{d}]", 1) for d, c in enumerate(cells))
    for d in range(n):
        w.axis(f"{key}.lower/upper", d, lower[d], upper[d], counts[d])
    periodic = t.get("periodic", [False] * n)
    if not isinstance(periodic, list) or len(periodic) != n or \
            not all(isinstance(p, bool) for p in periodic):
        raise w.error(f"{key}.periodic", f"must be a list of {n} booleans, got {periodic!r}")
    return StateGrid(lower, upper, counts, tuple(periodic))


def _controller_grid(w: _Where, raw: Any, n: int) -> ControllerGrid:
    key = "[controller_space]"
    t = w.table(raw, key, {"lower", "upper", "cells"}, {"lower", "upper", "cells"})
    lower = w.matrix(t["lower"], f"{key}.lower", None)
    shape = (len(lower), n + 1)
    if len(lower[0]) != n + 1:
        raise w.error(f"{key}.lower", f"rows must have n+1 = {n + 1} entries [K' | b'] for "
                                      f"a {n}-dimensional state, got {len(lower[0])}")
    upper = w.matrix(t["upper"], f"{key}.upper", shape)
    raw_cells = t["cells"]
    if not isinstance(raw_cells, list) or len(raw_cells) != shape[0] or not all(
            isinstance(r, list) and len(r) == shape[1] for r in raw_cells):
        raise w.error(f"{key}.cells", f"must be a {shape[0]} x {shape[1]} matrix of positive "
                                      f"integers, got {raw_cells!r}")
    cells = tuple(tuple(w.integer(c, f"{key}.cells[{i}][{j}]", 1) for j, c in enumerate(r))
                  for i, r in enumerate(raw_cells))
    for i in range(shape[0]):
        for j in range(shape[1]):
            if lower[i][j] >= upper[i][j]:
                raise w.error(f"{key}.lower[{i}][{j}]",
                              f"= {lower[i][j]} is not below upper[{i}][{j}] = {upper[i][j]}")
            w.axis(f"{key}.lower/upper[{i}]", j, lower[i][j], upper[i][j], cells[i][j])
    return ControllerGrid(lower, upper, cells)


def _params(w: _Where, model: str, raw: Any, n: int, m: int) -> tuple[tuple[str, Any], ...]:
    key = "[dynamics].params"
    if not isinstance(raw, dict):
        raise w.error(key, f"must be a table, got {raw!r}")
    if model in _BUILTIN_PARAMS:
        w.table(raw, key, _BUILTIN_PARAMS[model], set())
    out: list[tuple[str, Any]] = []
    for name, value in sorted(raw.items()):
        if model == "integrator" and name == "B":
            out.append((name, w.matrix(value, f"{key}.B", (n, m))))
        elif model in _BUILTIN_PARAMS:
            v = w.number(value, f"{key}.{name}")
            if v <= 0:
                raise w.error(f"{key}.{name}", f"must be positive, got {v}")
            out.append((name, v))
        else:
            out.append((name, value))
    return tuple(out)


def _dynamics(w: _Where, raw: Any, n: int, m: int, folder: Path,
              files: dict[str, str | None]) -> Dynamics:
    key = "[dynamics]"
    t = w.table(raw, key, {"model", "params", "noise_std", "gp"}, {"model", "noise_std"})
    model = t["model"]
    if not isinstance(model, str) or (model not in BUILTIN_MODELS and ":" not in model):
        raise w.error(f"{key}.model", f"= {model!r} is neither a built-in model nor "
                                      "'package.module:factory'",
                      hint=f"built-in models: {', '.join(BUILTIN_MODELS)}.")
    _check_model_shape(w, model, t.get("params", {}), n, m)
    params = _params(w, model, t.get("params", {}), n, m)
    noise = w.vector(t["noise_std"], f"{key}.noise_std", n)
    for d, s in enumerate(noise):
        if s <= 0:
            raise w.error(f"{key}.noise_std[{d}]", f"must be positive, got {s}")
    gp = _gp(w, t["gp"], n, m, folder, files.get("gp_data")) if "gp" in t else None
    return Dynamics(model, params, noise, gp, files.get("model_source"))


def _check_model_shape(w: _Where, model: str, params: Any, n: int, m: int) -> None:
    needs = {"dubins": (3, 1), "unicycle2d": (2, 2)}
    if model in needs and needs[model] != (n, m):
        raise w.error("[dynamics].model", f"= {model!r} needs a {needs[model][0]}-dimensional "
                                          f"state and {needs[model][1]} input(s), but the spec "
                                          f"has n = {n} and m = {m}")
    if model == "integrator" and "B" not in (params if isinstance(params, dict) else {}) \
            and m != n:
        raise w.error("[dynamics].params", f"has no B; the default B = I needs m = n, but "
                                           f"n = {n} and m = {m}",
                      hint="give B as an n x m matrix.")


def _gp(w: _Where, raw: Any, n: int, m: int, folder: Path, sha: str | None) -> GPConfig:
    key = "[dynamics.gp]"
    t = w.table(raw, key, {"data", "length_scale"}, {"data"})
    if not isinstance(t["data"], str):
        raise w.error(f"{key}.data", f"must be a path string, got {t['data']!r}")
    data = (folder / t["data"]).resolve()
    if not data.is_file():
        raise w.error(f"{key}.data", f"= {t['data']!r}: no such file ({data})")
    scale = t.get("length_scale")
    if scale is None:
        return GPConfig(data, None, sha)
    values = (w.number(scale, f"{key}.length_scale"),) if not isinstance(scale, list) else \
        w.vector(scale, f"{key}.length_scale", n + m)
    if any(v <= 0 for v in values):
        raise w.error(f"{key}.length_scale", f"must be positive, got {scale!r}")
    return GPConfig(data, values, sha)


def _probe_model(w: _Where, dynamics: Dynamics, grid: StateGrid, ctrl: ControllerGrid) -> None:
    """Load the model and evaluate it once, so that a broken user model fails here."""
    from nsverify.dynamics import build_model
    from nsverify.geometry import kappa

    try:
        model = build_model(dynamics, grid.n, ctrl.m)
        z = grid.center(0)
        model.f(z, kappa(z, ctrl.center(0)))
    except SpecError as err:
        raise SpecError(f"{w.path}: {err.message}", hint=err.hint) from None


def _propositions(w: _Where, raw: Any, n: int) -> tuple[tuple[str, tuple[Box, ...]], ...]:
    if not isinstance(raw, dict):
        raise w.error("[propositions]", f"must be a table, got {raw!r}")
    out = []
    for name, boxes in sorted(raw.items()):
        key = f"[propositions].{name}"
        if not (name and (name[0] == "_" or name[0].islower()) and
                all(c == "_" or c.isdigit() or (c.isascii() and c.islower()) for c in name)):
            raise w.error(key, "is not a valid proposition name",
                          hint="names match [a-z_][a-z0-9_]* (as in formulas).")
        if not isinstance(boxes, list) or not boxes:
            raise w.error(key, f"must be a non-empty list of boxes, got {boxes!r}")
        out.append((name, tuple(w.box(b, f"{key}[{i}]", n) for i, b in enumerate(boxes))))
    return tuple(out)


def _formula(w: _Where, raw: Any) -> tuple[str, ast.Formula]:
    if not isinstance(raw, str):
        raise w.error("[task].formula", f"must be a string, got {raw!r}")
    try:
        return raw, parse_cosafe(raw)
    except FormulaError as err:
        raise w.error("[task].formula", f"= {raw!r}: column {err.column}: {err.message}\n"
                                        f"{err.snippet}", hint=err.hint) from None


def _task_table(w: _Where, raw: Any, grid: StateGrid) -> dict[str, Any]:
    key = "[task]"
    t = w.table(raw, key, {"formula", "horizon", "initial", "probability"},
                {"formula", "horizon", "initial", "probability"})
    horizon = w.integer(t["horizon"], f"{key}.horizon", 1)
    p = w.number(t["probability"], f"{key}.probability")
    if not 0.0 <= p <= 1.0:
        raise w.error(f"{key}.probability", f"must lie in [0, 1], got {p}")
    if not isinstance(t["initial"], list) or not t["initial"]:
        raise w.error(f"{key}.initial", f"must be a non-empty list of boxes, got {t['initial']!r}")
    initial = tuple(w.box(b, f"{key}.initial[{i}]", grid.n) for i, b in enumerate(t["initial"]))
    for i, b in enumerate(initial):
        if not grid.box.contains_box(b):
            raise w.error(f"{key}.initial[{i}]",
                          f"= {list(b.lower)}..{list(b.upper)} is not inside "
                          f"X = {list(grid.lower)}..{list(grid.upper)}")
    return {"horizon": horizon, "probability": p, "initial": initial}


def loads_task(text: str, path: str = "<spec>", data: bytes | None = None) -> Task:
    """Load a task from TOML text; ``path`` names the file in messages."""
    w = _Where(path)
    raw = _toml(path, data if data is not None else text.encode("utf-8"))
    w.table(raw, "the spec", _TOP | {"training"}, _TOP)
    if not isinstance(raw["name"], str) or not raw["name"]:
        raise w.error("name", f"must be a non-empty string, got {raw['name']!r}")
    grid = _state_grid(w, raw["state_space"])
    controllers = _controller_grid(w, raw["controller_space"], grid.n)
    _check_memory(path, grid, controllers, raw["propositions"])
    folder = Path(path).parent if path != "<spec>" else Path.cwd()
    try:
        files = external_files(raw, folder)
    except SpecError as err:
        raise SpecError(f"{path}: [dynamics].model: cannot load the factory: {err.message}",
                        hint=err.hint) from None
    dynamics = _dynamics(w, raw["dynamics"], grid.n, controllers.m, folder, files)
    _probe_model(w, dynamics, grid, controllers)
    props = _propositions(w, raw["propositions"], grid.n)
    text_formula, formula = _formula(w, raw["task"].get("formula") if isinstance(
        raw["task"], dict) else None)
    task = _task_table(w, raw["task"], grid)
    labelling = label_cells(grid, dict(props), formula, where=path)
    dual = dual_labels(grid, dict(props), formula, where=path)
    x0, warnings = initial_cells(grid, task["initial"], where=path)
    warnings += _horizon_warning(path, formula, task["horizon"])
    warnings += _labelling_warnings(path, grid, dict(props), labelling)
    warnings += [f"{path}: [propositions].{name} is defined but the formula does not use it"
                 for name, _ in props if name not in ast.propositions(formula)]
    return Task(
        name=raw["name"], path=Path(path) if path != "<spec>" else None,
        sha256=task_identity(sha256_hex(data if data is not None else text.encode("utf-8")),
                             files),
        source_sha256=sha256_hex(data if data is not None else text.encode("utf-8")),
        state_grid=grid, controller_grid=controllers, dynamics=dynamics, propositions=props,
        formula=text_formula, horizon=task["horizon"], initial=task["initial"],
        probability=task["probability"], labelling=labelling, dual_labelling=dual,
        x0=np.asarray(x0),
        warnings=tuple(warnings),
        training=_training(w, raw.get("training", {}), grid, controllers),
    )


FILE_LIMIT = 1 << 30  # bytes of a file a spec names, read to hash it


def _file_sha256(path: Path) -> str | None:
    try:
        return sha256_hex(read_limited(path, FILE_LIMIT))
    except (OSError, ValueError):
        return None  # the loader reports a missing or unreadable file


def _model_module(model: Any) -> str | None:
    """The module name of a user model ``package.module:factory`` (None for a built-in)."""
    if not isinstance(model, str) or model in BUILTIN_MODELS or ":" not in model:
        return None
    return model.partition(":")[0]


def external_files(raw: Any, folder: Path) -> dict[str, str | None]:
    """The sha256 of every file besides itself whose bytes a spec's numbers depend on: the
    GP data (``gp_data``) and the source file of a user model's module
    (``model_source``, read through the module's loader; what that module imports is
    not covered).  None for GP data that cannot be read (the loader then reports it); a
    user model whose source cannot be read is a SpecError."""
    dynamics = raw.get("dynamics") if isinstance(raw, dict) else None
    if not isinstance(dynamics, dict):
        return {}
    files: dict[str, str | None] = {}
    gp = dynamics.get("gp")
    if isinstance(gp, dict) and isinstance(gp.get("data"), str):
        files["gp_data"] = _file_sha256((folder / gp["data"]).resolve())
    module = _model_module(dynamics.get("model"))
    if module:
        from nsverify.dynamics.source import read_module_source

        files["model_source"] = read_module_source(module).sha256  # else a SpecError
    return files


def task_identity(spec_sha256: str, files: dict[str, str | None]) -> str:
    """A task's identity (its ``sha256``, what plans, models and libraries record): the
    sha256 of the spec's bytes when it names no other file, else the sha256 of the
    canonical JSON ``{"spec": that, "files": {name: sha256}}`` (:func:`external_files`),
    so that changing the GP data or a user model's source changes the identity.

    >>> task_identity("ab" * 32, {}) == "ab" * 32
    True
    """
    if not files:
        return spec_sha256
    return sha256_hex(canonical_json({"spec": spec_sha256, "files": files}))


def _toml(path: str, data: bytes) -> dict[str, Any]:
    """The TOML document, read strictly; every refusal names the file."""
    hint = "a spec is a TOML file of the form of specs/*.toml (docs/spec.md)."
    try:
        return loads_toml(data)
    except StrictError as exc:
        raise SpecError(f"{path}: {exc}", hint=hint) from None
    except ValueError as exc:  # tomllib's own limits, e.g. integers of over 4300 digits
        reason = str(exc).split(";")[0]  # (drop Python's advice to raise the limit)
        raise SpecError(f"{path}: not a usable TOML document: {reason}", hint=hint) from None


def _check_memory(path: str, grid: StateGrid, ctrl: ControllerGrid, props: Any) -> None:
    count = len(props) if isinstance(props, dict) else 0
    need = resources.labelling_bytes(grid.cells, ctrl.flat_cells, count)
    resources.require(need, f"{path}: labelling the {math.prod(grid.cells):,} cells of "
                            f"[state_space].cells = {list(grid.cells)}",
                      hint="use fewer cells in [state_space].cells (or a machine with "
                           "more memory).", error=SpecError)


def _training(w: _Where, raw: Any, grid: StateGrid, ctrl: ControllerGrid) -> TrainingConfig:
    """The optional ``[training]`` table; a user cost is loaded and evaluated once here."""
    key = "[training]"
    t = w.table(raw, key, {"hidden", "episodes", "steps", "w1", "w2", "cost", "max_iter",
                           "seed", "episode"}, set())
    default = TrainingConfig()
    hidden = t.get("hidden", list(default.hidden))
    if not isinstance(hidden, list) or not hidden:
        raise w.error(f"{key}.hidden", f"must be a non-empty list of layer widths, got {hidden!r}")
    widths = tuple(w.integer(v, f"{key}.hidden[{i}]", 1) for i, v in enumerate(hidden))
    counts = {name: w.integer(t.get(name, getattr(default, name)), f"{key}.{name}", low)
              for name, low in (("episodes", 1), ("steps", 1), ("max_iter", 1), ("seed", 0))}
    if counts["episodes"] < counts["max_iter"]:
        raise w.error(f"{key}.episodes", f"= {counts['episodes']} is below max_iter = "
                                         f"{counts['max_iter']}",
                      hint="every PPO / projection round of Alg. 1 needs at least one episode.")
    weights = {name: w.number(t.get(name, getattr(default, name)), f"{key}.{name}")
               for name in ("w1", "w2")}
    for name, value in weights.items():
        if value < 0:
            raise w.error(f"{key}.{name}", f"must be non-negative, got {value}")
    cost = t.get("cost", default.cost)
    if not isinstance(cost, str):
        raise w.error(f"{key}.cost", f"must be a string, got {cost!r}")
    _probe_cost(w, cost, grid, ctrl)
    episode = t.get("episode", default.episode)
    if episode not in ("cell", "rollout"):
        raise w.error(f"{key}.episode", f"must be \"cell\" or \"rollout\", got {episode!r}",
                      hint='"cell": an episode ends when the state leaves the network\'s cell; '
                           '"rollout": `steps` steps of the closed loop (the paper\'s).')
    return TrainingConfig(widths, counts["episodes"], counts["steps"], weights["w1"],
                          weights["w2"], cost, counts["max_iter"], counts["seed"], episode)


def _probe_cost(w: _Where, cost: str, grid: StateGrid, ctrl: ControllerGrid) -> None:
    """Load the cost and evaluate it once, so that a broken user cost fails here."""
    from nsverify.geometry import kappa
    from nsverify.training.cost import build_cost

    try:
        z = grid.center(0)
        build_cost(cost)(z, kappa(z, ctrl.center(0)))
    except SpecError as err:
        raise SpecError(f"{w.path}: {err.message}", hint=err.hint) from None


def _outside_x(grid: StateGrid, box: Box) -> list[int]:
    """Axes on which ``box`` reaches beyond X."""
    return [d for d in range(grid.n)
            if box.lower[d] < grid.lower[d] or box.upper[d] > grid.upper[d]]


def _union_volume(grid: StateGrid, boxes: tuple[Box, ...]) -> float | None:
    """The volume of the union of ``boxes`` inside X, by coordinate compression (None if
    the arrangement is too large to cut, e.g. many boxes in many dimensions)."""
    clipped = [(np.maximum(b.lower, grid.lower), np.minimum(b.upper, grid.upper)) for b in boxes]
    clipped = [(lo, hi) for lo, hi in clipped if np.all(lo < hi)]
    if not clipped:
        return 0.0
    cuts = [np.unique([v for lo, hi in clipped for v in (lo[d], hi[d])]) for d in range(grid.n)]
    if math.prod(len(c) - 1 for c in cuts) > 200_000:
        return None
    mids = np.stack(np.meshgrid(*[(c[:-1] + c[1:]) / 2 for c in cuts], indexing="ij"), -1)
    sizes = np.prod(np.stack(np.meshgrid(*[np.diff(c) for c in cuts], indexing="ij"), -1), -1)
    covered = np.zeros(sizes.shape, dtype=bool)
    for lo, hi in clipped:
        covered |= np.all((mids >= lo) & (mids <= hi), axis=-1)
    return float(sizes[covered].sum())


def _labelling_warnings(path: str, grid: StateGrid, regions: dict[str, tuple[Box, ...]],
                        labelling: Any) -> list[str]:
    """Surprising labelling outcomes, each naming the proposition and the cell counts: a
    proposition that labels no cell, a region the sound labelling enlarges or shrinks by
    more than rounding (compared with its volume in cells), and boxes clipped by X."""
    polarity = dict(labelling.polarity)
    cell = float(np.prod(grid.widths))
    out = []
    for name, inside, meets in labelling.coverage:
        where = f"{path}: [propositions].{name} ({polarity[name]} polarity)"
        labelled = meets if polarity[name] == "negative" else inside
        volume = _union_volume(grid, regions[name])
        cells = None if volume is None else volume / cell
        if labelled == 0:
            out.append(f"{where} labels no cell: no cell lies wholly inside its boxes, so the "
                       "planner can never see it hold; enlarge the boxes or refine the grid")
        elif cells is not None and abs(labelled - cells) > 0.05 * cells + 0.5:
            change = "enlarges" if labelled > cells else "shrinks"
            out.append(f"{where}: its boxes cover about {cells:.1f} cells' volume; the sound "
                       f"labelling {change} it to {labelled} cells (negative: every cell that "
                       "meets a box, faces included; positive: only cells wholly inside)")
        for i, box in enumerate(regions[name]):
            if axes := _outside_x(grid, box):
                out.append(f"{where}: box {i} reaches outside X on axis {axes}; only its part "
                           "inside X is ever visited (clipped)")
    return out


def _horizon_warning(path: str, formula: ast.Formula, horizon: int) -> list[str]:
    d = ast.depth(formula)
    if math.isfinite(d) and horizon < d:
        return [f"{path}: [task].horizon = {horizon} is below the formula's depth {int(d)}; "
                "satisfaction within the horizon is stricter than the formula"]
    return []


def load_task(path: str | Path) -> Task:
    """Load and validate the task spec at ``path``."""
    p = Path(path)
    try:
        data = read_limited(p, SPEC_LIMIT)
    except OSError as exc:
        raise SpecError(f"cannot read the spec {p}: {exc.strerror}",
                        hint="check the path; specs are TOML files (see specs/).") from None
    except ValueError as exc:
        raise SpecError(f"cannot read the spec {p}: {exc}",
                        hint="a spec is a small TOML file (see specs/).") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SpecError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    return loads_task(text, str(p), data)
