"""Building random libraries and running check-library on them, for the tests."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from nsverify.cli import main
from nsverify.nn import random_library, save_library
from nsverify.spec import load_task


def random_saved_library(folder: Path, spec: Path, hidden: tuple[int, ...], seed: int,
                         pairs: Sequence[tuple[int, int]] | None = None) -> list[tuple[int, int]]:
    """A random library for ``spec`` saved at ``folder``; returns its (q, P) entries."""
    task = load_task(spec)
    entries, nets = random_library(task.state_grid, task.controller_grid, hidden, pairs, seed)
    save_library(folder, task.state_grid, task.controller_grid, entries, nets, task.sha256)
    return entries


def project_library(library: Path, spec: Path, fixed: Path) -> int:
    """``check-library LIB --spec SPEC --project -o FIXED``; its exit status."""
    return main(["check-library", str(library), "--spec", str(spec), "--project", "-o",
                 str(fixed)])


def certified_toy(folder: Path, spec: Path) -> dict[str, Path]:
    """A copy of ``spec``, a certified library for it, a key pair and a signed plan, all
    made with the CLI in ``folder``; the paths by name."""
    import shutil

    folder.mkdir(parents=True, exist_ok=True)
    paths = {"spec": folder / "toy.toml", "lib": folder / "lib", "key": folder / "key",
             "pub": folder / "key.pub", "plan": folder / "toy.plan"}
    shutil.copyfile(spec, paths["spec"])
    random_saved_library(folder / "raw", paths["spec"], (3,), seed=4)
    assert project_library(folder / "raw", paths["spec"], paths["lib"]) == 0
    paths["cert"] = paths["lib"] / "certificate.json"
    assert main(["keygen", "-o", str(paths["key"])]) == 0
    assert main(["plan", str(paths["spec"]), "--library", str(paths["lib"]), "--certificate",
                 str(paths["cert"]), "--key", str(paths["key"]), "-o", str(paths["plan"])]) == 0
    return paths
