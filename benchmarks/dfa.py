"""DFA compilation benchmark (issues 2, 15): nsverify vs Spot 2.13, same alphabet, medians.

Families: RA_k = (!o1 & ... & !ok) U goal, SEQ_k = F(a1 & F(a2 & ... F ak)),
BND_H = F[0,H] a & G[0,H] !o.  nsverify compiles each formula twice:

* over the full powerset of its propositions (k <= 12; beyond that 2^k letters are
  not enumerated), the alphabet Spot always works over -- the like-for-like row;
* over the workspace alphabet (the empty letter and one singleton per region), which
  is what the planner uses: a real advantage of the restricted alphabet, shown beside.

Spot's comparable product is ``spot.translate(f, 'deterministic', 'complete', 'sbacc',
'medium')``: a complete deterministic automaton with state-based acceptance (the plain
``'medium'`` output is not complete for RA).  Bounded operators go to Spot as nested X
(``logic.interop.to_spot``).  Every time is the median of ``--repeats`` runs, measured
side by side in this process; ratios > 1 mean nsverify is faster.

Run:  python benchmarks/dfa.py [--quick] [--repeats 5]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from harness import emit, median_time, ratio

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


SPOT_OPTIONS = ("deterministic", "complete", "sbacc", "medium")


def spot_row(spot_text: str, repeats: int) -> tuple[float, int] | None:
    try:
        import spot
    except ImportError:
        return None
    seconds, aut = median_time(lambda: spot.translate(spot_text, *SPOT_OPTIONS), repeats)
    return seconds, aut.num_states()  # type: ignore[attr-defined]


Case = tuple[str, str, list[set[str]], int]


def rows(quick: bool) -> list[tuple[str, Callable[[int], Case], int]]:
    cases = [("RA", ra, k) for k in (4, 8, 12, 20)] + [("SEQ", seq, k) for k in (4, 8, 12, 16)]
    horizons = (10, 50, 100) if quick else (10, 50, 100, 250, 500, 1000)
    return cases + [("BND", bnd, h) for h in horizons]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer sizes")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    repeats = max(3, args.repeats)
    table, ok = [], True
    for family, make, k in rows(args.quick):
        text, spot_text, letters, expected = make(k)
        ws_t, ws = median_time(lambda t=text, a=letters: compile_dfa(t, a), repeats)
        ok &= ws.n_states == expected  # type: ignore[attr-defined]
        full_t, full_states = None, "-"
        if len(letters) - 1 <= 12:
            full_t, full = median_time(lambda t=text: compile_dfa(t), repeats)
            full_states = str(full.n_states)  # type: ignore[attr-defined]
            ok &= full.n_states == expected  # type: ignore[attr-defined]
        sp = spot_row(spot_text, repeats)
        sp_t = None if sp is None else sp[0]
        table.append([family, str(k), str(expected), full_states,
                      "-" if full_t is None else f"{full_t * 1e3:.2f}",
                      "n/a" if sp is None else str(sp[1]),
                      "n/a" if sp_t is None else f"{sp_t * 1e3:.2f}",
                      ratio(sp_t, full_t), str(ws.n_states),  # type: ignore[attr-defined]
                      f"{ws_t * 1e3:.2f}", ratio(sp_t, ws_t)])
    notes = [f"median of {repeats} runs; Spot: translate(f, {', '.join(map(repr, SPOT_OPTIONS))})",
             "same alphabet = the full powerset (Spot's only alphabet); '-' where 2^k letters "
             "are not enumerated (k > 12)",
             "Spot counts include its complete automaton's sink; ours are the minimal "
             "complete DFA (its dead state included)",
             f"our state counts equal the minimal counts: {'yes' if ok else 'NO'}"]
    emit("dfa", "DFA compilation: nsverify vs Spot 2.13 (median ms; ratio = Spot / ours)",
         ["family", "size", "minimal", "full: ours states", "full: ours ms", "Spot states",
          "Spot ms", "Spot / ours (same alphabet)", "ws: ours states", "ws: ours ms",
          "Spot / ours-ws"], table, notes, repeats=repeats,
         threads="1: compile_dfa and Spot's translate are single-threaded")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
