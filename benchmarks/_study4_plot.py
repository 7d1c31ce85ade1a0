"""Study 4's figures: the PPO stand-in's learning curve and the runs on unseen workspaces
(drawn with the helpers ``nsverify simulate --plot`` uses), saved by the harness."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from _study4_env import Runs, Workspace
from _study4_ppo import PLATEAU_TOL, PLATEAU_WINDOW, RETURN_TOL, Curve
from harness import save_figure

from nsverify.report.plots import _figure, _run_legend, _runs, _workspace

DRAWN = 40  # runs drawn per panel
XLABEL = "PPO environment steps (millions; all training workspaces together)"


def learning_curve(curve: Curve, name: str, title: str) -> None:
    """Success (deterministic policy, per training workspace and pooled) and the mean
    training-episode return against environment steps."""
    plt = _figure()
    fig, (left, right) = plt.subplots(1, 2, figsize=(14, 4.6))
    steps = np.array([p.timesteps for p in curve.points]) / 1e6
    for ws in curve.points[0].success:
        left.plot(steps, [p.success[ws] for p in curve.points], lw=1, alpha=0.8,
                  label=f"{ws} (success)")
    left.plot(steps, [p.pooled for p in curve.points], color="black", lw=2.2,
              label="pooled success (mean of the 4)")
    left.plot(steps, [np.mean(list(p.collision.values())) for p in curve.points],
              color="tab:red", lw=1.6, ls="--", label="pooled collision rate")
    first = curve.plateau_at()
    if first is not None:
        left.axvline(steps[first], color="0.4", lw=1, ls=":",
                     label=f"plateau criterion first met: mean of {PLATEAU_WINDOW} "
                           f"checkpoints\nvs the {PLATEAU_WINDOW} before: success within "
                           f"{PLATEAU_TOL},\nreturn within {RETURN_TOL}")
    left.set_ylim(-0.02, 1.02)
    left.set_xlabel(XLABEL)
    left.set_ylabel(f"fraction of {curve.runs} runs per workspace")
    left.set_title("deterministic policy, the same start points and noise at every "
                   "checkpoint", fontsize=9)
    left.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    right.plot(steps[1:], [p.train_return for p in curve.points[1:]], color="tab:blue")
    right.set_xlabel(XLABEL)
    right.set_ylabel("mean episode return (reward units)")
    right.set_title(f"training episodes (stochastic policy) in each {curve.every:,}-step "
                    "interval", fontsize=9)
    for ax in (left, right):
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_figure(fig, name)
    plt.close(fig)


def trajectories(rows: Sequence[Sequence[tuple[Workspace, Runs, str]]], name: str,
                 title: str) -> None:
    """One row of workspace panels per method; runs coloured by outcome."""
    plt = _figure()
    cols = max(len(r) for r in rows)
    fig, axes = plt.subplots(len(rows), cols, figsize=(4.2 * cols + 2.4, 4.4 * len(rows)),
                             squeeze=False)
    for i, row in enumerate(rows):
        for j, ax in enumerate(axes[i]):
            if j >= len(row):
                ax.axis("off")
                continue
            ws, runs, heading = row[j]
            _panel(ax, ws, runs, heading)
    _run_legend(axes[0, -1])
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_figure(fig, name)
    plt.close(fig)


def _panel(ax: Any, ws: Workspace, runs: Runs, heading: str) -> None:
    _workspace(ax, ws.task)
    _runs(ax, ws.task, runs.trajectories, runs.success, DRAWN)
    ax.set_title(heading, fontsize=8)
