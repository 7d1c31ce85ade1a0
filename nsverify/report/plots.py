"""Workspace and value-function pictures (matplotlib with the Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nsverify.artifacts import atomic_path
from nsverify.spec import Task

__all__ = ["plot_trajectories", "plot_values"]


def _figure():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _workspace(ax, task: Task) -> None:  # type: ignore[no-untyped-def]
    from matplotlib.patches import Rectangle

    grid = task.state_grid
    for x in grid.edges[0]:
        ax.axvline(x, color="0.85", lw=0.5, zorder=0)
    if grid.n > 1:
        for y in grid.edges[1]:
            ax.axhline(y, color="0.85", lw=0.5, zorder=0)
    polarity = dict(task.labelling.polarity)
    for name, boxes in task.propositions:
        color = "tab:green" if polarity.get(name) == "positive" else "tab:blue"
        for i, box in enumerate(boxes):
            height = box.upper[1] - box.lower[1] if grid.n > 1 else 0.1
            ax.add_patch(Rectangle((box.lower[0], box.lower[1] if grid.n > 1 else 0),
                                   box.upper[0] - box.lower[0], height, color=color, alpha=0.35,
                                   label=name if i == 0 else None, zorder=1))
    ax.set_xlim(grid.lower[0], grid.upper[0])
    if grid.n > 1:
        ax.set_ylim(grid.lower[1], grid.upper[1])
    ax.set_aspect("equal")


def _break_wraps(task: Task, pts: np.ndarray) -> np.ndarray:
    """Insert a gap where a run wraps around a periodic axis (no line across X)."""
    grid = task.state_grid
    span = np.asarray(grid.upper) - np.asarray(grid.lower)
    jumps = np.any((np.abs(np.diff(pts, axis=0)) > span / 2) & np.asarray(grid.periodic), axis=1)
    for i in np.flatnonzero(jumps)[::-1]:
        pts = np.insert(pts, i + 1, np.nan, axis=0)
    return pts


def plot_trajectories(task: Task, trajectories: np.ndarray, success: np.ndarray,
                      path: str | Path, title: str, limit: int = 60) -> None:
    """Workspace (goal green, obstacles blue, grid) with sampled runs by outcome."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(6, 6))
    _workspace(ax, task)
    for traj, ok in list(zip(trajectories, success, strict=True))[:limit]:
        pts = _break_wraps(task, traj[~np.isnan(traj[:, 0])])
        ys = pts[:, 1] if task.n > 1 else np.zeros(len(pts))
        ax.plot(pts[:, 0], ys, color="tab:green" if ok else "tab:red", lw=0.8, alpha=0.7)
        ax.plot(pts[:1, 0], ys[:1], "k.", ms=3)
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper left", fontsize=7)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


def plot_values(task: Task, values_at_start: np.ndarray, path: str | Path) -> None:
    """V̂_0(q, δ(s0, L̂(q))) over the first two axes (max over the others)."""
    plt = _figure()
    grid = task.state_grid
    shape = grid.cells
    v = values_at_start.reshape(shape)
    while v.ndim > 2:
        v = v.max(axis=-1)
    if v.ndim == 1:
        v = v[:, None]
    fig, ax = plt.subplots(figsize=(6, 5))
    extent = (grid.lower[0], grid.upper[0], grid.lower[1] if grid.n > 1 else 0,
              grid.upper[1] if grid.n > 1 else 1)
    image = ax.imshow(v.T, origin="lower", extent=extent, vmin=0, vmax=1, cmap="viridis")
    fig.colorbar(image, ax=ax, label="V̂_0 (max over other axes)")
    ax.set_title(f"planned satisfaction probability, {task.name}", fontsize=9)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)
