"""DP planner benchmark (issues 6, 15): nsverify vs Storm 2.0 on the same product, H = 20.

Every row of the paper's Table I (Dubins, 1000/2197/4096 cells x 100/324/900 partitions) and
Table II (integrator chains n = 2..10, 100 partitions) is planned with a reach-avoid
DFA (``!obs U goal``: one live state) and a sequencing DFA (``F(a & F(b & F(c & F d)))``:
four live states).  Each case runs in its own process (its peak memory is its own):

* ours: ``dp_plan`` (threads: the CPUs this process may use), median of ``--repeats``;
  ns/nnz/step is seconds / H / (nnz x live DFA states), the work the DP really does.
* Storm: the *fair* product -- DFA states that cannot reach acceptance are absorbing,
  like accepting ones -- built through stormpy's sparse-matrix builder (so every row can
  be compared; building is not timed), ``Pmax=? [F<=20 "accept"]``, median of the same
  number of runs of ``model_checking`` (one thread; Storm's sparse engine has no other).
* values: max |V̂_0 - Storm| over all product states.
* memory: ours = the CSR matrix + the DP's peak working memory; Storm = its product
  model + the peak of model checking (RSS high-water marks, reset with
  /proc/self/clear_refs).  Storm is skipped, with a note, where its model would not fit
  in the memory available.

The paper's "Assign Controller Partitions" column is printed for scale (their machine).

Run:  python benchmarks/dp.py [--quick] [--repeats 3]
      python benchmarks/dp.py --alg6 [--quick]   (Table II with Alg. 6, I = 25)
"""

from __future__ import annotations

import argparse
import gc
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from abstraction import LARGEST, TABLE1, dubins_spec
from harness import emit, load, median_time, ratio

from nsverify.geometry import Box, label_cells
from nsverify.logic import compile_dfa, parse_cosafe
from nsverify.spec import load_task, loads_task

ROOT = Path(__file__).resolve().parents[1]
PAPER = {("dubins", 1000, 100): 21.8, ("dubins", 1000, 324): 69.8,
         ("dubins", 1000, 900): 193.2, ("dubins", 2197, 100): 74.2,
         ("dubins", 2197, 324): 227.5, ("dubins", 2197, 900): 673.45,
         ("dubins", 4096, 100): 383.8, ("dubins", 4096, 324): 1210.64,
         ("dubins", 4096, 900): 3444.43,
         ("integrator", 2, 100): 1.8, ("integrator", 4, 100): 10.4,
         ("integrator", 6, 100): 62.9, ("integrator", 8, 100): 158.4,
         ("integrator", 10, 100): 441.7}
H = 20
FORMULAS = (("reach-avoid", "!obs U goal"), ("sequence", "F(a & F(b & F(c & F d)))"))
CASES = TABLE1 + [("integrator", n, 100) for n in (2, 4, 6, 8, 10)]


def regions(task) -> dict[str, list[Box]]:  # type: ignore[no-untyped-def]
    """Regions aligned with whole cells: goal/b = last cell of axis 0, obs = its middle
    cell, a = its first cell, c/d = first/last cell of axis 1."""
    grid = task.state_grid

    def slab(axis: int, cell: int) -> Box:
        low, high = list(grid.lower), list(grid.upper)
        low[axis], high[axis] = grid.edges[axis][cell], grid.edges[axis][cell + 1]
        return Box(tuple(low), tuple(high))

    c0, c1 = grid.cells[0], grid.cells[1]
    return {"goal": [slab(0, c0 - 1)], "obs": [slab(0, c0 // 2)], "a": [slab(0, 0)],
            "b": [slab(0, c0 - 1)], "c": [slab(1, 0)], "d": [slab(1, c1 - 1)]}


def _status(key: str) -> int:
    """A VmRSS / VmHWM figure of this process, in bytes."""
    with open("/proc/self/status") as handle:
        for line in handle:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    return 0


def _reset_peak() -> None:
    gc.collect()
    try:
        with open("/proc/self/clear_refs", "w") as handle:
            handle.write("5")  # resets VmHWM to the current RSS
    except OSError:
        pass


def _available() -> int:
    with open("/proc/meminfo") as handle:
        for line in handle:
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    return 0


def storm_product(mdp, dfa, labels, chunk: int = 1_000_000):  # type: ignore[no-untyped-def]
    """The fair product Σ̂ ⊗ A_φ as a stormpy sparse MDP, through the sparse-matrix builder.

    State ``q·Z + s`` (plus ``fail``, which collects the lost mass); a live product state
    has one action per partition, an accepting or dead one (its DFA state cannot reach
    acceptance) a single self-loop; label ``accept`` on the accepting states."""
    from stormpy.developer.storage import _storage as storage

    from nsverify.planning.dp import live_states
    from nsverify.planning.product import label_successors

    n, m, z = mdp.n_cells, mdp.n_partitions, dfa.n_states
    succ = label_successors(dfa, labels)
    accepting = np.zeros(z, dtype=bool)
    accepting[list(dfa.accepting)] = True
    live = live_states(dfa)
    fail = n * z
    indptr, indices, data = mdp.matrix.indptr, mdp.matrix.indices.astype(np.int64), \
        mdp.matrix.data
    counts = np.diff(indptr)
    lost = 1.0 - np.bincount(np.repeat(np.arange(n * m), counts), weights=data,
                             minlength=n * m)
    has_lost = lost > 0
    builder = storage._SparseMatrixBuilder_Double(0, fail + 1, 0, False, True, 0)
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    groups: list[int] = []
    pending, row = 0, 0

    def flush() -> None:
        nonlocal parts, groups, pending
        if parts:
            r, c, v = (np.concatenate(x) for x in zip(*parts, strict=True))
            builder.add_next_values(r.tolist(), c.tolist(), v.tolist(), groups)
        parts, groups, pending = [], [], 0

    for q in range(n):
        rows = slice(q * m, (q + 1) * m)
        lo, hi = indptr[q * m], indptr[(q + 1) * m]
        k = counts[rows] + has_lost[rows]
        ends = np.cumsum(k)
        fail_at = (ends - 1)[has_lost[rows]]
        keep = np.ones(int(ends[-1]) if len(ends) else 0, dtype=bool)
        keep[fail_at] = False
        for s in range(z):
            groups.append(row)
            if not live[s]:
                parts.append((np.array([row]), np.array([q * z + s]), np.array([1.0])))
                row += 1
                continue
            c = np.empty(len(keep), dtype=np.int64)
            v = np.empty(len(keep))
            c[keep] = indices[lo:hi] * z + succ[s, indices[lo:hi]]
            v[keep] = data[lo:hi]
            c[fail_at], v[fail_at] = fail, lost[rows][has_lost[rows]]
            parts.append((np.repeat(np.arange(row, row + m), k), c, v))
            row += m
            pending += len(c)
        if pending > chunk:
            flush()
    groups.append(row)
    parts.append((np.array([row]), np.array([fail]), np.array([1.0])))
    flush()
    matrix = builder.build(row + 1, fail + 1, fail + 1)
    labeling = storage.StateLabeling(fail + 1)
    labeling.add_label("accept")
    labeling.set_states("accept", storage.BitVector(
        fail + 1, [q * z + s for q in range(n) for s in sorted(dfa.accepting)]))
    components = storage._SparseModelComponents_Double(transition_matrix=matrix,
                                                         state_labeling=labeling)
    return storage._SparseMdp_Double(components)


def storm_values(model, n: int, z: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    import stormpy

    prop = stormpy.parse_properties(f'Pmax=? [F<={H} "accept"]')[0]
    result = stormpy.model_checking(model, prop, only_initial_states=False)
    return np.array(result.get_value_vector(), dtype=np.float64)[: n * z].reshape(n, z)


def _storm_entries(mdp, live: int, z: int) -> int:  # type: ignore[no-untyped-def]
    return (mdp.nnz + mdp.n_cells * mdp.n_partitions) * live + mdp.n_cells * z


def run_case(kind: str, size: int, parts: int, repeats: int) -> list[dict[str, object]]:
    """Both DFAs on one symbolic model: ours, then Storm, side by side."""
    from nsverify.abstraction import build_mdp
    from nsverify.planning import dp_plan
    from nsverify.planning.dp import _threads, live_states

    task = loads_task(dubins_spec(round(size ** (1 / 3)), parts)) if kind == "dubins" else \
        load_task(ROOT / "specs" / f"integrator_n{size}.toml")
    mdp = build_mdp(task)
    matrix_bytes = mdp.matrix.data.nbytes + mdp.matrix.indices.nbytes + \
        mdp.matrix.indptr.nbytes
    out = []
    for name, formula in FORMULAS:
        lab = label_cells(task.state_grid, regions(task), parse_cosafe(formula))
        dfa = compile_dfa(formula, list(lab.letters))
        live = int(live_states(dfa).sum())
        row: dict[str, object] = {"kind": kind, "size": size, "parts": parts, "dfa": name,
                                  "z": dfa.n_states, "live": live, "nnz": mdp.nnz,
                                  "threads": _threads(None, mdp.nnz * live),
                                  "load_before": load()}
        _reset_peak()
        before = _status("VmRSS")
        ours, result = median_time(lambda d=dfa, lab=lab: dp_plan(mdp, d, lab.cell_letter, H),
                                   repeats)
        row.update(ours=ours, ours_mb=(matrix_bytes + _status("VmHWM") - before) / 2**20)
        entries = _storm_entries(mdp, live, dfa.n_states)
        need, have = entries * 16 * 1.5, _available()
        try:
            import stormpy  # noqa: F401
        except ImportError:
            row["storm_note"] = "stormpy not installed (pip install stormpy==2.0.0)"
        else:
            if need > 0.8 * have:
                row["storm_note"] = (f"Storm skipped: its model (~{need / 2**30:.1f} GiB) "
                                     f"would not fit in the {have / 2**30:.1f} GiB available")
            else:
                _reset_peak()
                before = _status("VmRSS")
                start = time.perf_counter()
                model = storm_product(mdp, dfa, lab.cell_letter)
                row["storm_build"] = time.perf_counter() - start
                _reset_peak()
                storm, theirs = median_time(
                    lambda mo=model, d=dfa: storm_values(mo, mdp.n_cells, d.n_states), repeats)
                row.update(storm=storm, storm_mb=(_status("VmHWM") - before) / 2**20,
                           diff=float(np.max(np.abs(result.values - theirs))))
                del model
        row["load_after"] = load()
        out.append(row)
    return out


def run_alg6_case(n: int) -> dict[str, object]:
    """Table II with I = 25 (issue 12): the DP over the Alg. 6 model of integrator_n{n}
    and over its full model, with the spec's own task and with ``!obs U goal``."""
    from _alg6 import selection

    from nsverify.abstraction import build_mdp
    from nsverify.planning import dp_plan, task_dfa

    task, parts, _ = selection(n)
    out: dict[str, object] = {"cells": task.state_grid.n_cells}
    reach = label_cells(task.state_grid, regions(task), parse_cosafe(FORMULAS[0][1]))
    tasks = {"spec": (task_dfa(task), task.labelling.cell_letter, task.horizon),
             "reach": (compile_dfa(FORMULAS[0][1], list(reach.letters)), reach.cell_letter, H)}
    for name, rows in (("alg6", parts), ("full", None)):
        mdp = build_mdp(task, partitions=rows)
        for key, (dfa, labels, horizon) in tasks.items():
            start = time.perf_counter()
            dp_plan(mdp, dfa, labels, horizon)
            out[f"{name}_{key}"] = time.perf_counter() - start
            out[f"z_{key}"] = dfa.n_states
        if rows is not None:  # the dense step over every row (unbuilt rows are empty)
            dfa, labels, horizon = tasks["spec"]
            start = time.perf_counter()
            dp_plan(mdp, dfa, labels, horizon, compact=False)
            out["alg6_dense"] = time.perf_counter() - start
        del mdp
    return out


def alg6_table(quick: bool) -> int:
    """Print and write benchmarks/results/dp_alg6.md (one process per case)."""
    from _alg6 import NEAREST, PAPER, SIZES, imitation_network

    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    rows = []
    for n in [s for s in SIZES if not (quick and s == 10)]:
        imitation_network(n)  # made (untimed) and cached before the timed process
        proc = subprocess.run([sys.executable, __file__, "--alg6-case", str(n)],
                              capture_output=True, text=True, check=True)
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        paper = PAPER[n][2]
        rows.append([f"n={n}", f"{r['cells']:,}", f"{r['z_spec']}", f"{r['alg6_spec']:.2f}",
                     f"{r['alg6_dense']:.2f}", f"{r['full_spec']:.2f}",
                     ratio(min(r["alg6_spec"], r["alg6_dense"]), r["full_spec"]),
                     f"{r['z_reach']}", f"{r['alg6_reach']:.3f}", f"{r['full_reach']:.3f}",
                     f"{paper}", ratio(min(r["alg6_spec"], r["alg6_dense"]), paper, 4),
                     ratio(r["alg6_reach"], paper, 4)])
    emit("dp_alg6", f"Table II, Alg. 6 with I = {NEAREST}: DP time (assign controller "
         "partitions)", ["n", "cells", "Z spec", "Alg. 6 DP s (spec task)",
                         "Alg. 6 DP s (spec task, dense step)", "full DP s (spec task)",
                         "best Alg. 6 / full", "Z reach-avoid", "Alg. 6 DP s (!obs U goal)",
                         "full DP s (!obs U goal)", "paper s",
                         "best Alg. 6 (spec task) / paper", "Alg. 6 (!obs U goal) / paper"],
         rows,
         ["spec task: the spec's own F[0,20] goal & G[0,20] !obs, H = 20 (its DFA counts "
          "steps); !obs U goal: the 3-state reach-avoid DFA of the table above, H = 20",
          "Alg. 6 model: I = 25 of the 100 partitions per cell (benchmarks/_alg6.py); "
          "dp_plan's default evaluates only the built rows when at most a tenth are built "
          "(compact step); 'dense step' is compact=False on the same model"],
         started)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the two largest cases")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--case", nargs=3, metavar=("KIND", "SIZE", "PARTITIONS"),
                        help=argparse.SUPPRESS)
    parser.add_argument("--alg6", action="store_true",
                        help="Table II with Alg. 6, I = 25, beside the full model (issue 12)")
    parser.add_argument("--alg6-case", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.alg6_case:
        print(json.dumps(run_alg6_case(args.alg6_case)))
        return 0
    if args.alg6:
        return alg6_table(args.quick)
    if args.case:
        rows = run_case(args.case[0], int(args.case[1]), int(args.case[2]), args.repeats)
        print(json.dumps(rows))
        return 0
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    print(f"start: {load()}")
    cases = CASES
    if args.quick:
        cases = [c for c in cases if c not in LARGEST]
    table, notes, met, misses, large = [], [], True, [], []
    for kind, size, parts in cases:
        proc = subprocess.run([sys.executable, __file__, "--case", kind, str(size), str(parts),
                               "--repeats", str(args.repeats)], capture_output=True, text=True,
                              check=False)
        if proc.returncode != 0:
            notes.append(f"{kind} {size}x{parts}: failed: {proc.stderr.strip()[-300:]}")
            met = False
            continue
        for r in json.loads(proc.stdout.strip().splitlines()[-1]):
            label = f"dubins {r['size']}x{r['parts']}" if kind == "dubins" else \
                f"integrator n={r['size']}"
            ns = r["ours"] / H / (r["nnz"] * r["live"]) * 1e9
            storm = r.get("storm")
            speed = None if storm is None else storm / r["ours"]
            if speed is not None and storm > 0.25:
                large.append(speed)
            if speed is not None and speed < 3:
                misses.append(f"{label} {r['dfa']} {speed:.2f}x ({storm:.3f} s against "
                              f"{r['ours']:.3f} s)")
            table.append([label, str(r["dfa"]), f"{r['z']}/{r['live']}", f"{r['nnz']:,}",
                          str(r["threads"]), f"{r['ours']:.3f}", f"{ns:.2f}",
                          "-" if storm is None else f"{storm:.3f}", ratio(storm, r["ours"]),
                          "-" if storm is None else f"{r['diff']:.1e}",
                          f"{r['ours_mb']:.0f}",
                          "-" if storm is None else f"{r['storm_mb']:.0f}",
                          ratio(r.get("storm_mb"), r["ours_mb"]),
                          str(PAPER.get((kind, size, parts), "-")), str(r["load_after"])])
            if "storm_note" in r:
                notes.append(f"{label} {r['dfa']}: {r['storm_note']}")
    notes.append(f"median of {args.repeats} runs of each tool, side by side in one process "
                 f"per case; H = {H}; Storm's model build is not timed")
    met = met and not misses
    notes.append(f">= 3x Storm on every row Storm could run: {'yes' if met else 'NO'}")
    if misses:
        notes.append("below 3x: " + "; ".join(misses) + ".  Why: on small products the fixed "
                     "costs of a call -- the level search (a few passes over the matrix), "
                     "the row copy and some twenty numpy calls a step -- weigh as much as "
                     "the products themselves")
    if large:
        notes.append(f"rows where Storm needs more than 0.25 s: at least {min(large):.2f}x")
    emit("dp", f"DP over the product, H = {H}: nsverify vs Storm 2.0 (fair model)",
         ["case", "DFA", "Z/live", "nnz", "threads", "ours s", "ns/nnz/step", "Storm s",
          "Storm / ours", "max |diff|", "ours MB", "Storm MB", "Storm MB / ours",
          "paper s", "load after"], table, notes, started)
    return 0


if __name__ == "__main__":
    sys.exit(main())
