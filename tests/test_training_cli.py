"""``nsverify train``: resume is exact, outputs are never clobbered, bad input exits 2."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from nsverify.cli import main

LINE = """name = "line"
[state_space]
lower = [0.0]
upper = [10.0]
cells = [{cells}]
[controller_space]
lower = [[-0.2, 0.5]]
upper = [[0.2, 1.5]]
cells = [[1, 1]]
[dynamics]
model = "integrator"
params = {{ B = [[1.0]] }}
noise_std = [0.05]
[propositions]
goal = [ {{ lower = [0.0], upper = [10.0] }} ]
[task]
formula = "F[0,1] goal"
horizon = 1
initial = [ {{ lower = [0.0], upper = [10.0] }} ]
probability = 0.5
[training]
hidden = [2]
episodes = {episodes}
max_iter = 2
"""


def _spec(folder: Path, cells: int, episodes: int = 4) -> Path:
    path = folder / f"line{cells}.toml"
    path.write_text(LINE.format(cells=cells, episodes=episodes))
    return path


def _bytes(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _interrupt_after_first_chunk(checkpoint: Path) -> threading.Thread:
    def watch() -> None:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if checkpoint.exists() and checkpoint.read_bytes().count(b"\n") >= 2:
                os.kill(os.getpid(), signal.SIGINT)
                return
            time.sleep(0.002)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def test_resume_gives_the_same_library_bytes(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    spec = _spec(tmp_path, 130)  # 5 chunks of 32 networks
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    assert main(["train", str(spec), "-o", str(whole)]) == 0
    watcher = _interrupt_after_first_chunk(tmp_path / "parts.checkpoint")
    assert main(["train", str(spec), "-o", str(parts)]) == 130
    watcher.join()
    err = capsys.readouterr().err
    assert "interrupted;" in err and "re-run with --resume" in err and "Traceback" not in err
    assert not parts.exists() and (tmp_path / "parts.checkpoint").exists()
    assert main(["train", str(spec), "-o", str(parts)]) == 2  # needs --resume or --force
    assert "--resume" in capsys.readouterr().err
    assert main(["train", str(spec), "-o", str(parts), "--resume"]) == 0
    assert "resuming:" in capsys.readouterr().out
    assert _bytes(parts) == _bytes(whole)
    assert not (tmp_path / "parts.checkpoint").exists()


def test_existing_library_needs_force(tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    spec = _spec(tmp_path, 3)
    lib = tmp_path / "lib"
    assert main(["train", str(spec), "-o", str(lib)]) == 0
    out = capsys.readouterr().out
    assert "training networks: 3/3" in out and "ETA" in out  # plain lines off a terminal
    first = _bytes(lib)
    assert main(["train", str(spec), "-o", str(lib), "--episodes", "6"]) == 2
    err = capsys.readouterr().err
    assert "refusing to overwrite" in err and "--force" in err
    assert _bytes(lib) == first
    assert main(["train", str(spec), "-o", str(lib), "--episodes", "6", "--force"]) == 0
    assert _bytes(lib) != first and set(_bytes(lib)) == set(first)


@pytest.mark.parametrize(("args", "message"), [
    (["--pairs", "{pairs}"], "entry 1 = [0, 7] is not a pair [q, P]"),
    (["--episodes", "1"], "--episodes 1 is below [training].max_iter = 2"),
    (["--workers", "0"], "--workers must be at least 1"),
    (["--tasks", "{other}"], "its grids differ"),
])
def test_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str],
                           message: str) -> None:
    spec = _spec(tmp_path, 3)
    pairs = tmp_path / "pairs.json"
    pairs.write_text("[[0, 0], [0, 7]]")
    other = _spec(tmp_path, 4)
    argv = [a.format(pairs=pairs, other=other) for a in args]
    assert main(["train", str(spec), "-o", str(tmp_path / "lib"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "lib").exists()


@pytest.mark.slow
def test_ctrl_c_with_workers_then_resume_matches_one_worker(tmp_path: Path) -> None:
    """The real thing: a SIGINT to ``nsverify train --workers 2``, then --resume; the
    library equals an uninterrupted single-worker run byte for byte."""
    spec = _spec(tmp_path, 200, episodes=40)
    assert main(["train", str(spec), "-o", str(tmp_path / "one")]) == 0
    cmd = [sys.executable, "-m", "nsverify", "train", str(spec), "-o", str(tmp_path / "two"),
           "--workers", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    checkpoint = tmp_path / "two.checkpoint"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if checkpoint.exists() and checkpoint.read_bytes().count(b"\n") >= 2:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "re-run with --resume" in err and "Traceback" not in err
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert _bytes(tmp_path / "two") == _bytes(tmp_path / "one")


@pytest.mark.slow
def test_trained_library_plans_and_simulates(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """End to end on the toy tasks: train (Alg. 4 over toy_t1..t3) -> check-certificate ->
    plan -> verify-plan -> simulate, with the trained library only."""
    specs = Path(__file__).resolve().parents[1] / "specs"
    one, lib = str(specs / "toy_t1.toml"), str(tmp_path / "lib")
    assert main(["train", one, "--tasks", str(specs / "toy_t2.toml"),
                 str(specs / "toy_t3.toml"), "-o", lib]) == 0
    cert = str(tmp_path / "lib" / "certificate.json")
    assert main(["check-certificate", cert, "--library", lib, "--spec", one]) == 0
    key, plan = str(tmp_path / "key"), str(tmp_path / "plan.json")
    assert main(["keygen", "-o", key]) == 0
    assert main(["plan", one, "--library", lib, "--certificate", cert, "--key", key,
                 "-o", plan]) == 0
    assert main(["verify-plan", plan, "--public-key", key + ".pub", "--spec", one,
                 "--library", lib, "--certificate", cert]) == 0
    capsys.readouterr()
    assert main(["simulate", plan, "--library", lib, "--spec", one, "--public-key",
                 key + ".pub", "--episodes", "200"]) == 0
    assert "empirical satisfaction" in capsys.readouterr().out
