"""nnenum (Bak et al., exact star-set path enumeration) as the peer of benchmarks/regions.py.

Two halves in one file:

* the client (run by regions.py in this project's interpreter): :func:`find_python`
  locates an interpreter where nnenum imports; a :class:`Peer` keeps one nnenum process
  and hands it the networks of one size at a time, reading back timings, star counts
  and one activation pattern per star;
* the driver (``python _nnenum.py``, run in nnenum's interpreter, which need not have
  nsverify; a line ``NETS.npz REPEATS`` in, a JSON line out): it imports nothing of
  this project but ``harness.py`` (standard library only at import), so both tools are
  timed by the same ``timed``.

Obtaining nnenum (it is not on PyPI): its source is github.com/stanleybak/nnenum; put
it in a virtual environment of its own, for example::

    python -m venv /work/.peers/nnenum
    /work/.peers/nnenum/bin/pip install /path/to/nnenum-checkout   # pulls swiglpk,
    # termcolor, numpy, scipy, threadpoolctl, onnx, onnxruntime, skl2onnx

then either set ``NNENUM_PYTHON`` to its ``bin/python`` or leave it at
``/work/.peers/nnenum`` (:data:`DEFAULT_VENV`), where :func:`find_python` looks when
``NNENUM_PYTHON`` is unset.

nnenum runs single-process and single-threaded: ``Settings.NUM_PROCESSES = 1``,
``NUM_LP_PROCESSES = 1``, ``PARALLEL_ROOT_LP = False``, ``BRANCH_EXACT`` with no
specification; ``OMP/OPENBLAS/MKL_NUM_THREADS=1`` in its environment and
``threadpool_limits(1)``, and its own ``CHECK_SINGLE_THREAD_BLAS`` asserts that BLAS
runs one thread.  Timed: ``enumerate_network`` on every network of a size (networks
converted to nnenum's form beforehand, as ours are built beforehand), after one
warm-up call on a two-neuron network of the same input dimension.  Not timed: a
further run with ``RESULT_SAVE_STARS``, where each finished star is read in place (its
``save_star`` replaced by one that reads the star instead of copying it to the result
list through a multiprocessing manager): a point deep inside the star's input polytope
(its LP rows and the box) is found -- the mean of the star's own box-bound witnesses
when a ball of radius above :data:`THIN` fits about it, else the Chebyshev centre from
one GLPK LP on a copy of the star's LP -- and the network evaluated there gives the
star's activation pattern ("1" = pre-activation > 0, as nsverify writes it).  A star
whose Chebyshev radius is at most :data:`THIN` is counted as thin (not
full-dimensional) instead of giving a pattern.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULT_VENV = Path("/work/.peers/nnenum")
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
SETTINGS = {"BRANCH_MODE": "BRANCH_EXACT", "NUM_PROCESSES": 1, "NUM_LP_PROCESSES": 1,
            "PARALLEL_ROOT_LP": False, "PRINT_OUTPUT": False, "TIMING_STATS": False,
            "CHECK_SINGLE_THREAD_BLAS": True}
THIN = 1e-9
Layers = list[tuple[np.ndarray, np.ndarray]]


# ---------------------------------------------------------------- client side


@dataclass(frozen=True)
class PeerRun:
    """What nnenum reported for the networks of one size."""

    min: float
    median: float
    repeats: int
    counts: list[int]            # total_stars per network (timed runs)
    saved: list[int]             # stars saved per network (the untimed run)
    patterns: list[list[str]]    # sorted full-dimensional patterns per network
    thin: list[int]              # stars with Chebyshev radius <= THIN, per network
    threads: str                 # the BLAS pools nnenum's process saw


def find_python() -> tuple[str | None, str]:
    """An interpreter where nnenum imports (``NNENUM_PYTHON``, then
    :data:`DEFAULT_VENV`, then this one), or ``None`` and why."""
    candidates = [os.environ.get("NNENUM_PYTHON"), str(DEFAULT_VENV / "bin" / "python"),
                  sys.executable]
    for python in filter(None, candidates):
        if not Path(python).exists():
            continue
        probe = subprocess.run([python, "-c", "import nnenum.enumerate, swiglpk"],
                               capture_output=True, check=False, env=_env())
        if probe.returncode == 0:
            return python, ""
    return None, ("nnenum not found (NNENUM_PYTHON unset or without nnenum, and no "
                  f"{DEFAULT_VENV}): see benchmarks/_nnenum.py for how to install it; "
                  "its columns are skipped")


def _env() -> dict[str, str]:
    return {**os.environ, **THREAD_ENV}


class Peer:
    """One nnenum process for the whole benchmark (its imports paid once), asked one
    size at a time so that each size runs beside ours under the same load."""

    def __init__(self, python: str, folder: Path) -> None:
        self.folder = folder
        self.log = (folder / "nnenum.log").open("w")
        self.proc = subprocess.Popen([python, str(Path(__file__).resolve())], cwd=folder,
                                     env=_env(), text=True, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self.log)

    def run(self, nets: Sequence[Layers], repeats: int) -> PeerRun:
        """Time nnenum on ``nets`` (each a list of (W, b), the last layer linear) and
        read back its stars' patterns."""
        path = self.folder / "nets.npz"
        np.savez(path, **_arrays(nets))
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(f"{path} {repeats}\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            self.log.flush()
            tail = (self.folder / "nnenum.log").read_text()[-3000:]
            raise RuntimeError(f"nnenum driver stopped ({self.proc.poll()}):\n{tail}")
        return PeerRun(**json.loads(line))

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait(timeout=60)
        self.log.close()


def _arrays(nets: Sequence[Layers]) -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {"count": np.array(len(nets))}
    for i, layers in enumerate(nets):
        arrays[f"{i}_layers"] = np.array(len(layers))
        for j, (w, b) in enumerate(layers):
            arrays[f"{i}_w{j}"], arrays[f"{i}_b{j}"] = w, b
    return arrays


# ---------------------------------------------------------------- driver side


def _configure() -> None:
    from nnenum.settings import Settings

    for key, value in SETTINGS.items():
        setattr(Settings, key, getattr(Settings, value) if key == "BRANCH_MODE" else value)


def _load(path: str) -> list[Layers]:
    arrays = np.load(path)
    return [[(arrays[f"{i}_w{j}"], arrays[f"{i}_b{j}"])
             for j in range(int(arrays[f"{i}_layers"]))] for i in range(int(arrays["count"]))]


def _enumerate(nets: Sequence[Any], box: np.ndarray, save: bool) -> list[Any]:
    from nnenum.enumerate import enumerate_network
    from nnenum.settings import Settings

    Settings.RESULT_SAVE_STARS = save
    return [enumerate_network(box, net) for net in nets]


def _polytope(star: Any, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The star's input polytope ``A y <= b`` (dense): its LP's rows, then the box."""
    import swiglpk as glpk

    lp, lpi = star.lpi.lp, star.lpi
    m, n = lpi.get_num_rows(), lpi.get_num_cols()
    ind, val = glpk.intArray(n + 1), glpk.doubleArray(n + 1)
    a = np.zeros((m + 2 * n, n))
    for r in range(m):
        for k in range(1, glpk.glp_get_mat_row(lp, r + 1, ind, val) + 1):
            a[r, ind[k] - 1] = val[k]
    a[m:m + n], a[m + n:] = np.eye(n), -np.eye(n)
    return a, np.r_[lpi.get_rhs(), box[:n, 1], -box[:n, 0]]


def _patterns(net: Any, layers: Layers, box: np.ndarray) -> list[tuple[str, float]]:
    """Enumerate ``net`` once more, reading each finished star's pattern as nnenum saves
    it (``RESULT_SAVE_STARS``; read in place rather than copied to its result list)."""
    from nnenum.worker import Worker

    found: list[tuple[str, float]] = []
    original = Worker.save_star
    Worker.save_star = lambda _self, ss: found.append(_pattern(ss.star, layers, box))
    try:
        _enumerate([net], box, True)
    finally:
        Worker.save_star = original
    return found


def _pattern(star: Any, layers: Layers, box: np.ndarray) -> tuple[str, float]:
    """The activation pattern at a point deep inside the star's input polytope, and how
    deep (the Chebyshev radius, or a lower bound on it above :data:`THIN`)."""
    a, b = _polytope(star, box)
    y, depth = _inside(a, b, star)
    x = y if star.init_bm is None else star.init_bm @ y + star.init_bias
    bits, h = [], x
    for w, c in layers[:-1]:
        z = w @ h + c
        bits += ["1" if v > 0 else "0" for v in z]
        h = np.maximum(z, 0)
    return "".join(bits), depth


def _inside(a: np.ndarray, b: np.ndarray, star: Any) -> tuple[np.ndarray, float]:
    """A point of ``A y <= b`` and the radius of a ball about it inside: the mean of the
    star's box-bound witnesses when that is deeper than :data:`THIN` (no LP), else the
    Chebyshev centre (one GLPK LP on a copy of the star's own LP)."""
    norms = np.linalg.norm(a, axis=1)
    if star.input_bounds_witnesses:
        y = np.mean([pt for pair in star.input_bounds_witnesses for pt in pair], axis=0)
        depth = float(np.min((b - a @ y) / norms))
        if depth > THIN:
            return y, depth
    return _chebyshev(star, a, b, norms)


def _chebyshev(star: Any, a: np.ndarray, b: np.ndarray,
               norms: np.ndarray) -> tuple[np.ndarray, float]:
    """max r s.t. a_i y + |a_i| r <= b_i (the star's rows and the box faces), r >= 0."""
    import swiglpk as glpk
    from nnenum.lpinstance import LpInstance, SwigArray

    lpi = LpInstance(star.lpi)
    m, n = lpi.get_num_rows(), lpi.get_num_cols()
    lpi.add_positive_cols(["radius"])
    glpk.glp_set_mat_col(lpi.lp, n + 1, m, SwigArray.get_sequential_int_array(m),
                         SwigArray.as_double_array(norms[:m], m))
    for row, rhs, norm in zip(a[m:], b[m:], norms[m:], strict=True):
        lpi.add_dense_row(np.r_[row, norm], rhs, normalize=False)
    sol = lpi.minimize(np.r_[np.zeros(n), -1.0])
    return np.asarray(sol[:n], dtype=float), float(sol[n])


def _tiny(layers: Layers) -> Any:
    """Two neurons of the first layer and a sum: a network to warm nnenum up on."""
    from nnenum.network import weights_biases_to_nn

    w, b = layers[0]
    return weights_biases_to_nn([w[:2], np.ones((1, 2))], [b[:2], np.zeros(1)])


def _pools() -> str:
    from threadpoolctl import threadpool_info

    pools = sorted({f"{p['internal_api']}:{p['num_threads']}" for p in threadpool_info()})
    return ", ".join(pools)


def _size(path: str, repeats: int) -> dict[str, Any]:
    """Time nnenum on the networks in ``path``, then read each star's pattern."""
    from harness import timed
    from nnenum.network import weights_biases_to_nn

    layers = _load(path)
    box = np.array([[-1.0, 1.0]] * layers[0][0][0].shape[1])
    nets = [weights_biases_to_nn([w for w, _ in ls], [b for _, b in ls]) for ls in layers]
    _enumerate([_tiny(layers[0])], box, False)  # warm-up at this input dimension
    t, results = timed(lambda: _enumerate(nets, box, False), repeats)
    found = [_patterns(net, ls, box) for net, ls in zip(nets, layers, strict=True)]
    return {"min": t.min, "median": t.median, "repeats": t.repeats,
            "counts": [r.total_stars for r in results],  # type: ignore[union-attr]
            "saved": [len(f) for f in found],
            "patterns": [sorted(p for p, r in f if r > THIN) for f in found],
            "thin": [sum(r <= THIN for _, r in f) for f in found], "threads": _pools()}


def driver() -> int:
    """Run inside nnenum's interpreter: one line ``NETS.npz REPEATS`` in, one JSON line
    out, until standard input closes.  Anything nnenum prints goes to standard error."""
    sys.path.insert(0, str(HERE))
    from threadpoolctl import threadpool_limits

    _configure()
    out = sys.stdout
    with threadpool_limits(limits=1), contextlib.redirect_stdout(sys.stderr):
        for line in sys.stdin:
            path, repeats = line.split()
            out.write(json.dumps(_size(path, int(repeats))) + "\n")
            out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(driver())
