"""DFA compilation benchmark: nsverify vs Spot 2.13 (``spot.translate``, level medium).

Families (issue 2): RA_k = (!o1 & ... & !ok) U goal, SEQ_k = F(a1 & F(a2 & ... F ak)),
BND_H = F[0,H] a & G[0,H] !o.  Each is compiled over the workspace alphabet (the empty
letter and one singleton per region) and, where k <= 12, over the full powerset.  Spot
always works over the full powerset of its propositions, translating the same formula
(bounded operators in Spot's F[0..H]/G[0..H] syntax).  Times are the best of several
runs measured in this one process, side by side.

Run:  python benchmarks/dfa.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable

from rich.console import Console
from rich.table import Table

from nsverify.logic import compile_dfa, parse_cosafe
from nsverify.logic.interop import to_spot


def ra(k: int) -> tuple[str, str, list[set[str]], int]:
    text = "(" + " & ".join(f"!o{i}" for i in range(1, k + 1)) + ") U goal"
    letters = [set(), {"goal"}, *({f"o{i}"} for i in range(1, k + 1))]
    return text, text, letters, 3


def seq(k: int) -> tuple[str, str, list[set[str]], int]:
    text = "".join(f"F(a{i} & " for i in range(1, k)) + f"F a{k}" + ")" * (k - 1)
    letters = [set(), *({f"a{i}"} for i in range(1, k + 1))]
    return text, text, letters, k + 1


def bnd(h: int) -> tuple[str, str, list[set[str]], int]:
    text = f"F[0,{h}] a & G[0,{h}] !o"
    return text, to_spot(parse_cosafe(text)), [set(), {"a"}, {"o"}], 2 * h + 3


def best_time(fn: Callable[[], object], repeats: int, budget: float = 2.0) -> float:
    times = []
    start = time.perf_counter()
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if time.perf_counter() - start > budget:
            break
    return min(times)


def spot_time(spot_text: str, repeats: int) -> tuple[float, int] | None:
    try:
        import spot
    except ImportError:
        return None
    aut = spot.translate(spot_text, "medium")
    return best_time(lambda: spot.translate(spot_text, "medium"), repeats), aut.num_states()


Case = tuple[str, str, list[set[str]], int]


def rows(quick: bool) -> list[tuple[str, Callable[[int], Case], int]]:
    cases = [("RA", ra, k) for k in (4, 12, 20)] + [("SEQ", seq, k) for k in (4, 8, 12)]
    horizons = (10, 50, 100) if quick else (10, 50, 100, 250, 500)
    return cases + [("BND", bnd, h) for h in horizons]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    args = parser.parse_args()
    repeats = 3 if args.quick else 7
    table = Table(title="DFA compilation: nsverify vs Spot 2.13 (best time, ms)")
    for col in ("family", "size", "expected", "ws states", "ws ms", "full states", "full ms",
                "spot states", "spot ms", "spot / ws"):
        table.add_column(col, justify="right")
    ok = True
    for family, make, k in rows(args.quick):
        text, spot_text, letters, expected = make(k)
        ws = compile_dfa(text, letters)
        ws_t = best_time(lambda t=text, a=letters: compile_dfa(t, a), repeats)
        full_cells = ["-", "-"]
        n_props = len(letters) - 1
        if n_props <= 12:
            full = compile_dfa(text)
            full_t = best_time(lambda t=text: compile_dfa(t), repeats)
            full_cells = [str(full.n_states), f"{full_t * 1e3:.2f}"]
            ok &= full.n_states == expected
        ok &= ws.n_states == expected
        sp = spot_time(spot_text, repeats)
        sp_cells = ["n/a", "n/a", "n/a"] if sp is None else [
            str(sp[1]), f"{sp[0] * 1e3:.2f}", f"{sp[0] / ws_t:.1f}x"]
        table.add_row(family, str(k), str(expected), str(ws.n_states), f"{ws_t * 1e3:.2f}",
                      *full_cells, *sp_cells)
    Console(width=200).print(table)
    print("state counts equal the minimal counts:", "yes" if ok else "NO")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
