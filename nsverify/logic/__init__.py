"""The temporal-logic front end: BLTL/scLTL formulas to minimal good-prefix DFAs.

>>> dfa = compile_dfa("F[0,3] goal & G[0,3] !obs")
>>> dfa.n_states
9
>>> holds("F[0,3] goal & G[0,3] !obs", [set(), {"goal"}, set(), set()], loop=3)
True
"""

from nsverify.logic.ast import Formula, nnf
from nsverify.logic.dfa import DFA, compile_dfa, full_alphabet
from nsverify.logic.parser import check_cosafe, parse, parse_cosafe
from nsverify.logic.semantics import holds

__all__ = [
    "DFA",
    "Formula",
    "check_cosafe",
    "compile_dfa",
    "full_alphabet",
    "holds",
    "nnf",
    "parse",
    "parse_cosafe",
]
