"""Table II with I = 25 (issue 12): shared by benchmarks/abstraction.py --alg6 (build
times) and benchmarks/dp.py --alg6 (DP times).

Each integrator chain (specs/integrator_n{2..10}.toml, 100 partitions) gets an imitation
network: ``nsverify expert``'s controller (DP on the spec's own grid) for 20 runs, then
``imitate`` (2 x 64, 100 epochs) on the runs that satisfy the task -- on all 20 runs
where none does (integrator_n8: V̂_0 = 0.67 on its 4^6 x 2^2 grid, and the true kernel
fails more often).  Producing the network is not timed (it is the paper's
"expert-provided" data); the networks are cached in ``--cache`` so the two scripts and
repeated runs share them.  The paper's numbers (its Table II, one core of an i9 at
2.4 GHz) are printed beside ours for scale.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
NEAREST = 25
SIZES = (2, 4, 6, 8, 10)
# paper, Table II: n -> (abstract states, build Σ̂ [s], assign controller partitions [s])
PAPER = {2: (324, 2.1, 1.8), 4: (1296, 9.4, 10.4), 6: (4096, 70.3, 62.9),
         8: (16384, 311.2, 158.4), 10: (59049, 1581.9, 441.7)}
CACHE = Path("/tmp/nsverify-alg6-cache")


def spec(n: int) -> Path:
    return ROOT / "specs" / f"integrator_n{n}.toml"


def imitation_network(n: int, cache: Path = CACHE) -> Path:
    """The cached imitation network of integrator_n{n} (made on first use)."""
    from nsverify.nn.onnx_io import export_onnx
    from nsverify.spec import load_task
    from nsverify.training.expert import expert_policy, expert_runs
    from nsverify.training.imitation import ImitationOptions, imitate

    task = load_task(spec(n))
    path = cache / f"integrator_n{n}_{task.sha256[:12]}.onnx"
    if path.exists():
        return path
    cache.mkdir(parents=True, exist_ok=True)
    expert = expert_policy(task, (1,) * n)
    runs = expert_runs(task, expert, 20, seed=0)
    data = runs.data if runs.success.any() else runs.runs(runs.steps > 0)
    result = imitate(data, ImitationOptions(hidden=(64, 64), epochs=100))
    export_onnx(result.network, path)
    return path


def imitation(n: int, cache: Path = CACHE) -> tuple[Any, Any]:
    """(task, imitation network) of integrator_n{n}."""
    from nsverify.abstraction.datadriven import load_imitation
    from nsverify.spec import load_task

    task = load_task(spec(n))
    return task, load_imitation(imitation_network(n, cache), task)


def select(task: Any, net: Any) -> dict[int, list[int]]:
    """Alg. 6's choice: per cell, the I partitions nearest to the network's action."""
    from nsverify.abstraction.datadriven import nearest_partitions

    return nearest_partitions(net, task.state_grid, task.controller_grid, NEAREST)


def selection(n: int, cache: Path = CACHE) -> tuple[Any, dict[int, list[int]]]:
    """(task, Alg. 6 partitions) for integrator_n{n}."""
    task, net = imitation(n, cache)
    return task, select(task, net)
