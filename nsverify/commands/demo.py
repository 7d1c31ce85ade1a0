"""``nsverify demo``: the whole pipeline on a shipped scenario, with a report and figures.

Stages, each a real command run in this process (its output is shown as it runs):

1. the library: on the toy example (``--quick``) ``train`` trains every pair (Alg. 1,
   2).  On the Dubins scenario, training the 5,168 pairs the shipped training tasks'
   plans use (Alg. 4) takes minutes on 2 cores, beyond the demo's budget,
   so the demo starts from the shipped networks of exactly that run
   (``specs/pretrained/dubins``: manifest, weights and training record, no certificate)
   and certifies them afresh with ``check-library``; ``--train`` trains them instead.
   The report says which;
2. ``check-certificate`` -- the independent exact check of the certificate ``train``
   wrote;
3. ``keygen``, ``plan``, ``verify-plan --recheck`` -- a freshly generated key, the DP of
   Alg. 3 over the certified pairs, the signed plan verified and re-derived;
4. ``bound`` -- the Theorem 1/2 constants and guaranteed lower bounds (on Dubins with
   ``--no-interval``: at its grid the proved interval is near [0, 1], and the report
   says why);
5. ``simulate`` -- closed-loop runs on the true kernel, with the workspace and value
   figures;
6. (not with ``--quick``) the proved interval on the 2-D robot (``specs/robot2d_fine.toml``,
   :func:`_robot_steps`, about 10 s): ``bound --all-pairs`` without a library and the
   pairs its robust policy runs, ``random-library --constant`` for exactly those pairs,
   ``check-library``, ``plan --robust``, ``verify-plan --recheck``, ``bound --plan`` and
   ``simulate --certificate`` (2,000 runs), in ``DIR/robot/``.

``DIR/report.md`` lists every command, its key figures and every artifact's sha256, and
puts the three numbers side by side: V̂_0 (the abstract model's value), the formal lower
bound (or "vacuous"), and the Clopper-Pearson interval of the simulated rate; then the
robot's proved interval, without and
with its certified networks, beside V̂_0, Theorem 1 and its simulated rate.

``DIR`` is a folder output like any other (:func:`~nsverify.commands.paths.check_outputs`):
an existing ``DIR`` is refused unless ``--force``.  The steps write into a new folder
beside it, which replaces ``DIR`` only when every step succeeded
(:func:`~nsverify.artifacts.files.replace_folder`); a failed demo writes nothing.  The
report shows the commands with ``DIR`` in place of that folder.
"""

from __future__ import annotations

import contextlib
import io
import json
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

from rich.console import Console

from nsverify.artifacts import read_limited, replace_folder, sha256_hex, write_atomic
from nsverify.artifacts.strict import loads_toml
from nsverify.commands.paths import check_outputs, file_input, folder_output
from nsverify.errors import SpecError
from nsverify.logic import compile_dfa
from nsverify.report.console import make_console, styled
from nsverify.report.tables import ceil_text, floor_text

__all__ = ["FULL", "PRETRAINED_FILES", "Scenario", "copy_pretrained", "default_specs_dir",
           "load_formulas", "run_demo"]


def default_specs_dir() -> Path:
    """The shipped specs, installed with the package (``nsverify/specs``; the checkout's
    ``specs/`` is a link to it)."""
    return Path(__file__).resolve().parents[1] / "specs"


@dataclass(frozen=True)
class Scenario:
    """What the demo runs: the task, the training tasks, and the run sizes."""

    spec: str
    tasks: tuple[str, ...]
    runs: int
    pretrained: str | None = None  # a library folder under specs/, trained by `train_argv`
    robot: bool = False  # also the proved-interval scenario (_robot_steps)
    bound_options: tuple[str, ...] = ()  # extra options of the scenario's `bound` step

    def train_argv(self, folder: Path, lib: str) -> list[str]:
        """The ``nsverify train`` command line (the spec's [training] options)."""
        tasks = [str(folder / t) for t in self.tasks]
        return ["train", str(folder / self.spec), "-o", lib, "--workers", "2",
                *(["--tasks", *tasks] if tasks else [])]


# The Dubins bound skips the proved interval (--no-interval): on this grid it proves
# nothing above 0 (the report says why) and costs most of a minute; the robot scenario
# is where the demo shows the interval.
FULL = Scenario("dubins.toml", ("dubins_c0.toml", "dubins_c1.toml"), 1000, "pretrained/dubins",
                robot=True, bound_options=("--no-interval",))
QUICK = Scenario("toy_t1.toml", (), 500)
PRETRAINED_FILES = ("manifest.json", "weights.safetensors", "training.json")


def load_formulas(path: Path) -> list[tuple[str, str, list[frozenset[str]] | None]]:
    """Read the ``[[formula]]`` tables of an example-formula file."""
    try:
        data = loads_toml(read_limited(path, 1 << 24))
    except OSError as exc:
        raise SpecError(f"cannot read {path}: {exc.strerror}",
                        hint="pass --specs DIR pointing at the nsverify specs folder.") from None
    except ValueError as exc:  # StrictError, or not a regular file / too large
        raise SpecError(f"{path} is not a usable TOML file: {exc}") from None
    entries = data.get("formula")
    if not isinstance(entries, list) or not entries:
        raise SpecError(f"{path} has no [[formula]] tables")
    return [_entry(path, i, raw) for i, raw in enumerate(entries)]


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


@dataclass
class _Log:
    """What the report needs: each command with its status and seconds (``shown``: the
    folder the steps write in, and the DIR the report names instead)."""

    rows: list[tuple[str, int, float]]
    shown: tuple[str, str] = ("", "")

    def run(self, console: Console, argv: Sequence[str], capture: Path | None = None) -> int:
        """Run one command; ``capture``: also write what it prints on stdout (its
        ``--json`` document) to that file."""
        from nsverify.cli import main

        console.rule(f"nsverify {argv[0]}")
        start = time.perf_counter()
        if capture is None:
            code = main(list(argv))
        else:
            printed = io.StringIO()
            with contextlib.redirect_stdout(printed):
                code = main(list(argv))
            write_atomic(capture, printed.getvalue().encode())
            console.print(_json_line(argv[0], printed.getvalue(), capture))
        line = " ".join(argv).replace(*self.shown) if self.shown[0] else " ".join(argv)
        self.rows.append((line, code, time.perf_counter() - start))
        return code


def _json_line(command: str, text: str, path: Path) -> str:
    """One line for a step's --json document (kept whole in ``path``)."""
    try:
        doc = json.loads(text)
    except ValueError:
        return f"{command}: no JSON document (see the messages above)"
    theorem = doc.get("bound_theorem1")
    said = [f"Theorem 1 bound {theorem:.4g}" + (" (vacuous)" if doc.get("vacuous") else "")
            if isinstance(theorem, float) else "Theorem 1 not computed",
            f"proved interval {_interval_text(_proved_interval(doc))}"
            if doc.get("imdp") else "proved interval not computed"]
    return f"{command}: {'; '.join(said)} (the whole JSON document: {path.name})"


class _StepFailed(Exception):
    """A demo step failed: nothing is written."""

    def __init__(self, code: int) -> None:
        super().__init__(f"a demo step exited with status {code}")
        self.code = code


def _steps(folder: Path, out: Path, scenario: Scenario, shipped: bool) -> list[list[str]]:
    spec = str(folder / scenario.spec)
    lib, key, plan = str(out / "library"), str(out / "key"), str(out / "plan.dsse")
    cert = f"{lib}/certificate.json"
    first = (["check-library", lib, "--spec", spec, "--workers", "2"] if shipped
             else scenario.train_argv(folder, lib))
    return [
        first,
        ["check-certificate", cert, "--library", lib, "--spec", spec, "--workers", "2"],
        ["keygen", "-o", key],
        ["plan", spec, "--library", lib, "--certificate", cert, "--key", key, "-o", plan],
        ["verify-plan", plan, "--public-key", f"{key}.pub", "--spec", spec, "--library", lib,
         "--certificate", cert, "--recheck", "--workers", "2"],
        ["bound", spec, "--library", lib, "--certificate", cert, "--plan", plan,
         "--public-key", f"{key}.pub", "--json", *scenario.bound_options],
        ["simulate", plan, "--library", lib, "--spec", spec, "--public-key", f"{key}.pub",
         "--episodes", str(scenario.runs), "--plot", str(out / "trajectories.png"),
         "--value-plot", str(out / "values.png"), "--summary", str(out / "simulation.json")],
    ]


ROBOT = "robot2d_fine.toml"  # the proved-interval scenario (20 x 20 cells, 10 x 10 inputs)
ROBOT_RUNS = 2000


def _robot_steps(folder: Path, out: Path) -> list[tuple[list[str], str | None]]:
    """The proved interval end to end, each step with the file (under ``robot/``) that
    keeps its --json output: the robust bound over every partition (no library),
    constant networks for exactly the pairs its policy runs, certified, a robust plan
    over them (signed only once the checker confirmed its bounds), verified and
    re-derived, bounded (Theorem 1 beside the interval) and simulated with the checker's
    interval beside the rate."""
    spec, d, key = str(folder / ROBOT), out / "robot", out / "key"
    lib, plan = str(d / "library"), str(d / "plan.dsse")
    cert, pub = f"{lib}/certificate.json", f"{key}.pub"
    return [
        (["bound", spec, "--all-pairs", "--pairs-out", str(d / "pairs.json"), "--json"],
         "bound_all_pairs.json"),
        (["random-library", spec, "--constant", "--pairs", str(d / "pairs.json"), "-o", lib],
         None),
        (["check-library", lib, "--spec", spec, "--workers", "2"], None),
        (["plan", spec, "--robust", "--library", lib, "--certificate", cert, "--key",
          str(key), "-o", plan], None),
        (["verify-plan", plan, "--public-key", pub, "--spec", spec, "--library", lib,
          "--certificate", cert, "--recheck"], None),
        (["bound", spec, "--library", lib, "--certificate", cert, "--plan", plan,
          "--public-key", pub, "--json"], "bound.json"),
        (["simulate", plan, "--library", lib, "--spec", spec, "--public-key", pub,
          "--certificate", cert, "--episodes", str(ROBOT_RUNS), "--plot",
          str(d / "trajectories.png"), "--summary", str(d / "simulation.json")], None),
    ]


def _dfa_lines(folder: Path) -> list[str]:
    """The example mission formulas, compiled (a quick look at the logic front end), for
    the report."""
    lines = ["## Example formulas and their minimal DFAs", "",
             "| formula | DFA states |", "|---|---|"]
    for name, text, alphabet in load_formulas(folder / "formulas.toml"):
        lines.append(f"| {name}: `{text}` | {compile_dfa(text, alphabet).n_states} |")
    return [*lines, ""]


def copy_pretrained(source: Path, lib: Path) -> None:
    """The shipped networks (untrusted input: check-library certifies them here)."""
    lib.mkdir(parents=True)
    for name in PRETRAINED_FILES:
        try:
            data = read_limited(source / name, 1 << 28)
        except (OSError, ValueError) as exc:
            raise SpecError(f"cannot read the shipped library file {source / name}: {exc}",
                            hint="reinstall nsverify, or run nsverify demo --train.") from None
        write_atomic(lib / name, data)


def run_demo(specs: str | None, out: str = "nsverify-demo", quick: bool = False,
             train: bool = False, force: bool = False) -> int:
    folder = Path(specs) if specs else default_specs_dir()
    target = Path(out)
    check_outputs(file_input("the specs folder", folder),
                  folder_output("--out", out, ("key", "key.pub"), key=True), force)
    console = make_console()
    scenario = QUICK if quick else FULL
    load_formulas(folder / "formulas.toml")  # a broken specs folder fails here, first
    start = time.perf_counter()
    try:
        with replace_folder(target) as stage:
            _run_steps(folder, stage, target, scenario, train, console, start)
    except _StepFailed as failed:
        return failed.code
    console.print(f"demo done in {time.perf_counter() - start:.0f} s: {target}/report.md, "
                  f"{target}/trajectories.png, {target}/values.png")
    return 0


def _run_steps(folder: Path, stage: Path, target: Path, scenario: Scenario, train: bool,
               console: Console, start: float) -> None:
    """Every step into ``stage``, then the report (:class:`_StepFailed` if a step fails)."""
    log = _Log([], (str(stage), str(target)))
    shipped = scenario.pretrained is not None and not train
    if shipped:
        copy_pretrained(folder / str(scenario.pretrained), stage / "library")
    for argv in _steps(folder, stage, scenario, shipped):
        capture = stage / "bound.json" if argv[0] == "bound" else None
        _step(log, console, argv, capture, (stage, target), argv[0] in ("train", "bound"))
    if scenario.robot:
        (stage / "robot").mkdir()
        for argv, kept in _robot_steps(folder, stage):
            capture = None if kept is None else stage / "robot" / kept
            _step(log, console, argv, capture, (stage, target), False)
    report = _report(folder, stage, scenario, log, time.perf_counter() - start, shipped)
    write_atomic(stage / "report.md", report.encode())


def _step(log: _Log, console: Console, argv: list[str], capture: Path | None,
          shown: tuple[Path, Path], may_fail: bool) -> None:
    """Run one step; a failure (unless ``may_fail``) stops the demo, writing nothing."""
    code = log.run(console, argv, capture)
    if code != 0 and not may_fail:
        line = " ".join(argv).replace(str(shown[0]), str(shown[1]))
        console.print(styled("demo step failed", "red", f": nsverify {line} -> {code}; "
                                                        "nothing written"))
        raise _StepFailed(code)


def _numbers(folder: Path, out: Path, scenario: Scenario) -> dict[str, Any]:
    """V̂_0, the bound and the simulated rate, as the commands wrote them."""
    from nsverify.spec import load_task

    sim = json.loads((out / "simulation.json").read_text())
    return {"task": load_task(folder / scenario.spec), "value_min": sim["value_min"],
            "mean_value": sim["value_mean_over_runs"], "bound": sim["bound_theorem1"],
            "rate": sim["rate"], "interval": tuple(sim["clopper_pearson_95"]),
            "training": _training(out / "library"), "failures": sim.get("failures", {})}


def _training(lib: Path) -> dict[str, Any]:
    try:
        return dict(json.loads((lib / "training.json").read_text())["summary"])
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _hashes(out: Path) -> list[tuple[str, str]]:
    names = ["library/manifest.json", "library/weights.safetensors",
             "library/certificate.json", "library/training.json", "plan.dsse", "key.pub",
             "bound.json", "simulation.json", "trajectories.png", "values.png",
             *(f"robot/{name}" for name in (
                 "bound_all_pairs.json", "pairs.json", "library/manifest.json",
                 "library/weights.safetensors", "library/certificate.json", "plan.dsse",
                 "bound.json", "simulation.json", "trajectories.png"))]
    return [(n, sha256_hex((out / n).read_bytes())) for n in names if (out / n).is_file()]


def _origin(out: Path, scenario: Scenario, shipped: bool) -> list[str]:
    """Where the library came from: trained here, or shipped and certified here."""
    train = " ".join(["nsverify", *scenario.train_argv(Path("specs"), "LIB")])
    if not shipped:
        return ["## Library", "", f"Trained in this run: `{train}`.", ""]
    digest = sha256_hex((out / "library" / "weights.safetensors").read_bytes())
    return ["## Library", "",
            f"Not trained in this run: training takes minutes on 2 cores, beyond the "
            f"demo's budget.  The networks are the shipped output of `{train}` "
            f"(`specs/{scenario.pretrained}`, weights sha256 `{digest}`), with no "
            "certificate: `check-library` certified them in this run and "
            "`check-certificate` checked that certificate exactly.  "
            "`nsverify demo --train` trains them instead.", ""]


def _report(folder: Path, out: Path, scenario: Scenario, log: _Log, seconds: float,
            shipped: bool) -> str:
    figures = _numbers(folder, out, scenario)
    task, bound = figures["task"], figures["bound"]
    low, high = figures["interval"]
    formal = "not certified" if bound is None else (
        "vacuous (the bound is >= 1)" if bound >= 1
        else floor_text(Fraction(figures["value_min"]) - Fraction(bound)))
    lines = [f"# nsverify demo: {task.name}", "",
             f"Run on {platform.node()} ({platform.machine()}), {time.strftime('%Y-%m-%d %H:%M')}"
             f", {seconds:.0f} s in all.", "",
             f"Task: `{task.formula}`, H = {task.horizon}, p = {task.probability}; "
             f"{task.state_grid.n_cells} cells x {task.controller_grid.n_partitions} "
             f"partitions; {len(task.x0)} initial cells.", "",
             "## The three numbers", "",
             "| quantity | value | what it is |", "|---|---|---|",
             f"| V̂_0 (smallest over the initial cells) | {figures['value_min']:.4f} | the "
             "abstract model's value: computed, not a guarantee |",
             f"| V̂_0 averaged over the simulated start cells | {figures['mean_value']:.4f} | the "
             "same, weighted as the runs start |",
             f"| formal lower bound V̂_0 - H·Z·Δ^NN (Theorem 1) | {formal} | proved under the "
             "model's assumptions (docs/guarantees.md) |",
             f"| simulated satisfaction, {scenario.runs} runs | {figures['rate']:.4f}, 95% "
             f"Clopper-Pearson [{low:.4f}, {high:.4f}] | estimated on the true kernel |",
             *_dubins_proved_row(out / "bound.json"), ""]
    lines += _failure_lines(figures["failures"], scenario.runs)
    lines += _origin(out, scenario, shipped)
    lines += _training_lines(figures["training"])
    if scenario.robot:
        lines += _robot_lines(folder, out) + _dubins_lines(out / "bound.json")
    lines += _dfa_lines(folder)
    lines += ["## Commands", "", "| command | exit | seconds |", "|---|---|---|"]
    lines += [f"| `nsverify {cmd}` | {code} | {secs:.1f} |" for cmd, code, secs in log.rows]
    lines += ["", "## Artifacts", "", "| file | sha256 |", "|---|---|"]
    lines += [f"| {name} | `{digest}` |" for name, digest in _hashes(out)]
    lines += ["", "![closed-loop runs](trajectories.png)", "",
              "![V̂_0 per cell](values.png)", ""]
    return "\n".join(lines)


def _failure_lines(failures: dict[str, int], runs: int) -> list[str]:
    """The failed runs by cause (nsverify.planning.simulate.failure_causes)."""
    failed = sum(failures.values())
    if not failed:
        return []
    rows = [f"| {cause} | {count} |" for cause, count in failures.items()]
    return ["## Why runs failed", "", f"{failed} of the {runs} runs failed; by cause (the "
            "first that holds, replayed from each run's trajectory):", "",
            "| cause | runs |", "|---|---|", *rows, "",
            "A run that reaches a cell without a network stops there: the plan over the "
            "library's verified pairs gave that cell V̂ = 0.  `plan --all-pairs` with "
            "`simulate --transfer` trains such networks at runtime (Alg. 5).", ""]


def _read_json(path: Path) -> Any:
    """A JSON document a step of this run wrote (None if the step wrote none)."""
    try:
        return json.loads(path.read_text("utf-8"))
    except (OSError, ValueError):
        return None


def _proved_interval(doc: Any) -> tuple[float, float] | None:
    """The smallest proved lower and the largest proved upper bound over the initial
    cells of a ``bound --json`` document (None when nothing is proved)."""
    rows = doc.get("initial", []) if isinstance(doc, dict) else []
    lows, highs = [r.get("sound_lower") for r in rows], [r.get("sound_upper") for r in rows]
    if not rows or None in lows or None in highs:
        return None
    return min(lows), max(highs)


def _interval_text(interval: tuple[float, float] | None) -> str:
    return "not proved" if interval is None else \
        f"[{floor_text(interval[0], 4)}, {ceil_text(interval[1], 4)}]"


def _dubins_proved_row(path: Path) -> list[str]:
    interval = _proved_interval(_read_json(path))
    if interval is None:
        return ["| proved interval (IMDP) | not computed (`bound --no-interval`) | see "
                "below: at this grid it proves nothing useful |"]
    return [f"| proved interval (IMDP; smallest lower, largest upper over the initial cells) "
            f"| {_interval_text(interval)} | proved under the model's assumptions, the "
            "trusted checker's numbers (see below) |"]


def _robot_lines(folder: Path, out: Path) -> list[str]:
    """The proved-interval scenario: the robust bound without a library, then over the
    constant networks of the pairs it runs, beside V̂_0, Theorem 1 and the simulation."""
    from nsverify.spec import load_task

    task, d = load_task(folder / ROBOT), out / "robot"
    every, mine = _read_json(d / "bound_all_pairs.json"), _read_json(d / "bound.json")
    sim, pairs = _read_json(d / "simulation.json"), len(_read_json(d / "pairs.json"))
    proved = _proved_interval(mine)
    theorem = "vacuous (the bound is >= 1)" if mine["vacuous"] else \
        floor_text(min(r["lower_bound"] for r in mine["initial"]))
    inside = proved is not None and proved[0] <= sim["rate"] <= proved[1]
    low, high = sim["clopper_pearson_95"]
    return [
        f"## A proved, non-vacuous guarantee: the 2-D robot (`specs/{ROBOT}`)", "",
        f"`{task.formula}`, H = {task.horizon}: x' = x + 10 u + w, w ~ N(0, 0.75 I), "
        f"{task.state_grid.n_cells} cells of 1 m, {task.controller_grid.n_partitions} thin "
        f"input partitions (u nearly constant); {len(task.x0)} initial cells in the far "
        "corner, the obstacle on the straight line to the goal.  Every number marked proved "
        "is the trusted checker's re-derivation of the interval abstraction "
        "(docs/guarantees.md).", "",
        "| quantity | value | what it is |", "|---|---|---|",
        f"| proved interval, robust policy over every partition, no library (`bound "
        f"--all-pairs`) | {_interval_text(_proved_interval(every))} | proved for that policy "
        f"run with any networks certified into the {pairs} pairs it runs (u anywhere in "
        "each partition); its lower end also for the robust plan over them |",
        f"| proved interval, robust plan over {pairs} constant networks certified here "
        f"(`plan --robust`) | {_interval_text(proved)} | proved under the model's "
        "assumptions: each network's own output range, not its partition's |",
        f"| V̂_0 of the robust plan (smallest over the initial cells) | "
        f"{min(r['value'] for r in mine['initial']):.4f} | the point model's value: "
        "computed, not a guarantee |",
        f"| formal lower bound V̂_0 - H·Z·Δ^NN (Theorem 1) | {theorem} | proved, and here "
        "vacuous |",
        f"| simulated satisfaction, {sim['runs']} runs | {sim['rate']:.4f}, 95% "
        f"Clopper-Pearson [{low:.4f}, {high:.4f}] | estimated on the true kernel: "
        f"{'inside' if inside else 'OUTSIDE'} the proved interval |", "",
        "![closed-loop runs of the robot](robot/trajectories.png)", ""]


def _dubins_lines(path: Path) -> list[str]:
    """Why the Dubins scenario's proved interval is not worth computing at its grid (and
    what it says when it was computed, e.g. ``bound`` without ``--no-interval``)."""
    interval = _proved_interval(_read_json(path))
    said = ("The demo's `bound --no-interval` does not compute the Dubins plan's proved "
            "interval, because on this grid it is expected to be loose" if interval is None
            else f"`bound` proves {_interval_text(interval)} for the Dubins plan's initial "
                 "cells")
    return ["## The Dubins scenario's proved interval", "",
            f"{said}: a cell (0.5 m) is wider than a step (0.3 m) and the noise small "
            "(σ = 0.05 m), so the mean of a step from a cell can lie well inside that same "
            "cell; the abstraction forgets where in the cell the car is, so its adversary "
            "may keep the car in its cell step after step.  `nsverify bound` without "
            "`--no-interval` computes it (the longest step on this grid).  V̂_0 and the simulated "
            "rate above are estimates; a non-vacuous proved bound needs cells narrower "
            "than a step: grid refinement, `nsverify adapt`, whose rounds stop when the "
            "proved bound reaches p (docs/guarantees.md, \"What refinement buys\").  For "
            "the car that means cells below 0.3 m on both planar axes (at least 4 times "
            "as many cells, each with new networks to train), beyond the demo's budget.", ""]


def _training_lines(summary: dict[str, Any]) -> list[str]:
    if not summary:
        return []
    return ["## Training", "",
            f"{summary.get('trained')} networks trained, {summary.get('certified')} certified, "
            f"{summary.get('failed')} failed; mean cost J on held-out states: centre "
            f"controllers {_fmt(summary.get('mean_j_centre'))}, trained "
            f"{_fmt(summary.get('mean_j_trained'))}"
            " (estimates, not proved).", ""]


def _fmt(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)
