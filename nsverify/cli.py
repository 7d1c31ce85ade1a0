"""The ``nsverify`` command line.

``main(argv)`` returns the exit status: 0 on success, 1 when a check ran and found a
problem, 2 for unusable input.  Only :class:`~nsverify.errors.NsverifyError` is caught,
and it is printed as a short paragraph, never as a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from nsverify import __version__
from nsverify.errors import NsverifyError

__all__ = ["build_parser", "entry_point", "main"]


def _add_dfa(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("dfa", help="compile a co-safe formula to its minimal good-prefix DFA",
                       description="Compile FORMULA and print its DFA (a table by default).")
    p.add_argument("formula", metavar="FORMULA")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="print the DFA JSON (DESIGN §4)")
    fmt.add_argument("--dot", action="store_true", help="print Graphviz DOT")
    alpha = p.add_mutually_exclusive_group()
    alpha.add_argument("--props", metavar="a,b,...",
                       help="propositions (mask bit order) of the full-powerset alphabet")
    alpha.add_argument("--letters", metavar="'{} {a} {a,b}'",
                       help="an explicit alphabet: letters in braces, separated by spaces")
    p.add_argument("-o", "--output", metavar="FILE", help="write to FILE (atomically)")
    p.set_defaults(run=_run_dfa)


def _add_demo(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("demo", help="a small end-to-end run on the shipped scenarios",
                       description="Compile the shipped example formulas and print their DFAs.")
    p.add_argument("--specs", metavar="DIR", help="the specs folder (default: the shipped one)")
    p.set_defaults(run=_run_demo)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nsverify",
        description="Verified neurosymbolic motion and task planning for BLTL/scLTL tasks.",
    )
    parser.add_argument("--version", action="version", version=f"nsverify {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_demo(sub)
    _add_dfa(sub)
    return parser


def _run_dfa(args: argparse.Namespace) -> int:
    from nsverify.commands.dfa import run_dfa

    return run_dfa(args.formula, json_out=args.json, dot_out=args.dot, props=args.props,
                   letters=args.letters, output=args.output)


def _run_demo(args: argparse.Namespace) -> int:
    from nsverify.commands.demo import run_demo

    return run_demo(args.specs)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI with ``argv`` (default ``sys.argv[1:]``) and return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args.run(args))
    except NsverifyError as exc:
        print(exc.diagnostics(), file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0


def entry_point() -> None:
    sys.exit(main())

