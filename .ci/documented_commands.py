"""Run every command README.md documents once, with the given ``nsverify`` executable.

    python .ci/documented_commands.py --nsverify VENV/bin/nsverify

CI runs it in a fresh virtual environment where only ``pip install .`` (no extras) was
done, so a command that needs a package the plain install lacks shows up here: it must
either work or exit 2 naming the extra to install (``--scheduler`` needs Dask, which is
the ``distributed`` extra).  Exit status 0 when every command ended as expected.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOY = str(ROOT / "specs" / "toy_t1.toml")


def commands(demo: str) -> list[tuple[list[str], set[int], str]]:
    """(argv after ``nsverify``, accepted exit statuses, text the output must contain)."""
    lib, cert, key = f"{demo}/library", f"{demo}/library/certificate.json", f"{demo}/key"
    return [
        (["--help"], {0}, "check-library"),
        (["demo", "--quick", "--out", demo], {0}, "demo done"),
        (["demo", "--out", "full-demo"], {0}, "demo done"),
        (["dfa", "F[0,3] a & G[0,3] !b", "--json"], {0}, "delta"),
        (["spec", "check", TOY], {0}, ""),
        (["abstract", TOY, "-o", "model.npz"], {0}, ""),
        (["expert", TOY, "-o", "D.npz", "--episodes", "40"], {0}, ""),
        (["imitate", "D.npz", "--spec", TOY, "--hidden", "8", "-o", "net.onnx",
          "--epochs", "3"], {0}, ""),
        (["abstract", TOY, "--imitation", "net.onnx", "--nearest", "2", "-o", "a6.npz"], {0}, ""),
        (["random-library", TOY, "-o", "rl", "--entries", "6"], {0}, ""),
        (["check-library", "rl", "--spec", TOY, "--project", "-o", "rlp"], {0, 1}, ""),
        (["check-certificate", "rlp/certificate.json", "--library", "rlp", "--spec", TOY],
         {0}, ""),
        (["train", TOY, "-o", "tl", "--pairs", "used", "--episodes", "10"], {0}, ""),
        (["export-onnx", lib, "--entry", "FIRST", "-o", "entry.onnx"], {0}, ""),
        (["import-library", TOY, "--list", "nets.json", "-o", "il"], {0}, ""),
        (["keygen", "-o", "k2"], {0}, ""),
        (["plan", TOY, "--library", lib, "--certificate", cert, "--key", key, "-o", "p.dsse"],
         {0}, ""),
        (["verify-plan", "p.dsse", "--public-key", f"{key}.pub", "--spec", TOY, "--library",
          lib, "--certificate", cert, "--recheck"], {0}, ""),
        (["bound", TOY, "--library", lib, "--certificate", cert], {0, 1}, ""),
        (["simulate", "p.dsse", "--library", lib, "--spec", TOY, "--public-key", f"{key}.pub",
          "--episodes", "50"], {0}, ""),
        (["adapt", TOY, "--library", lib, "--target", "0.5", "-o", "adapted",
          "--max-rounds", "1", "--episodes", "2"], {0, 1}, ""),
        (["bound", TOY, "--library", lib, "--certificate", cert, "--scheduler", "local:1"],
         {0, 1, 2}, ""),
    ]


def _prepare(argv: list[str], demo: str, work: Path) -> list[str]:
    """Fill in what depends on earlier commands: an entry of the demo's library, and the
    ONNX list for import-library."""
    if "FIRST" in argv:
        manifest = json.loads(Path(demo, "library", "manifest.json").read_text())
        entry = manifest["entries"][0]
        argv = [f"{entry['q']},{entry['P']}" if a == "FIRST" else a for a in argv]
    if "nets.json" in argv:
        (work / "nets.json").write_text(json.dumps(
            [{"q": int(q), "P": int(p), "onnx": "entry.onnx"} for q, p in [_entry(demo)]]))
    return argv


def _entry(demo: str) -> tuple[int, int]:
    entry = json.loads(Path(demo, "library", "manifest.json").read_text())["entries"][0]
    return int(entry["q"]), int(entry["P"])


def _scheduler_ok(code: int, output: str, have_dask: bool) -> bool:
    """Without Dask, ``--scheduler`` must exit 2 and name the extra."""
    return code in {0, 1} if have_dask else code == 2 and "dask" in output.lower()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nsverify", default="nsverify", help="the executable to test")
    args = parser.parse_args()
    python = str(Path(args.nsverify).with_name("python"))
    have_dask = subprocess.run([python, "-c", "import distributed"], capture_output=True,
                               check=False).returncode == 0
    failures = 0
    with tempfile.TemporaryDirectory() as tmp:
        work, demo = Path(tmp), str(Path(tmp) / "demo")
        for argv, accepted, needle in commands(demo):
            argv = _prepare(argv, demo, work)
            start = time.perf_counter()
            done = subprocess.run([args.nsverify, *argv], cwd=work, capture_output=True,
                                  text=True, check=False)
            output = done.stdout + done.stderr
            ok = done.returncode in accepted and needle in output and "Traceback" not in output
            if "--scheduler" in argv:
                ok = ok and _scheduler_ok(done.returncode, output, have_dask)
            failures += not ok
            print(f"{'ok  ' if ok else 'FAIL'} exit {done.returncode} "
                  f"{time.perf_counter() - start:6.1f} s  nsverify {' '.join(argv)}", flush=True)
            if not ok:
                print(output[-3000:], file=sys.stderr)
    print(f"{failures} of {len(commands(demo))} documented commands failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
