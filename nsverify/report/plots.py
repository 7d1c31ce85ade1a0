"""Workspace and value-function pictures (matplotlib with the Agg backend).

Every figure names its axes with units, has a legend, gives each proposition its own
colour (obstacle-like, negative-only propositions hatched), and is saved tight.  For a
3-D state space the value picture has one panel per cell of the third axis (for the
Dubins car, one per heading slice), never a maximum that would hide bad headings; for
more axes each panel shows the *minimum* over the remaining ones, and says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from nsverify.artifacts import atomic_path
from nsverify.spec import Task

__all__ = ["axis_labels", "plot_trajectories", "plot_values"]

_UNITS = {"dubins": ("x [m]", "y [m]", "θ [rad]"), "unicycle2d": ("x [m]", "y [m]")}


def axis_labels(task: Task) -> tuple[str, ...]:
    """Axis names with units for the built-in models, ``x_d`` (state units) otherwise."""
    named = _UNITS.get(task.dynamics.model)
    if named is not None and len(named) == task.n:
        return named
    return tuple(f"x_{d} (state units)" for d in range(task.n))


def _figure() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | Path) -> None:
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
    plt.close(fig)


def _colours(task: Task) -> dict[str, Any]:
    import matplotlib

    palette = matplotlib.colormaps["tab10"]
    names = [name for name, _ in task.propositions]
    return {name: palette(i % 10) for i, name in enumerate(names)}


def _workspace(ax: Any, task: Task) -> None:
    """The grid (light lines) and every proposition's boxes, projected on axes 0-1."""
    from matplotlib.patches import Rectangle

    grid = task.state_grid
    for x in grid.edges[0]:
        ax.axvline(x, color="0.88", lw=0.5, zorder=0)
    if grid.n > 1:
        for y in grid.edges[1]:
            ax.axhline(y, color="0.88", lw=0.5, zorder=0)
    polarity = dict(task.labelling.polarity)
    for name, boxes in task.propositions:
        colour = _colours(task)[name]
        kind = polarity.get(name, "unused")
        for i, box in enumerate(boxes):
            y0, height = (box.lower[1], box.upper[1] - box.lower[1]) if grid.n > 1 else (0, 1)
            ax.add_patch(Rectangle((box.lower[0], y0), box.upper[0] - box.lower[0], height,
                                   facecolor=colour, alpha=0.35, edgecolor=colour,
                                   hatch="//" if kind == "negative" else None,
                                   label=f"{name} ({kind})" if i == 0 else None, zorder=1))
    labels = axis_labels(task)
    ax.set_xlim(grid.lower[0], grid.upper[0])
    ax.set_xlabel(labels[0])
    if grid.n > 1:
        ax.set_ylim(grid.lower[1], grid.upper[1])
        ax.set_ylabel(labels[1])
        ax.set_aspect("equal")
    else:
        ax.set_ylim(0, 1)
        ax.set_yticks([])


def _break_wraps(task: Task, pts: np.ndarray) -> np.ndarray:
    """Insert a gap where a run wraps around a periodic axis that is drawn (axes 0-1; a
    heading wrapping from 2π to 0 moves no point of the picture)."""
    grid = task.state_grid
    span = np.asarray(grid.upper) - np.asarray(grid.lower)
    drawn = np.asarray(grid.periodic) & (np.arange(grid.n) < 2)
    jumps = np.any((np.abs(np.diff(pts, axis=0)) > span / 2) & drawn, axis=1)
    for i in np.flatnonzero(jumps)[::-1]:
        pts = np.insert(pts, i + 1, np.nan, axis=0)
    return pts


def _runs(ax: Any, task: Task, trajectories: np.ndarray, success: np.ndarray,
          limit: int) -> None:
    for traj, ok in list(zip(trajectories, success, strict=True))[:limit]:
        pts = _break_wraps(task, traj[~np.isnan(traj[:, 0])])
        ys = pts[:, 1] if task.n > 1 else np.linspace(0.2, 0.8, len(pts))
        colour = "tab:green" if ok else "tab:red"
        ax.plot(pts[:, 0], ys, color=colour, lw=0.8, alpha=0.6, zorder=2)
        ax.plot(pts[:1, 0], ys[:1], "o", color="black", ms=3, zorder=3)
        last = np.flatnonzero(~np.isnan(pts[:, 0]))[-1]
        ax.plot(pts[last, 0], ys[last], "*" if ok else "x", color=colour, ms=6, zorder=3)
        first = _first_goal(task, traj)
        if ok and first is not None and task.n > 1:
            ax.plot(first[0], first[1], "D", color="tab:blue", ms=4, zorder=4)


def _first_goal(task: Task, traj: np.ndarray) -> np.ndarray | None:
    """The first visited point inside a region of a proposition the formula uses
    positively (a goal), or None."""
    goals = [n for n, kind in task.labelling.polarity if kind != "negative"]
    points = traj[~np.isnan(traj[:, 0])]
    regions = task.regions()
    inside = np.zeros(len(points), dtype=bool)
    for name in goals:
        for box in regions[name]:
            inside |= box.contains_points(points)
    hits = np.flatnonzero(inside)
    return points[hits[0]] if len(hits) else None


def _run_legend(ax: Any, goals: bool = True) -> None:
    from matplotlib.lines import Line2D

    handles, _ = ax.get_legend_handles_labels()
    handles += [Line2D([], [], color="tab:green", lw=1, label="run satisfies the task"),
                Line2D([], [], color="tab:red", lw=1, label="run fails"),
                Line2D([], [], marker="o", color="black", lw=0, ms=4, label="start")]
    if goals:
        handles.append(Line2D([], [], marker="D", color="tab:blue", lw=0, ms=4,
                              label="satisfying run: first visit of a\nregion the formula "
                                    "uses positively"))
    handles += [
                Line2D([], [], marker="*", color="tab:green", lw=0, ms=7,
                       label="end (satisfied): the task's\nautomaton accepted at this step"),
                Line2D([], [], marker="x", color="tab:red", lw=0, ms=6,
                       label="end (failed): the run stopped\nor its horizon ended")]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7,
              frameon=False)


def plot_trajectories(task: Task, trajectories: np.ndarray, success: np.ndarray,
                      path: str | Path, title: str, limit: int = 60) -> None:
    """Workspace with the first ``limit`` runs (axes 0-1), coloured by outcome."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(7, 5.5) if task.n > 1 else (8, 2.5))
    _workspace(ax, task)
    _runs(ax, task, trajectories, success, limit)
    ax.set_title(f"{title}\n(first {min(limit, len(success))} of {len(success)} runs shown)",
                 fontsize=9)
    _run_legend(ax, task.n > 1)
    _save(fig, path)


def _panels(task: Task, values: np.ndarray) -> tuple[list[np.ndarray], list[str]]:
    """2-D slices [cells0, cells1] of V̂ and their titles."""
    grid = task.state_grid
    v = values.reshape(grid.cells)
    if grid.n == 1:
        return [v[:, None]], [""]
    if grid.n == 2:
        return [v], [""]
    label = axis_labels(task)[2]
    edges = grid.edges[2]
    rest = tuple(range(3, grid.n))
    slices = [v[:, :, k].min(axis=tuple(a - 1 for a in rest)) if rest else v[:, :, k]
              for k in range(grid.cells[2])]
    titles = [f"{label.split(' ')[0]} ∈ [{edges[k]:.3g}, {edges[k + 1]:.3g})"
              for k in range(grid.cells[2])]
    return slices, titles


def plot_values(task: Task, values_at_start: np.ndarray, path: str | Path) -> None:
    """V̂_0(q, δ(s0, L̂(q))) per cell: one panel per cell of the third axis, if any."""
    plt = _figure()
    grid = task.state_grid
    slices, titles = _panels(task, values_at_start)
    cols = min(len(slices), 4)
    rows = -(-len(slices) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols + 1.2, 3.0 * rows + 0.6),
                             squeeze=False, sharex=True, sharey=True)
    extent = (grid.lower[0], grid.upper[0], grid.lower[1] if grid.n > 1 else 0,
              grid.upper[1] if grid.n > 1 else 1)
    labels = axis_labels(task)
    image = None
    starts = grid.center(task.x0)
    layer = grid.unravel(task.x0)[:, 2] if grid.n > 2 else np.zeros(len(task.x0), dtype=int)
    for k, (ax, v, title) in enumerate(zip(axes.flat, slices, titles, strict=False)):
        image = ax.imshow(v.T, origin="lower", extent=extent, vmin=0, vmax=1, cmap="viridis",
                          aspect="equal" if grid.n > 1 else "auto")
        ax.set_title(title, fontsize=8)
        ax.set_xlabel(labels[0], fontsize=8)
        ax.set_ylabel(labels[1] if grid.n > 1 else "", fontsize=8)
        here = starts[layer == k]
        if grid.n > 1 and len(here):
            ax.plot(here[:, 0], here[:, 1], "+", color="white", ms=6, mew=1.5,
                    label="initial cells (X0)")
            ax.legend(loc="lower right", fontsize=6, framealpha=0.6)
    for ax in list(axes.flat)[len(slices):]:
        ax.set_visible(False)
    rest = ", ".join(label.split(" ")[0] for label in labels[3:])
    extra = f"\n(each panel: the minimum over {rest})" if grid.n > 3 else ""
    fig.suptitle(f"planned satisfaction V̂_0 per cell, {task.name}{extra}", fontsize=10)
    fig.colorbar(image, ax=list(axes.flat), label="V̂_0 (abstract model, not a guarantee)",
                 shrink=0.8)
    _save(fig, path)
