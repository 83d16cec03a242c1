"""Lifelong runs: the planner's fence, the executor's holds and delays, the baselines."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from attnplan.lifelong.problem import Delays, LifelongProblem, Task, load_lifelong
from attnplan.lifelong.planner import StepPlanner
from attnplan.mapf.pibt import hold
from attnplan.lifelong.run import _DelayDrawer, run_lifelong
from attnplan.mapf.graph import grid_graph
from attnplan.workspace.grid import empty_grid, with_rectangles

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "lifelong"


def _positions(record: dict, duration: int) -> np.ndarray:
    """(duration + 1, robots) cells as x * 1000 + y, from the record's moves."""
    out = np.empty((duration + 1, len(record["robots"])), np.int64)
    for r, robot in enumerate(record["robots"]):
        moves = robot["moves"]
        for (t, x, y), nxt in zip(moves, moves[1:] + [[duration + 1, 0, 0]]):
            out[t : nxt[0], r] = x * 1000 + y
    return out


def test_a_fenced_robot_is_never_pushed_into_a_dangerous_cell():
    """Row of 4 cells, the rightmost dangerous: robot 0 at cell 1 heads left to cell 0;
    robot 1, fenced, sits at cell 0 wanting cell 1... PIBT may push it only to safe cells,
    so it goes nowhere but stays out of cell 3 even when pushed along the row."""
    grid = with_rectangles(empty_grid(4, 1, 4), dangerous=[[3, 0, 3, 0]])
    graph = grid_graph(grid)
    danger = grid.dangerous[graph.ys, graph.xs]
    planner = StepPlanner(graph, danger, 2, seed=0)
    here = np.array([1, 2])  # robot 0 at x=1 heading for x=3 (through robot 1), robot 1 at x=2 heading for x=3
    planner.set_goals(np.array([3, 3]))
    for fenced in ([False, True], [True, True]):
        q = planner.step(here, np.array([0, 1]), np.array(fenced))
        for i in np.nonzero(fenced)[0]:
            assert not danger[q[i]] or q[i] == here[i]
    q = planner.step(here, np.array([1, 0]), np.array([False, False]))
    assert q[1] == 3  # unfenced, it goes in


def test_robots_behind_a_robot_that_stands_stand_too():
    here = np.array([0, 1, 2, 5])
    q_to = np.array([1, 2, 3, 6])  # a train following 2 -> 3, and an independent robot
    stay = np.array([False, False, True, False])  # the head is delayed
    assert hold(here, q_to, stay, 8).tolist() == [0, 1, 2, 6]
    assert hold(here, q_to, np.zeros(4, bool), 8).tolist() == [1, 2, 3, 6]


def test_lorr_delays_follow_their_model():
    grid = empty_grid(4, 4, 4)
    base = LifelongProblem(grid, ("a", "b"), ((0, 0), (3, 3)), (None, None), (Task(((1, 1),)),), 1, 0)
    always = _DelayDrawer(LifelongProblem(**{**base.__dict__, "delays": Delays(p_delay=1.0, min_delay=3, max_delay=3)}), 2, 0)
    assert always.delayed(0).all() and always.delayed(2).all()
    assert always.until.tolist() == [3, 3]  # drawn at 0 for 3 ticks: free again at 3, then drawn again
    never = _DelayDrawer(base, 2, 0)
    assert not any(never.delayed(t).any() for t in range(10))


def test_attention_planning_beats_the_operator_unaware_baseline_and_nears_unlimited_operators():
    """One operator, a zone across the middle aisles: on every seed planning with the
    operator finishes more tasks than planning without it (robots then queue at the zone),
    and over five seeds the median is within 25% of as many operators as robots."""
    problem = load_lifelong(EXAMPLES / "aisles-danger.yaml")
    got = {mode: [run_lifelong(problem, 400, seed=seed, mode=mode).metrics for seed in range(5)] for mode in ("attention", "unlimited", "unaware")}
    finished = {mode: [m["tasks_finished"] for m in runs] for mode, runs in got.items()}
    assert all(a > b for a, b in zip(finished["attention"], finished["unaware"])), finished
    assert np.median(finished["attention"]) > 2 * np.median(finished["unaware"]), finished
    assert np.median(finished["attention"]) >= 0.75 * np.median(finished["unlimited"]), finished
    assert all(m["waiting_for_operator"] == 0 for m in got["unlimited"]) and all(m["waiting_for_operator"] > 0 for m in got["attention"])


def test_a_run_keeps_robots_apart_and_watched_and_counts_what_it_did():
    """Read back from the record alone: no two robots in a cell, no swaps, every robot in a
    dangerous cell watched; the tasks the metrics count are the ones with every errand done."""
    problem = load_lifelong(EXAMPLES / "aisles-danger.yaml")
    duration = 300
    run = run_lifelong(problem, duration, seed=2)
    cells = _positions(run.record, duration)
    for t in range(duration + 1):
        assert len(set(cells[t])) == cells.shape[1]
    for t in range(1, duration + 1):
        moved = cells[t] != cells[t - 1]
        back = {(a, b) for a, b, m in zip(cells[t - 1], cells[t], moved) if m}
        assert not any((b, a) in back for a, b in back)
    danger = problem.grid.dangerous
    watched = {}
    for a in run.record["attention"]:
        watched.setdefault(a["robot"], []).append((a["start"], a["end"]))
    for r, robot in enumerate(run.record["robots"]):
        for t in range(duration):
            x, y = divmod(int(cells[t, r]), 1000)
            if danger[y, x] and cells[t + 1, r] == cells[t, r]:
                assert any(s <= t and t + 1 <= e for s, e in watched.get(robot["name"], ())), (robot["name"], t)
    done = [task for task in run.record["tasks"] if len(task["done"]) == len(task["errands"])]
    assert run.metrics["tasks_finished"] == len(done) > 20
