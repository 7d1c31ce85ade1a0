"""DP planner benchmark (issue 6): nsverify vs Storm 2.0 on the same product, H = 20.

For each symbolic model (Dubins 1000/4096 cells x 100/900 partitions, integrator chains
n = 2..10 with 100 partitions) the DP runs with a reach-avoid DFA (``!obs U goal``,
3 states) and a sequencing DFA (``F(a & F(b & F(c & F d)))``, 5 states).  We report
seconds per step and ns per stored nonzero per step (nonzeros of the (N·M, N) matrix
times live DFA states).  Storm model-checks ``Pmax=? [F<=20 "accept"]`` on the explicit
product (exported in DRN, not timed); the export is done in Python, so Storm runs only
where the product has at most ``--storm-limit`` transitions.  The paper's Table I/II
"Assign Controller Partitions" column is printed beside, for scale (their machine).

Run:  python benchmarks/dp.py [--quick] [--storm-limit 3000000]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from abstraction import dubins_spec

from nsverify.abstraction import build_mdp
from nsverify.geometry import Box, label_cells
from nsverify.logic import compile_dfa, parse_cosafe
from nsverify.planning import dp_plan
from nsverify.spec import load_task, loads_task

ROOT = Path(__file__).resolve().parents[1]
PAPER = {("dubins", 1000, 100): 21.8, ("dubins", 1000, 900): 193.2,
         ("dubins", 4096, 100): 383.8, ("dubins", 4096, 900): 3444.43,
         ("integrator", 2, 100): 1.8, ("integrator", 4, 100): 10.4,
         ("integrator", 6, 100): 62.9, ("integrator", 8, 100): 158.4,
         ("integrator", 10, 100): 441.7}
H = 20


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


def storm_seconds(mdp, dfa, labels) -> float:  # type: ignore[no-untyped-def]
    from nsverify.planning.storm import explicit_product, storm_values

    with tempfile.TemporaryDirectory() as tmp:
        model = explicit_product(mdp, dfa, labels, f"{tmp}/p.drn")
        start = time.perf_counter()
        storm_values(model, mdp.n_cells, dfa.n_states, H)
        return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--storm-limit", type=int, default=3_000_000)
    args = parser.parse_args()
    from rich.console import Console
    from rich.table import Table

    try:
        import stormpy  # noqa: F401
        have_storm = True
    except ImportError:
        have_storm = False
    cases = [("dubins", 1000, 100), ("dubins", 1000, 900), ("dubins", 4096, 100),
             ("dubins", 4096, 900)] + [("integrator", n, 100) for n in (2, 4, 6, 8, 10)]
    if args.quick:
        cases = [c for c in cases if c not in (("dubins", 4096, 900), ("integrator", 10, 100))]
    table = Table(title=f"DP over the product, H = {H} (one core), Storm 2.0 beside")
    for col in ("case", "DFA", "Z", "nnz", "DP s", "s/step", "ns/nnz/step", "Storm s",
                "Storm / ours", "paper s"):
        table.add_column(col, justify="right")
    for kind, size, parts in cases:
        task = loads_task(dubins_spec(round(size ** (1 / 3)), parts)) if kind == "dubins" else \
            load_task(ROOT / "specs" / f"integrator_n{size}.toml")
        mdp = build_mdp(task)
        for name, formula in (("reach-avoid", "!obs U goal"),
                              ("sequence", "F(a & F(b & F(c & F d)))")):
            lab = label_cells(task.state_grid, regions(task), parse_cosafe(formula))
            dfa = compile_dfa(formula, list(lab.letters))
            live = dfa.n_states - len(dfa.accepting)
            start = time.perf_counter()
            dp_plan(mdp, dfa, lab.cell_letter, H)
            ours = time.perf_counter() - start
            ns = ours / H / (mdp.nnz * live) * 1e9
            transitions = mdp.nnz * dfa.n_states
            storm = storm_seconds(mdp, dfa, lab.cell_letter) if have_storm and \
                transitions <= args.storm_limit else None
            label = f"{kind} {size}x{parts}" if kind == "dubins" else f"integrator n={size}"
            table.add_row(label, name, str(dfa.n_states), f"{mdp.nnz:,}", f"{ours:.3f}",
                          f"{ours / H:.4f}", f"{ns:.2f}",
                          f"{storm:.3f}" if storm is not None else "-",
                          f"{storm / ours:.1f}x" if storm is not None else "-",
                          str(PAPER.get((kind, size, parts), "-")))
    Console(width=200).print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
