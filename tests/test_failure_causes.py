"""Why runs failed (nsverify.planning.simulate.failure_causes), on hand-made runs."""

from __future__ import annotations

import numpy as np

from nsverify.planning.simulate import CAUSES, Simulation, failure_causes
from nsverify.spec import loads_task

SPEC = """
name = "line"
[state_space]
lower = [0.0]
upper = [4.0]
cells = [8]
[controller_space]
lower = [[-0.5, -1.0]]
upper = [[0.5, 1.0]]
cells = [[2, 2]]
[dynamics]
model = "integrator"
params = { B = [[1.0]] }
noise_std = [0.1]
[propositions]
goal = [ { lower = [3.5], upper = [4.0] } ]
obs = [ { lower = [2.0], upper = [2.5] } ]
[task]
formula = "F[0,3] goal & G[0,3] !obs"
horizon = 3
initial = [ { lower = [0.0], upper = [1.0] } ]
probability = 0.5
"""


class Runtime:
    """The runtime's stops as failure_causes reads them: the plan's DFA state counts the
    steps taken, and the cell [3, 3.5) has no network."""

    def start(self, x: np.ndarray) -> np.ndarray:
        return np.zeros(len(x), dtype=np.int64)

    def advance(self, s: np.ndarray, x_next: np.ndarray) -> np.ndarray:
        return s + 1  # type: ignore[no-any-return]

    def dead(self, s: np.ndarray) -> np.ndarray:
        return np.zeros(len(s), dtype=bool)

    def stranded(self, x: np.ndarray, s: np.ndarray, k: int) -> np.ndarray:
        return (x[:, 0] >= 3.0) & (x[:, 0] < 3.5)  # type: ignore[no-any-return]


def test_each_cause_is_named_and_every_failed_run_has_one() -> None:
    task = loads_task(SPEC)
    nan = np.nan
    runs = np.array([[0.5, 1.5, 2.2, 2.8],   # through the obstacle (true labels)
                     [0.5, 1.5, nan, nan],   # stopped with no stop of the runtime: left X
                     [0.5, 2.9, 3.2, nan],   # stopped in the cell without a network
                     [0.5, 0.6, 0.7, 0.8],   # still running at step H
                     [0.5, 1.8, 3.0, 3.6],   # satisfied: not counted
                     [0.5, 1.0, 1.5, 1.9]])  # still running at step H
    sim = Simulation(runs[:, :, None], np.array([False] * 4 + [True, False]),
                     np.zeros(6, dtype=np.int64))
    counts = failure_causes(task, Runtime(), sim)  # type: ignore[arg-type]
    assert list(counts) == list(CAUSES)
    assert counts == {"met a region the formula avoids": 1, "left X": 1,
                      "reached a cell without a network": 1, "ran out of the horizon": 2}
    assert sum(counts.values()) == int((~sim.success).sum())


def test_the_plot_marks_the_first_goal_visit_not_the_end() -> None:
    from nsverify.report.plots import _first_goal

    task = loads_task(SPEC)
    run = np.array([[0.5], [3.0], [3.6], [3.9], [3.2], [np.nan]])
    assert _first_goal(task, run)[0] == 3.6  # type: ignore[index]
    assert _first_goal(task, np.array([[0.5], [1.0]])) is None


def test_an_obstacle_the_formula_allows_at_that_step_is_not_the_cause() -> None:
    task = loads_task(SPEC.replace("G[0,3] !obs", "G[2,3] !obs"))
    runs = np.array([[0.5, 2.2, 1.5, 1.0],    # in obs at step 1 only: allowed there
                     [0.5, 1.5, 2.2, 2.8]])   # in obs at step 2: forbidden
    sim = Simulation(runs[:, :, None], np.array([False, False]), np.zeros(2, dtype=np.int64))
    counts = failure_causes(task, Runtime(), sim)  # type: ignore[arg-type]
    assert counts["met a region the formula avoids"] == 1
    assert counts["ran out of the horizon"] == 1
