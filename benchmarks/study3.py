"""Study 3 (the paper's Study#3): an obstacle is removed at runtime and the system re-plans.

* Before: specs/dubins.toml (walls [0,5]x[0,0.5] and [1,3.5]x[4.5,5], the middle obstacle
  [1,3.5]x[2,3]; "F[0,40] goal & G[0,40] !obs").  The shipped library
  specs/pretrained/dubins (Alg. 4 on dubins, dubins_c0, dubins_c1), certified here by
  ``check-library``; ``plan`` over the library's pairs, then ``simulate``.
* After: the same spec without the middle obstacle (the obstacle of ``obs`` that touches
  no side of the workspace), written to the temporary folder only.  ``plan --all-pairs``
  with the same library, then ``simulate --transfer`` (the pairs the new plan selects that
  the library lacks are trained, certified and verified at runtime, Alg. 5).
* Like for like (a table row, not drawn): the original spec through the "after" pipeline
  (``plan --all-pairs`` + ``simulate --transfer``), so that the obstacle is the only
  difference; the plain "before" plan strands the runs that reach a cell where the
  library has no network at all.
* Per workspace: the satisfaction rate with its 95% Clopper-Pearson interval, min V̂_0,
  and, over the runs that satisfy the task, the x-y path length and the steps until the
  run's first visit to the goal region (from the simulate command's own runs, kept as in
  study2.py).

Writes benchmarks/results/study3.md and benchmarks/results/study3.png.

Run:  python benchmarks/study3.py [--episodes 1000] [--workers 2] [--quick]
"""

from __future__ import annotations

import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's nsverify
sys.path.insert(0, str(Path(__file__).resolve().parent))  # harness, study2
from harness import RESULTS, emit
from study2 import (
    SPECS,
    box_text,
    certified_library,
    draw,
    first_goal_visit,
    path_lengths,
    rate,
    replay,
    run,
    say,
    simulate,
    study_arguments,
)

from nsverify.spec import Task, load_task

SPEC = SPECS / "dubins.toml"
OPEN = "dubins_open"
NEAR = 0.5  # m: "near the goal" = within one cell width of the goal box


def _middle(task: Task) -> Any:
    """The one obstacle box that touches no side of the workspace in x-y."""
    grid = task.state_grid
    inner = [b for b in task.regions()["obs"]
             if all(grid.lower[d] < b.lower[d] and b.upper[d] < grid.upper[d] for d in (0, 1))]
    if len(inner) != 1:
        raise SystemExit(f"{SPEC}: expected one middle obstacle, found {len(inner)}")
    return inner[0]


def _open_spec(work: Path, task: Task) -> tuple[Path, Any]:
    """specs/dubins.toml without its middle obstacle, as WORK/dubins_open.toml."""
    box = _middle(task)
    text = SPEC.read_text()
    needle = f"lower = [{box.lower[0]!r}, {box.lower[1]!r}, {box.lower[2]!r}]"
    lines = text.splitlines(keepends=True)
    hits = [i for i, line in enumerate(lines) if needle in line]
    if len(hits) != 1:
        raise SystemExit(f"{SPEC}: cannot find the line of the middle obstacle ({needle})")
    del lines[hits[0]]
    text = "".join(lines).replace(f'name = "{task.name}"', f'name = "{OPEN}"', 1)
    text = (f"# Study 3 (benchmarks/study3.py): {SPEC.name} with its middle obstacle "
            f"{box_text(box)} removed at runtime.\n") + text
    path = work / f"{OPEN}.toml"
    path.write_text(text)
    before, after = (tomllib.loads(t)["propositions"]["obs"] for t in
                     (SPEC.read_text(), text))
    opened = load_task(path)
    assert len(after) == len(before) - 1 and opened.warnings == () and opened.name == OPEN
    return path, box


def _through(sim: Any, first: np.ndarray, box: Any) -> np.ndarray:
    """[E]: runs with a point in the removed obstacle's x-y box before the goal."""
    xy = sim.trajectories[:, :, :2]
    inside = np.all((xy >= np.asarray(box.lower[:2])) & (xy <= np.asarray(box.upper[:2])),
                    axis=2)
    before = np.arange(xy.shape[1])[None, :] <= first[:, None]
    return (inside & before).any(axis=1)


def _near_goal(task: Task, sim: Any, reach: float) -> np.ndarray:
    """[E]: the step of each run's first point within ``reach`` m (x-y) of the goal box,
    -1 if none."""
    goal = task.regions()["goal"][0]
    xy = sim.trajectories[:, :, :2]
    gap = np.maximum(np.maximum(np.asarray(goal.lower[:2]) - xy, xy - np.asarray(goal.upper[:2])),
                     0.0)
    near = np.linalg.norm(gap, axis=2) <= reach  # NaN points compare False
    return np.where(near.any(axis=1), near.argmax(axis=1), -1)


def _stranded(kept: dict[str, Any]) -> int:
    """Failed runs that stopped in a live DFA state before step H because the plan (over
    the library's pairs) has no network in their cell (the library has none for it, so
    the DP gave it V̂ = 0)."""
    runtime, sim = kept["runtime"], kept["sim"]
    if runtime.transfer is not None:
        return 0  # every selected pair is transferred
    q, s, valid = replay(kept)
    last = valid.sum(axis=1) - 1  # runs are recorded without gaps
    rows = np.flatnonzero(~sim.success & (last < q.shape[1] - 1))
    k, qk, sk = last[rows], q[rows, last[rows]], s[rows, last[rows]]
    live = ~runtime.dead(sk) & ~runtime.accepting(sk)
    known = set(runtime.library.entries)
    missing = np.array([(a, b) not in known for a, b in
                        zip(qk.tolist(), runtime.plan.policy[k, qk, sk].tolist(), strict=True)],
                       dtype=bool)
    return int((live & missing).sum())


def _stats(task: Task, kept: dict[str, Any], box: Any) -> dict[str, Any]:
    sim = kept["sim"]
    first = first_goal_visit(task, sim)
    ok = sim.success
    assert (first[ok] >= 0).all(), "a satisfying run must visit the goal"
    lengths = path_lengths(sim, first)[ok]
    return {"first": first, "lengths": lengths, "steps": first[ok],
            "near": _near_goal(task, sim, NEAR)[ok], "through": _through(sim, first, box)[ok]}


def main() -> int:
    args = study_arguments(__doc__.splitlines()[0])
    episodes = 100 if args.quick else args.episodes
    original = load_task(SPEC)
    timings: dict[str, float] = {}
    rows, panels, stats = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        opened, box = _open_spec(work, original)
        say(f"runtime change: the middle obstacle {box_text(box)} is removed ({opened})")
        lib = certified_library(work, args.workers, timings)
        # (label, spec, plan --all-pairs + simulate --transfer?, drawn?)
        cases = [("before: dubins", SPEC, False, True),
                 ("before, like for like: dubins", SPEC, True, False),
                 (f"after: {OPEN}", opened, True, True)]
        for label, spec, all_pairs, drawn in cases:
            tag = f"{spec.stem}{' --all-pairs' if all_pairs else ''}"
            plan = work / f"{spec.stem}{'-all' if all_pairs else ''}.plan"
            run(["plan", str(spec), "--library", str(lib), "--certificate",
                 str(lib / "certificate.json"), "--key", str(work / "key"), "-o", str(plan),
                 "--workers", str(args.workers), *(["--all-pairs"] if all_pairs else [])],
                f"plan {tag}", timings)
            kept = simulate(plan, lib, spec, work, episodes, f"simulate {tag}", timings,
                            transfer_out=work / f"library-{plan.stem}" if all_pairs else None)
            if kept["code"] != 0:
                raise SystemExit(f"simulate {tag} exited {kept['code']}")
            task = kept["task"]
            st = _stats(task, kept, box)
            stats.append(st)
            summary = kept["summary"]
            session = kept["runtime"].transfer
            transferred = (f"{len(session.added)} ({len(session.failed)} failed, "
                           f"{session.seconds:.1f} s)" if session is not None else
                           "- (no transfer: plan over the library's pairs)")
            lengths, steps = st["lengths"], st["steps"]
            rows.append([label, "plan --all-pairs + simulate --transfer" if all_pairs else
                         "plan + simulate", f"{timings[f'plan {tag}']:.1f}",
                         f"{timings[f'simulate {tag}']:.1f}", transferred,
                         rate(summary["successes"], summary["runs"]),
                         str(_stranded(kept)),
                         f"{summary['value_min']:.4f}",
                         f"{lengths.mean():.2f} ({lengths.std():.2f})",
                         f"{steps.mean():.1f} ({steps.std():.1f})",
                         f"{st['near'].mean():.1f} ({st['near'].std():.1f})",
                         f"{int(st['through'].sum())}/{len(steps)}"])
            if drawn:
                panels.append((task, kept["sim"],
                               f"{label}: {summary['successes']}/{summary['runs']} runs "
                               f"satisfy\nsatisfying runs, mean: {lengths.mean():.2f} m and "
                               f"{steps.mean():.1f} steps to the goal,\n"
                               f"{st['near'].mean():.1f} steps to within {NEAR:g} m of it"))
            print(" | ".join(rows[-1]), flush=True)

    def removed(ax: Any, i: int) -> None:
        from matplotlib.patches import Rectangle

        if i == 1:
            ax.add_patch(Rectangle((box.lower[0], box.lower[1]), box.upper[0] - box.lower[0],
                                   box.upper[1] - box.lower[1], fill=False, ls="--", lw=1.2,
                                   edgecolor="0.35", zorder=1,
                                   label="obstacle removed at runtime"))

    draw(panels, RESULTS / "study3.png",
         f"Study 3: the middle obstacle {box_text(box)} removed at runtime, re-planned with "
         "the same library (missing networks transferred, Alg. 5), true kernel\n"
         "each run is drawn to its end: the goal must be reached and the obstacles avoided "
         "up to step 40, so runs go on after the goal", decorate=removed)
    before, like, after = (s["lengths"].mean() for s in stats)
    notes = [
        f"runtime change: {SPEC.name} with its middle obstacle {box_text(box)} (x-y, m) "
        f"removed ({OPEN}, written to the temporary folder only); same grids, dynamics, X0, "
        "formula and training settings",
        "library: the shipped specs/pretrained/dubins (5,168 networks, Alg. 4 on dubins, "
        "dubins_c0, dubins_c1), certified by check-library in "
        f"{timings['check-library (certify the shipped library)']:.0f} s in this run",
        "before: `plan` over the library's pairs (dubins is a training workspace) and "
        "`simulate`; after: `plan --all-pairs` and `simulate --transfer` "
        "(80 PPO episodes per missing network, projected, certified and verified by the "
        "trusted checker before it runs; the time in parentheses is RuntimeTransfer's: "
        "training + projection + certification + checker)",
        "plan s / simulate s: the whole CLI calls (simulate: plan checks, the runs, any "
        "transfer, writing the new library version and the summary; no plot)",
        f"satisfaction: {episodes} runs from uniform points of X0 on the true kernel, "
        "judged on the true labels; 95% Clopper-Pearson interval.  min V̂_0: the smallest "
        "planned value over the 8 initial cells (abstract model, not a guarantee)",
        "path to the goal: the sum of the Euclidean x-y step lengths (m) until the run's "
        "first visit to the goal region; steps: the moves until then (1 s each); both "
        "mean (sd) over the runs that satisfy the task only",
        f"steps to within {NEAR:g} m: the moves until the run's first point within "
        f"{NEAR:g} m (x-y) of the goal box, over the same runs: the plan maximises the "
        "probability of the whole formula over 40 steps and gains nothing by arriving "
        "early, so runs may wait near the goal (the car cannot stop: v = 0.3 m/s) before "
        "entering it, and this shows the shortcut better than the steps to the goal",
        "through the freed area: satisfying runs with a point inside the removed "
        "obstacle's x-y box before their first goal visit",
        f"after the change the mean path to the goal is {before - after:.2f} m shorter "
        f"than before ({before:.2f} m -> {after:.2f} m), {like - after:.2f} m shorter than "
        f"like for like ({like:.2f} m)",
        "before, like for like: the original spec through the same pipeline as after "
        "(plan --all-pairs + simulate --transfer), so that the change of the workspace is "
        "the only difference; not drawn",
        "failed: no network: failed runs that stopped before step 40 in a cell for which "
        "the library has no network at all, so the plan over the library's pairs has none "
        "(the DP gave the cell V̂ = 0; runs reach such cells through transitions Σ̂ drops); "
        "with plan --all-pairs + simulate --transfer the selected pair is trained there "
        "instead",
        "paper: Study#3 is a PiCar experiment (a striped obstacle removed after the first "
        "loop; 'found a better trajectory'); it reports no numbers to set beside these",
        *[f"time: {k}: {v:.1f} s" for k, v in timings.items()]]
    emit("study3", "Study 3: an obstacle removed at runtime, re-planning (Dubins)",
         ["workspace", "pipeline", "plan s", "simulate s", "networks transferred",
          "satisfaction [95% CP]", "failed: no network", "min V̂_0", "path to goal m, mean (sd)",
          "steps to goal, mean (sd)", f"steps to within {NEAR:g} m of it, mean (sd)",
          "through the freed area"], rows, notes, facts=_facts(rows, stats), repeats=1,
         threads=f"plan / simulate --workers {args.workers}; torch and BLAS defaults")
    return 0


def _facts(rows: list[list[str]], stats: list[dict[str, Any]]) -> dict[str, str]:
    """What README.md quotes: like for like (row 1) against after the change (row 2)."""
    like, after = stats[1], stats[2]
    return {"through": f"{int(after['through'].sum())} of {len(after['steps'])}",
            "path": f"{like['lengths'].mean():.2f} m to {after['lengths'].mean():.2f} m",
            "near": f"{like['near'].mean():.1f} to {after['near'].mean():.1f}",
            "satisfaction": rows[2][5].split("= ")[1],
            "like_for_like": rows[1][5].split("= ")[1],
            "stranded": f"{rows[0][6]} of the {_failed(rows[0][5])} failed runs"}


def _failed(rate_text: str) -> int:
    """The failed runs of a ``k/n = r [lo, hi]`` rate."""
    k, n = rate_text.split(" = ")[0].split("/")
    return int(n) - int(k)


if __name__ == "__main__":
    sys.exit(main())
