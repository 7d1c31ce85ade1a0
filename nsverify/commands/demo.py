"""``nsverify demo``: a small end-to-end run on the shipped scenarios.

1. compile the shipped example formulas (``specs/formulas.toml``) to minimal DFAs;
2. on the paper's toy example (task T1): create a random local-network library,
   certify and repair it (``check-library --project``), re-verify the certificate with
   the independent checker, sign a plan (``plan``), verify it, and simulate the
   closed loop with a trajectory plot -- all files land in ``--out`` (default
   ``nsverify-demo/``).
"""

from __future__ import annotations

import time
import tomllib
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from nsverify.commands.dfa import dfa_table
from nsverify.commands.paths import check_outputs, folder_output
from nsverify.errors import SpecError
from nsverify.logic import DFA, compile_dfa
from nsverify.report.console import make_console, styled

__all__ = ["default_specs_dir", "load_formulas", "run_demo"]


def default_specs_dir() -> Path:
    """The ``specs/`` folder of the source checkout nsverify was installed from."""
    return Path(__file__).resolve().parents[2] / "specs"


def _entry(path: Path, i: int, raw: Any) -> tuple[str, str, list[frozenset[str]] | None]:
    where = f"{path}: formula[{i}]"
    if not isinstance(raw, dict):
        raise SpecError(f"{where} must be a table, got {raw!r}")
    unknown = sorted(set(raw) - {"name", "source", "text", "letters"})
    if unknown:
        raise SpecError(f"{where} has unknown key(s) {unknown}",
                        hint="allowed keys: name, source, text, letters.")
    for key in ("name", "text"):
        if not isinstance(raw.get(key), str):
            raise SpecError(f"{where}.{key} must be a string, got {raw.get(key)!r}")
    letters = raw.get("letters")
    if letters is not None and not (isinstance(letters, list)
                                    and all(isinstance(x, list) for x in letters)):
        raise SpecError(f"{where}.letters must be a list of lists of names, got {letters!r}")
    alphabet = None if letters is None else [frozenset(x) for x in letters]
    return raw["name"], raw["text"], alphabet


def load_formulas(path: Path) -> list[tuple[str, str, list[frozenset[str]] | None]]:
    """Read the ``[[formula]]`` tables of an example-formula file."""
    try:
        data = tomllib.loads(path.read_text("utf-8"))
    except OSError as exc:
        raise SpecError(f"cannot read {path}: {exc.strerror}",
                        hint="pass --specs DIR pointing at the nsverify specs folder.") from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path} is not valid TOML: {exc}") from None
    entries = data.get("formula")
    if not isinstance(entries, list) or not entries:
        raise SpecError(f"{path} has no [[formula]] tables")
    return [_entry(path, i, raw) for i, raw in enumerate(entries)]


def _summary(rows: list[tuple[str, DFA, float]]) -> Table:
    table = Table(title="nsverify demo: mission formulas -> minimal good-prefix DFAs")
    for name in ("name", "formula", "letters", "states", "accepting", "time [ms]"):
        table.add_column(name, justify="right" if name in ("letters", "states") else "left")
    for name, dfa, seconds in rows:
        table.add_row(name, dfa.formula, str(len(dfa.letters)), str(dfa.n_states),
                      ",".join(map(str, sorted(dfa.accepting))), f"{seconds * 1e3:.2f}")
    return table


def _pipeline(folder: Path, out: Path, console: Console) -> int:
    from nsverify.cli import main

    spec = str(folder / "toy_t1.toml")
    lib, fixed, key = str(out / "library"), str(out / "certified"), str(out / "key")
    cert, plan = str(out / "certified" / "certificate.json"), str(out / "toy_t1.plan")
    steps = [
        ["random-library", spec, "-o", lib, "--hidden", "4", "--seed", "1"],
        ["check-library", lib, "--spec", spec, "--project", "-o", fixed],
        ["check-certificate", cert, "--library", fixed, "--spec", spec],
        ["keygen", "-o", key],
        ["plan", spec, "--library", fixed, "--certificate", cert, "--key", key, "-o", plan],
        ["verify-plan", plan, "--public-key", f"{key}.pub", "--spec", spec, "--library",
         fixed, "--certificate", cert, "--recheck"],
        ["simulate", plan, "--library", fixed, "--spec", spec, "--public-key", f"{key}.pub",
         "--episodes", "500", "--plot", str(out / "trajectories.png")],
    ]
    for argv in steps:
        console.rule(f"nsverify {' '.join(argv[:1])}")
        if argv[0] == "keygen" and Path(key).is_file() and Path(f"{key}.pub").is_file():
            console.print(f"reusing the key pair {key}, {key}.pub (keys are never replaced)")
            continue
        code = main(argv)
        if code != 0:
            console.print(styled("demo step failed", "red",
                                 f": nsverify {' '.join(argv)} -> {code}"))
            return code
    console.print(f"demo artifacts are in {out}/ (library, certificate, signed plan, plot)")
    return 0


def run_demo(specs: str | None, out: str = "nsverify-demo") -> int:
    folder = Path(specs) if specs else default_specs_dir()
    check_outputs([], folder_output("--out", out))
    console = make_console()
    rows = []
    for name, text, alphabet in load_formulas(folder / "formulas.toml"):
        start = time.perf_counter()
        dfa = compile_dfa(text, alphabet)
        rows.append((name, dfa, time.perf_counter() - start))
        if dfa.n_states <= 12:
            console.print(dfa_table(dfa))
    console.print(_summary(rows))
    target = Path(out)
    target.mkdir(parents=True, exist_ok=True)
    return _pipeline(folder, target, console)
