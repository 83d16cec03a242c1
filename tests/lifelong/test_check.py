"""The lifelong run checker: hand-checked records, random valid records (no false alarms), and
mutations of them that each break one rule (each must be caught, by its kind).

Random records are built from the rules themselves in plain Python (tick by tick, half-tick
by half-tick), independently of the checker's numpy: collision-free walks, attention that
covers every exposure exactly at the half-edge boundaries, tasks whose errands lie on the
robots' walks. Their times are multiples of 0.5 s, so the oracle below (half-tick slots)
judges supervision exactly, and mutations are checked against it.
"""

from __future__ import annotations

import copy
import json
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from attnplan.check_lifelong import FORMAT, LIMIT, check_run, load_run
from attnplan.errors import InputError
from attnplan.lifelong.problem import LifelongProblem, Task
from attnplan.model import Operator
from attnplan.workspace.grid import Zone, empty_grid, with_rectangles

RANDOM = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])


def kinds(violations: list[str]) -> set[str]:
    return {v.split(":", 1)[0] for v in violations}


def moves_of(cells: list[tuple[int, int]]) -> list[list[int]]:
    """A robot's cell at every tick as the record's moves: the first entry and every change."""
    out = [[0, *cells[0]]]
    for t in range(1, len(cells)):
        if cells[t] != cells[t - 1]:
            out.append([t, *cells[t]])
    return out


def cells_of(moves: list[list[int]], duration: int) -> list[tuple[int, int]]:
    cells = []
    for k, (t, x, y) in enumerate(moves):
        until = moves[k + 1][0] if k + 1 < len(moves) else duration + 1
        cells += [(x, y)] * (until - t)
    return cells


def record_of(problem: LifelongProblem, walks: list[list[tuple[int, int]]], attention, tasks, *, grace: float = 5.0) -> dict:
    duration = len(walks[0]) - 1
    finished = sum(len(t["done"]) == len(t["errands"]) for t in tasks)
    return {
        "format": FORMAT, "problem": "test", "duration": duration, "seed": 0, "shift_grace": grace,
        "robots": [{"name": n, "moves": moves_of(w)} for n, w in zip(problem.names, walks)],
        "attention": [{"operator": o, "robot": r, "start": float(s), "end": float(e)} for o, r, s, e in attention],
        "tasks": tasks,
        "metrics": {"tasks_finished": finished},
    }


# -- a hand-checked run ---------------------------------------------------------------------------

WELD = with_rectangles(empty_grid(8, 5, 4), dangerous=[[2, 0, 4, 4]], zones=[Zone(skill="weld", operators=2)])
CREW = (Operator("ann", frozenset({"weld"})), Operator("bob", frozenset({"weld"})), Operator("cy", frozenset({"weld"})), Operator("dee"))


def crossing() -> tuple[LifelongProblem, dict]:
    """r0 crosses the weld band (x 2..4) on row 0 during ticks 1..5: in danger over 1.5..4.5,
    watched by ann and bob; r1 crosses on row 2 from tick 6: 7.5..10.5, ann (3 s after r0,
    the switch time is 1) and cy. r2 stays out. Four tasks through a pool of 2 (cycled)."""
    problem = LifelongProblem(
        WELD, ("r0", "r1", "r2"), ((0, 0), (0, 2), (7, 4)), (None, None, None),
        (Task(((7, 0),)), Task(((3, 2), (7, 2)))), 2, 4, CREW, 1.0,
    )
    duration = 14
    r0 = [(min(t, 7), 0) for t in range(duration + 1)]
    r1 = [(min(max(t - 6, 0), 7), 2) for t in range(duration + 1)]
    r2 = [(7, 4)] * (duration + 1)
    attention = [("ann", "r0", 1.5, 4.5), ("bob", "r0", 1.5, 4.5), ("ann", "r1", 7.5, 10.5), ("cy", "r1", 7.5, 10.5)]
    tasks = [
        {"id": 0, "errands": [[7, 0]], "revealed": 0, "robot": "r0", "done": [7]},
        {"id": 1, "errands": [[3, 2], [7, 2]], "revealed": 0, "robot": "r1", "done": [9, 13]},
        {"id": 2, "errands": [[7, 0]], "revealed": 7, "robot": None, "done": []},
        {"id": 3, "errands": [[3, 2], [7, 2]], "revealed": 13, "robot": None, "done": []},
    ]
    return problem, record_of(problem, [r0, r1, r2], attention, tasks)


def test_a_hand_checked_run_is_valid():
    problem, record = crossing()
    assert check_run(problem, record) == []


def test_the_half_edge_rule_at_its_boundaries():
    problem, record = crossing()
    for k, (start, end) in enumerate([(1.5 + 1e-6, 4.5), (1.5, 4.5 - 1e-6), (2.0, 4.5), (1.5, 4.0)]):
        broken = copy.deepcopy(record)
        broken["attention"][1].update(start=start, end=end)
        found = check_run(problem, broken)
        assert kinds(found) == {"supervision"}, (k, found)
        assert "robot r0" in found[0] and "but 1 do" in found[0], found
    # Within the tolerance (1e-9 relative) is on the boundary.
    close = copy.deepcopy(record)
    close["attention"][1].update(start=1.5 + 1e-12, end=4.5 - 1e-12)
    assert check_run(problem, close) == []
    # One operator's watch split in two touching entries is one watch.
    split = copy.deepcopy(record)
    split["attention"][1]["end"] = 3.0
    split["attention"].append({"operator": "bob", "robot": "r0", "start": 3.0, "end": 4.5})
    assert check_run(problem, split) == []
    # Two entries of one operator are one watcher, not two.
    twice = copy.deepcopy(record)
    twice["attention"][1]["operator"] = "ann"
    assert "supervision" in kinds(check_run(problem, twice))


def test_parked_in_a_zone_from_the_start_to_the_end():
    problem = LifelongProblem(WELD, ("r0",), ((3, 1),), ("heavy",), (Task(((3, 1),)),), 1, 2,
                              (Operator("a", frozenset({"weld", "heavy"})), Operator("b", frozenset({"weld", "heavy"}))))
    walk = [(3, 1)] * 6
    tasks = [{"id": 0, "errands": [[3, 1]], "revealed": 0, "robot": "r0", "done": [0]},
             {"id": 1, "errands": [[3, 1]], "revealed": 0, "robot": "r0", "done": [4]}]
    record = record_of(problem, [walk], [("a", "r0", 0.0, 5.0), ("b", "r0", 0.0, 5.0)], tasks)
    assert check_run(problem, record) == []
    short = copy.deepcopy(record)
    short["attention"][0]["end"] = 4.5  # the instant at the run's end is exposed too
    assert kinds(check_run(problem, short)) == {"supervision"}
    late = copy.deepcopy(record)
    late["attention"][0]["start"] = 0.5
    assert kinds(check_run(problem, late)) == {"supervision"}
    # The robot's type is a skill its watchers need.
    typed = replace(problem, team=(Operator("a", frozenset({"weld"})), problem.team[1]))
    found = check_run(typed, record)
    assert kinds(found) == {"skill", "supervision"} and "heavy" in found[0]
    # A run of duration 0: the instant at tick 0.
    zero = record_of(problem, [[(3, 1)]], [("a", "r0", 0.0, 0.0), ("b", "r0", 0.0, 0.0)], tasks[:1])
    assert check_run(problem, zero) == []
    zero["attention"].pop()
    assert kinds(check_run(problem, zero)) == {"supervision"}


def test_a_move_between_zones_asks_each_half_of_its_own_cell():
    grid = with_rectangles(empty_grid(6, 3, 4), dangerous=[[1, 0, 2, 2], [3, 0, 3, 2]],
                           zones=[Zone(skill="weld", operators=2), Zone(skill="weld", operators=1)])
    crew = (Operator("a", frozenset({"weld"})), Operator("b", frozenset({"weld"})))
    problem = LifelongProblem(grid, ("r0",), ((0, 1),), (None,), (Task(((5, 1),)),), 1, 2, crew)
    walk = [(min(t, 5), 1) for t in range(7)]  # cells 1, 2 (k = 2) at ticks 1, 2; cell 3 (k = 1) at tick 3
    tasks = [{"id": 0, "errands": [[5, 1]], "revealed": 0, "robot": "r0", "done": [5]}]
    record = record_of(problem, [walk], [("a", "r0", 0.5, 3.5), ("b", "r0", 0.5, 2.5)], tasks)
    assert check_run(problem, record) == []
    for end in (2.4, 2.0):
        broken = copy.deepcopy(record)
        broken["attention"][1]["end"] = end
        found = check_run(problem, broken)
        assert kinds(found) == {"supervision"} and f"{end:g}..2.5" in found[0], found


def test_each_rule_on_the_hand_checked_run():
    problem, record = crossing()

    def broken(change) -> set[str]:
        mutated = copy.deepcopy(record)
        change(mutated)
        return kinds(check_run(problem, mutated))

    def teleport(r):
        r["robots"][0]["moves"][3] = [3, 5, 0]
    assert "move" in broken(teleport)

    def share(r):  # r2 walks into r0's final cell
        r["robots"][2]["moves"] = [[0, 7, 4], [1, 7, 3], [2, 7, 2], [3, 7, 1], [8, 7, 0]]
    assert broken(share) == {"collision"}

    def moved_start(r):
        r["robots"][2]["moves"][0] = [0, 6, 4]
    assert "start" in broken(moved_start)

    walls = replace(problem, grid=with_rectangles(WELD, obstacles=[[7, 3, 7, 3]]))
    mutated = copy.deepcopy(record)
    mutated["robots"][2]["moves"] += [[1, 7, 3]]
    found = check_run(walls, mutated)
    assert kinds(found) == {"move"} and "blocked cell [7, 3]" in found[0], found

    def no_first(r):
        r["robots"][0]["moves"].pop(0)
    assert "start" in broken(no_first)

    def cut(r):
        r["attention"][0]["end"] = 4.0
    assert broken(cut) == {"supervision"}

    def drop(r):
        del r["attention"][1]
    assert broken(drop) == {"supervision"}

    def unskilled(r):
        r["attention"][1]["operator"] = "dee"
    assert broken(unskilled) == {"skill", "supervision"}

    def busy(r):
        r["attention"].append({"operator": "cy", "robot": "r2", "start": 8.0, "end": 9.0})
    assert broken(busy) == {"overlap"}

    def hurried(r):
        r["attention"][2]["start"] = 4.9  # 0.4 s after r0: less than the switch time 1
        r["attention"][2]["end"] = 10.5
    assert broken(hurried) == {"switch"}

    def unknown(r):
        r["attention"][0]["operator"] = "zed"
    assert "attention" in broken(unknown)

    def backwards(r):
        r["attention"][3].update(start=10.5, end=7.5)
    assert "attention" in broken(backwards)

    def elsewhere(r):
        r["tasks"][1]["done"][0] = 10
    assert broken(elsewhere) == {"errand"}

    def count(r):
        r["metrics"]["tasks_finished"] = 3
    assert broken(count) == {"metrics"}

    def pool(r):
        r["tasks"][3]["revealed"] = 12
    assert broken(pool) == {"pool"}

    def errands(r):
        r["tasks"][2]["errands"] = [[7, 1]]
    assert broken(errands) == {"task"}

    def ids(r):
        r["tasks"][2]["id"] = 5
    assert broken(ids) == {"task"}

    def robot_changed(r):
        r["tasks"][0]["robot"] = "r2"
    assert "errand" in broken(robot_changed)

    def no_robot(r):
        r["tasks"][0]["robot"] = None
    assert "errand" in broken(no_robot)

    def also_task_2(r):  # r0 finishes task 0 at (7, 0) at tick 7 and does task 2 there at once: allowed
        r["tasks"][2].update(robot="r0", done=[7])
    assert broken(also_task_2) == {"metrics"}

    def before_reveal(r):
        r["tasks"][2].update(robot="r0", done=[7], revealed=8)
        r["metrics"]["tasks_finished"] = 3
    assert broken(before_reveal) == {"errand"}


def test_swaps_and_following():
    grid = empty_grid(3, 1, 4)
    problem = LifelongProblem(grid, ("a", "b"), ((0, 0), (1, 0)), (None, None), (Task(((0, 0),)),), 1, 0)
    swapped = record_of(problem, [[(0, 0), (1, 0)], [(1, 0), (0, 0)]], [], [])
    found = check_run(problem, swapped)
    assert kinds(found) == {"swap"} and "robots a and b swap" in found[0], found
    following = record_of(problem, [[(0, 0), (1, 0)], [(1, 0), (2, 0)]], [], [])
    assert check_run(problem, following) == []
    three = LifelongProblem(grid, ("a", "b", "c"), ((0, 0), (1, 0), (2, 0)), (None,) * 3, (Task(((0, 0),)),), 1, 0)
    crowd = record_of(three, [[(0, 0), (1, 0)], [(1, 0), (1, 0)], [(2, 0), (1, 0)]], [], [])
    found = check_run(three, crowd)
    assert kinds(found) == {"collision"} and "a and b and c" in found[0], found


def test_order_and_one_task_at_a_time():
    problem = LifelongProblem(empty_grid(8, 1, 4), ("r0",), ((0, 0),), (None,),
                              (Task(((2, 0), (5, 0))), Task(((3, 0), (7, 0)))), 2, 0)
    walk = [(min(t, 7), 0) for t in range(9)]
    good = [{"id": 0, "errands": [[2, 0], [5, 0]], "revealed": 0, "robot": "r0", "done": [2, 5]},
            {"id": 1, "errands": [[3, 0], [7, 0]], "revealed": 0, "robot": None, "done": []}]
    record = record_of(problem, [walk], [], good)
    assert check_run(problem, record) == []
    # r0 takes task 1 too and reaches its first errand (3, 0) at tick 3, before finishing task 0.
    interleaved = copy.deepcopy(record)
    interleaved["tasks"][1].update(robot="r0", done=[3, 7])
    interleaved["metrics"]["tasks_finished"] = 2
    found = check_run(problem, interleaved)
    assert kinds(found) == {"interleave"}, found
    # Errands done out of order.
    backwards = LifelongProblem(problem.grid, ("r0",), ((7, 0),), (None,), problem.tasks, 2, 0)
    walk_back = [(max(7 - t, 0), 0) for t in range(9)]
    bad = copy.deepcopy(good)
    bad[0]["done"] = [5, 2]
    found = check_run(backwards, record_of(backwards, [walk_back], [], bad))
    assert kinds(found) == {"order"}, found
    # The same errand cell twice may be done at one tick; two cells at one tick may not.
    same = LifelongProblem(problem.grid, ("r0",), ((0, 0),), (None,), (Task(((2, 0), (2, 0))),), 1, 0)
    tasks = [{"id": 0, "errands": [[2, 0], [2, 0]], "revealed": 0, "robot": "r0", "done": [2, 2]}]
    assert check_run(same, record_of(same, [walk], [], tasks)) == []


def test_release_times_and_shifts():
    grid = WELD
    crew = (Operator("a", frozenset({"weld"}), ((0.0, 3.0),)), Operator("b", frozenset({"weld"}), ((1.0, 10.0),)))
    problem = LifelongProblem(grid, ("r0",), ((0, 0),), (None,), (Task(((7, 0),), 0.0), Task(((0, 0),), 8.0)), None, 2, crew)
    walk = [(min(t, 7), 0) for t in range(13)]
    tasks = [{"id": 0, "errands": [[7, 0]], "revealed": 0, "robot": "r0", "done": [7]},
             {"id": 1, "errands": [[0, 0]], "revealed": 8, "robot": None, "done": []}]
    record = record_of(problem, [walk], [("a", "r0", 1.5, 4.5), ("b", "r0", 1.5, 4.5)], tasks, grace=2.0)
    assert check_run(problem, record) == []  # a ends 1.5 s after their shift: inside the grace
    for grace in (1.0, 0.0):
        found = check_run(problem, {**record, "shift_grace": grace})
        assert kinds(found) == {"shift"} and "operator a" in found[0]
    assert kinds(check_run(problem, {**record, "shift_grace": 90.0})) == {"record"}
    early = copy.deepcopy(record)
    early["tasks"][1]["revealed"] = 7
    assert kinds(check_run(problem, early)) == {"task"}
    missing = copy.deepcopy(record)
    missing["tasks"].pop()
    assert kinds(check_run(problem, missing)) == {"task"}


def test_a_huge_bad_record_prints_a_bounded_list():
    grid = empty_grid(4, 1, 4)
    problem = LifelongProblem(grid, ("a", "b"), ((0, 0), (3, 0)), (None, None), (Task(((0, 0),)),), 1, 0)
    record = record_of(problem, [[(0, 0)] * 1001, [(3, 0)] * 1001], [], [])
    record["robots"][1]["moves"] = [[0, 3, 0], [1, 2, 0], [2, 1, 0], [3, 0, 0]]  # joins a at tick 3 and stays
    found = check_run(problem, record)
    collisions = [v for v in found if v.startswith("collision")]
    assert len(collisions) == LIMIT + 1 and "998 in all" in collisions[-1]


# -- malformed files -----------------------------------------------------------------------------


@pytest.mark.parametrize(("change", "field"), [
    (lambda r: r.update(format="attnplan.lifelong-run/2"), "format"),
    (lambda r: r["robots"][0]["moves"].__setitem__(1, [1, 1]), "robots[0] (r0): moves[1]"),
    (lambda r: r["robots"][0]["moves"].__setitem__(1, [1, 1.5, 0]), "robots[0] (r0): moves[1]"),
    (lambda r: r["robots"][0]["moves"].__setitem__(1, [1, True, 0]), "robots[0] (r0): moves[1]"),
    (lambda r: r["robots"][0]["moves"].__setitem__(1, "1 1 0"), "robots[0] (r0): moves[1]"),
    (lambda r: r["robots"][1].pop("moves"), "robots[1]: missing key 'moves'"),
    (lambda r: r.pop("attention"), "missing key 'attention'"),
    (lambda r: r["attention"][0].update(start="1.5"), "attention[0]: start"),
    (lambda r: r["tasks"][0].update(done=[7.5]), "tasks[0]: done[0]"),
    (lambda r: r["tasks"][0].update(errands=[[7, 0, 1]]), "tasks[0]: errands[0]"),
    (lambda r: r["tasks"][0].update(colour="red"), "tasks[0]: unknown key 'colour'"),
    (lambda r: r.update(duration=-1), "duration"),
    (lambda r: r.update(shift_grace=-1.0), "shift_grace"),
    (lambda r: r.update(metrics={"tasks_finished": "two"}), "metrics: tasks_finished"),
])
def test_malformed_files_are_input_errors_naming_the_field(tmp_path, change, field):
    problem, record = crossing()
    change(record)
    path = tmp_path / "run.json"
    path.write_text(json.dumps(record))
    with pytest.raises(InputError) as caught:
        load_run(path)
    message = str(caught.value)
    assert "\n" not in message and field in message and str(path) in message, message
    with pytest.raises(InputError):
        check_run(problem, record)


def test_load_run_reads_a_valid_file(tmp_path):
    problem, record = crossing()
    path = tmp_path / "run.json"
    path.write_text(json.dumps(record))
    assert check_run(problem, load_run(path)) == []


# -- random valid records -------------------------------------------------------------------------

SKILLED = frozenset({"weld", "heavy"})


def random_run(seed: int) -> tuple[LifelongProblem, dict, dict]:
    """A random valid problem and record, and what was built (walks, exposures) for mutations."""
    rng = np.random.default_rng(seed)
    width, height = int(rng.integers(6, 10)), int(rng.integers(4, 7))
    # Zone A (weld): rows 0..1 ask for two operators, the rest for one; zone B (no skill) apart from it.
    grid = with_rectangles(
        empty_grid(width, height, 4), obstacles=[[width - 1, height - 1, width - 1, height - 1]],
        dangerous=[[1, 0, 2, 1], [1, 2, 2, height - 1], [width - 2, 0, width - 2, height - 2]],
        zones=[Zone("weld", 2), Zone("weld", 1), Zone(None, 1)],
    )
    free = [(x, y) for y in range(height) for x in range(width) if not grid.blocked[y, x]]
    count = int(rng.integers(2, 6))
    picks = rng.choice(len(free), size=count, replace=False)
    starts = [free[p] for p in picks]
    types = [None if rng.random() < 0.6 else "heavy" for _ in range(count)]
    duration = int(rng.integers(0, 25)) if rng.random() < 0.1 else int(rng.integers(5, 30))
    walks = [[s] for s in starts]
    for t in range(duration):
        taken: dict[tuple[int, int], int] = {}
        order = rng.permutation(count)
        decided: dict[int, tuple[int, int]] = {}
        for r in order:
            here = walks[r][-1]
            options = [here] if rng.random() < 0.3 else []
            for dx, dy in [(1, 0), (-1, 0), (0, 1), (0, -1)]:
                c = (here[0] + dx, here[1] + dy)
                if not grid.inside(c) or grid.is_blocked(c) or c in taken:
                    continue
                holder = next((q for q in range(count) if walks[q][-1] == c), None)
                if holder is not None and (holder not in decided or decided[holder] == here):
                    continue  # it may stay (undecided), or it comes here: a swap
                options.append(c)
            if here not in taken:
                options.append(here)
            choice = options[int(rng.integers(len(options)))] if options else here
            decided[r], taken[choice] = choice, r
        for r in range(count):
            walks[r].append(decided[r])
    # Exposure, half-tick slot by slot (slot h = [h/2, (h+1)/2], owned by the cell at tick (h + 1) // 2).
    needs = []  # (robot, low, high, count, skills): maximal runs of exposed slots
    for r in range(count):
        slots = [grid.zone_at(walks[r][(h + 1) // 2]) for h in range(2 * duration)] if duration else [grid.zone_at(walks[r][0])]
        h = 0
        while h < len(slots):
            if slots[h] is None:
                h += 1
                continue
            j = h
            while j < len(slots) and slots[j] is not None:
                j += 1
            zones = slots[h:j]
            skills = frozenset(s for z in zones for s in (z.skill, types[r]) if s is not None)
            low, high = (h / 2, j / 2) if duration else (0.0, 0.0)
            needs.append((r, low, high, max(z.operators for z in zones), skills))
            h = j
    switch = float(rng.choice([0.0, 1.0, 2.5]))
    team = [Operator("novice"), Operator("welder", frozenset({"weld"}))]
    busy: dict[str, tuple[float, int]] = {}  # operator -> (end of last watch, robot)
    attention = []
    for r, low, high, k, skills in sorted(needs, key=lambda n: n[1]):
        chosen = []
        for o in team:
            if len(chosen) == k:
                break
            end, robot = busy.get(o.name, (-1e9, -1))
            if o.can_watch(skills) and low >= end + (0.0 if robot == r else switch):
                chosen.append(o.name)
        while len(chosen) < k:
            team.append(Operator(f"op {len(team)}", SKILLED))
            chosen.append(team[-1].name)
        for name in chosen:
            busy[name] = (high, r)
            if high - low >= 1.0 and rng.random() < 0.3:  # one watch as two touching entries
                middle = low + 0.5 * int(rng.integers(1, int((high - low) * 2)))
                attention += [(name, f"r{r}", low, middle), (name, f"r{r}", middle, high)]
            else:
                attention.append((name, f"r{r}", low, high))
    grace = 5.0
    for k, o in enumerate(team):  # some shifts that end up to the grace before the last watch ends
        mine = [(s, e) for n, _, s, e in attention if n == o.name]
        if mine and rng.random() < 0.4:
            last = max(e for _, e in mine)
            team[k] = replace(o, available=((min(s for s, _ in mine), max(last - float(rng.uniform(0, grace)), min(s for s, _ in mine) + 0.1)),))
    # Tasks: errands on the robots' walks, one task at a time; some unassigned.
    tasks = []
    for r in range(count):
        t = int(rng.integers(0, 3))
        while t <= duration and rng.random() < 0.8:
            n = int(rng.integers(1, 4))
            done = sorted(int(rng.integers(t, min(t + 6, duration) + 1)) for _ in range(n))
            done = [d for j, d in enumerate(done) if j == 0 or d > done[j - 1] or walks[r][d] == walks[r][done[j - 1]]]
            revealed = int(rng.integers(0, done[0] + 1))
            errands = [list(walks[r][d]) for d in done]
            if rng.random() < 0.2:
                done = done[: int(rng.integers(0, len(done)))]
                tasks.append({"errands": errands, "revealed": revealed, "robot": f"r{r}", "done": done})
                break
            tasks.append({"errands": errands, "revealed": revealed, "robot": f"r{r}", "done": done})
            t = done[-1] + 1
    for _ in range(int(rng.integers(0, 3))):
        tasks.append({"errands": [list(free[int(rng.integers(len(free)))])], "revealed": int(rng.integers(0, duration + 1)), "robot": None, "done": []})
    tasks.sort(key=lambda task: task["revealed"])
    for k, task in enumerate(tasks):
        task["id"] = k
    pooled = rng.random() < 0.7
    if pooled:
        def finish(task):
            return task["done"][-1] if len(task["done"]) == len(task["errands"]) else None

        most = max([sum(task["revealed"] <= t and (finish(task) is None or finish(task) > t) for task in tasks) for t in range(duration + 1)] + [1])
        problem_tasks = tuple(Task(tuple(map(tuple, task["errands"]))) for task in tasks) or (Task((free[0],)),)
        reveal = most
    else:
        problem_tasks = tuple(Task(tuple(map(tuple, task["errands"])), float(max(0, task["revealed"] - int(rng.integers(0, 2))))) for task in tasks)
        reveal = None
        if not problem_tasks:
            problem_tasks = (Task((free[0],), float(duration + 1)),)
    problem = LifelongProblem(grid, tuple(f"r{r}" for r in range(count)), tuple(starts), tuple(types), problem_tasks, reveal,
                              len(team), tuple(team), switch)
    record = record_of(problem, walks, attention, tasks, grace=grace)
    return problem, record, {"walks": walks, "needs": needs, "free": free, "rng": rng}


def oracle_unsupervised(problem: LifelongProblem, record: dict) -> bool:
    """Whether some exposed half-tick slot (times are multiples of 0.5) has fewer able watchers than it needs."""
    duration, crew = record["duration"], {o.name: o for o in problem.crew}
    for i, robot in enumerate(record["robots"]):
        cells = cells_of(robot["moves"], duration)
        slots = [(h / 2, (h + 1) / 2, cells[(h + 1) // 2]) for h in range(2 * duration)] if duration else [(0.0, 0.0, cells[0])]
        for low, high, cell in slots:
            zone = problem.grid.zone_at(cell)
            if zone is None:
                continue
            skills = frozenset(s for s in (zone.skill, problem.types[i]) if s is not None)
            watchers = {a["operator"] for a in record["attention"] if a["robot"] == robot["name"] and a["start"] <= low and a["end"] >= high
                        and a["operator"] in crew and crew[a["operator"]].can_watch(skills)}
            if len(watchers) < zone.operators:
                return True
    return False


@RANDOM
@given(st.integers(0, 2**32 - 1))
def test_random_valid_records_are_valid(seed):
    problem, record, _ = random_run(seed)
    assert not oracle_unsupervised(problem, record)
    assert check_run(problem, record) == []


def _cells(record, duration):
    return [cells_of(r["moves"], duration) for r in record["robots"]]


def _set_cells(record, walks):
    for robot, walk in zip(record["robots"], walks):
        robot["moves"] = moves_of(walk)


def teleport(problem, record, built):
    rng, duration = built["rng"], record["duration"]
    if duration < 1:
        return None
    walks = _cells(record, duration)
    r, t = int(rng.integers(len(walks))), int(rng.integers(1, duration + 1))
    far = [c for c in built["free"] if abs(c[0] - walks[r][t - 1][0]) + abs(c[1] - walks[r][t - 1][1]) >= 2]
    walks[r][t] = far[int(rng.integers(len(far)))]
    _set_cells(record, walks)
    return "move"


def share_a_cell(problem, record, built):
    rng, duration = built["rng"], record["duration"]
    walks = _cells(record, duration)
    a, b = rng.choice(len(walks), size=2, replace=False)
    t = int(rng.integers(0, duration + 1))
    walks[b][t] = walks[a][t]
    _set_cells(record, walks)
    return "collision"


def swap(problem, record, built):
    rng, duration = built["rng"], record["duration"]
    if duration < 1:
        return None
    walks = _cells(record, duration)
    a, b = rng.choice(len(walks), size=2, replace=False)
    t = int(rng.integers(1, duration + 1))
    pairs = [(c, (c[0] + 1, c[1])) for c in built["free"] if (c[0] + 1, c[1]) in built["free"]]
    c1, c2 = pairs[int(rng.integers(len(pairs)))]
    walks[a][t - 1], walks[a][t], walks[b][t - 1], walks[b][t] = c1, c2, c2, c1
    _set_cells(record, walks)
    return "swap"


def _entries_needed(problem, record):
    """Indices of attention entries whose removal leaves some exposure unsupervised."""
    out = []
    for k in range(len(record["attention"])):
        trial = copy.deepcopy(record)
        del trial["attention"][k]
        if oracle_unsupervised(problem, trial):
            out.append(k)
    return out


def cut_short(problem, record, built):
    rng = built["rng"]
    for k in rng.permutation(len(record["attention"])):
        trial = copy.deepcopy(record)
        entry = trial["attention"][k]
        if entry["end"] - entry["start"] < 0.5:
            continue
        if rng.random() < 0.5:
            entry["end"] -= 0.5
        else:
            entry["start"] += 0.5
        if oracle_unsupervised(problem, trial):
            record["attention"] = trial["attention"]
            return "supervision"
    return None


def drop_one_of_two(problem, record, built):
    duration = record["duration"]
    for k in _entries_needed(problem, record):
        entry = record["attention"][k]
        i = problem.names.index(entry["robot"])
        cells = cells_of(record["robots"][i]["moves"], duration)
        if any(problem.grid.zone_at(cells[(h + 1) // 2]) is not None and problem.grid.zone_at(cells[(h + 1) // 2]).operators == 2
               and entry["start"] <= h / 2 and (h + 1) / 2 <= entry["end"] for h in range(2 * duration)):
            del record["attention"][k]
            return "supervision"
    return None


def without_the_skill(problem, record, built):
    duration = record["duration"]
    for k, entry in enumerate(record["attention"]):
        i = problem.names.index(entry["robot"])
        cells = cells_of(record["robots"][i]["moves"], duration)
        skilled = [h for h in range(max(2 * duration, 1)) if entry["start"] <= h / 2 and (h + 1) / 2 <= entry["end"]
                   and (z := problem.grid.zone_at(cells[(h + 1) // 2])) is not None and (z.skill or problem.types[i])]
        if skilled:
            entry["operator"] = "novice"
            return "skill"
    return None


def off_shift(problem, record, built):
    rng = built["rng"]
    if not record["attention"]:
        return None
    entry = record["attention"][int(rng.integers(len(record["attention"])))]
    ends = entry["end"] - record["shift_grace"] - 1.0
    shift = (0.0, ends) if ends > 0 else (entry["end"] + 1.0, entry["end"] + 2.0)
    team = tuple(replace(o, available=(shift,)) if o.name == entry["operator"] else o for o in problem.crew)
    return "shift", replace(problem, team=team)


def two_robots_at_once(problem, record, built):
    rng = built["rng"]
    long = [a for a in record["attention"] if a["end"] > a["start"]]
    if not long:
        return None
    entry = long[int(rng.integers(len(long)))]
    other = next(n for n in problem.names if n != entry["robot"])
    record["attention"].append({**entry, "robot": other})
    return "overlap"


def switch_too_soon(problem, record, built):
    if not record["attention"]:
        return None
    entry = max(record["attention"], key=lambda a: a["end"])
    last = max(a["end"] for a in record["attention"] if a["operator"] == entry["operator"])
    other = next(n for n in problem.names if n != entry["robot"])
    switch = problem.switch_time or 2.0
    record["attention"].append({"operator": entry["operator"], "robot": other, "start": last + switch / 2, "end": last + switch / 2 + 0.5})
    return "switch", replace(problem, switch_time=switch)


def done_elsewhere(problem, record, built):
    duration = record["duration"]
    for task in record["tasks"]:
        for j, t in enumerate(task["done"]):
            cells = cells_of(record["robots"][problem.names.index(task["robot"])]["moves"], duration)
            low = task["done"][j - 1] if j else max(0, int(task["revealed"]))
            high = task["done"][j + 1] if j + 1 < len(task["done"]) else duration
            away = [s for s in range(low + (j > 0), high + 1 - (j + 1 < len(task["done"]))) if list(cells[s]) != task["errands"][j]]
            if away:
                task["done"][j] = away[0]
                return "errand"
    return None


def finished_count(problem, record, built):
    record["metrics"]["tasks_finished"] += 1
    return "metrics"


def pool_overflow(problem, record, built):
    if problem.reveal is None:
        return None
    duration, tasks = record["duration"], record["tasks"]
    finish = [t["done"][-1] if len(t["done"]) == len(t["errands"]) else None for t in tasks]
    open_at = [sum(t["revealed"] <= s and (f is None or f > s) for t, f in zip(tasks, finish)) for s in range(duration + 1)]
    peak = int(np.argmax(open_at))
    for _ in range(problem.reveal - open_at[peak] + 1):  # one more than the pool holds, revealed at the busiest tick
        n = len(tasks)
        errands = problem.tasks[n % len(problem.tasks)].errands
        tasks.append({"id": n, "errands": [list(c) for c in errands], "revealed": peak, "robot": None, "done": []})
    return "pool"


def errands_changed(problem, record, built):
    rng = built["rng"]
    if not record["tasks"]:
        return None
    task = record["tasks"][int(rng.integers(len(record["tasks"])))]
    j = int(rng.integers(len(task["errands"])))
    others = [list(c) for c in built["free"] if list(c) != task["errands"][j]]
    task["errands"][j] = others[int(rng.integers(len(others)))]
    return "task"


def start_changed(problem, record, built):
    rng = built["rng"]
    robot = record["robots"][int(rng.integers(len(record["robots"])))]
    first = robot["moves"][0]
    others = [c for c in built["free"] if list(c) != first[1:]]
    robot["moves"][0] = [0, *others[int(rng.integers(len(others)))]]
    return "start"


def first_entry_missing(problem, record, built):
    rng = built["rng"]
    robot = record["robots"][int(rng.integers(len(record["robots"])))]
    robot["moves"].pop(0)
    return "start"


def errands_reordered(problem, record, built):
    for task in record["tasks"]:
        if len(task["done"]) >= 2 and task["done"][0] < task["done"][1]:
            task["done"][0], task["done"][1] = task["done"][1], task["done"][0]
            return "order"
    return None


def one_task_at_a_time(problem, record, built):
    """A robot's later task started while its earlier one is under way (strictly between its first and last errands)."""
    for robot in problem.names:
        mine = sorted((t for t in record["tasks"] if t["robot"] == robot and t["done"]), key=lambda t: t["done"][0])
        for earlier, later in zip(mine, mine[1:]):
            if earlier["done"][-1] - earlier["done"][0] >= 2:
                t = earlier["done"][0] + 1
                cell = list(cells_of(record["robots"][problem.names.index(robot)]["moves"], record["duration"])[t])
                later["errands"][0], later["done"][0] = cell, t
                later["done"][1:] = [d for d in later["done"][1:] if d > t]  # (keeps its own order)
                # The problem's task follows, so that only the interleaving is wrong.
                tasks = list(problem.tasks)
                source = later["id"] % len(tasks)
                tasks[source] = replace(tasks[source], errands=tuple(map(tuple, later["errands"])))
                still = [task for task in record["tasks"] if task["id"] % len(tasks) == source and task is not later]
                if still:
                    return None  # (another record task comes from the same problem task)
                record["metrics"]["tasks_finished"] = sum(len(x["done"]) == len(x["errands"]) for x in record["tasks"])
                return "interleave", replace(problem, tasks=tuple(tasks))
    return None


def revealed_before_release(problem, record, built):
    if problem.reveal is not None:
        return None
    for task, wanted in zip(record["tasks"], problem.tasks):
        if wanted.release >= 1:
            task["revealed"] = wanted.release - 1
            return "task"
    return None


def unknown_names(problem, record, built):
    if not record["attention"]:
        return None
    record["attention"][0]["operator" if built["rng"].random() < 0.5 else "robot"] = "nobody"
    return "attention"


def backwards_entry(problem, record, built):
    for entry in record["attention"]:
        if entry["end"] > entry["start"]:
            entry["start"], entry["end"] = entry["end"], entry["start"]
            return "attention"
    return None


MUTATIONS = [errands_reordered, one_task_at_a_time, revealed_before_release, unknown_names, backwards_entry, teleport, share_a_cell, swap, cut_short, drop_one_of_two, without_the_skill, off_shift, two_robots_at_once,
             switch_too_soon, done_elsewhere, finished_count, pool_overflow, errands_changed, start_changed, first_entry_missing]


@pytest.mark.parametrize("mutation", MUTATIONS, ids=lambda m: m.__name__)
@RANDOM
@given(seed=st.integers(0, 2**32 - 1))
def test_every_mutation_is_caught(mutation, seed):
    problem, record, built = random_run(seed)
    outcome = mutation(problem, record, built)
    assume(outcome is not None)
    kind, problem = outcome if isinstance(outcome, tuple) else (outcome, problem)
    found = check_run(problem, record)
    assert kind in kinds(found), found


@RANDOM
@given(seed=st.integers(0, 2**32 - 1),
       moves=st.lists(st.tuples(st.integers(0, 1000), st.sampled_from(["start", "end"]), st.integers(-3, 3), st.none() | st.integers(0, 1000)), min_size=1, max_size=4))
def test_supervision_agrees_with_the_half_tick_oracle(seed, moves):
    """Attention entries moved by multiples of 0.5 s, some handed to other operators (with
    other skills): the checker finds a supervision shortfall exactly when the oracle does."""
    problem, record, _ = random_run(seed)
    assume(record["attention"])
    crew = [o.name for o in problem.crew]
    for k, side, half_ticks, who in moves:
        entry = record["attention"][k % len(record["attention"])]
        entry[side] += half_ticks / 2
        if who is not None:
            entry["operator"] = crew[who % len(crew)]
        if entry["end"] < entry["start"]:
            entry["start"], entry["end"] = entry["end"], entry["start"]
    found = kinds(check_run(problem, record))
    assert ("supervision" in found) == oracle_unsupervised(problem, record), found
    assert ("skill" in found) == oracle_unskilled(problem, record), found


def oracle_unskilled(problem: LifelongProblem, record: dict) -> bool:
    """Whether some entry watches its robot for a whole exposed half-tick slot whose skills its operator lacks."""
    duration, crew = record["duration"], {o.name: o for o in problem.crew}
    cells = {r["name"]: cells_of(r["moves"], duration) for r in record["robots"]}
    for a in record["attention"]:
        i = problem.names.index(a["robot"])
        for h in range(2 * duration):
            zone = problem.grid.zone_at(cells[a["robot"]][(h + 1) // 2])
            if zone is not None and a["start"] <= h / 2 and (h + 1) / 2 <= a["end"]:
                if not crew[a["operator"]].can_watch(frozenset(s for s in (zone.skill, problem.types[i]) if s is not None)):
                    return True
    return False


def brute_operator_kinds(problem: LifelongProblem, record: dict) -> set[str]:
    """Every pair of one operator's entries for two robots: overlapping, or closer than the switch time."""
    found = set()
    entries = record["attention"]
    for i, a in enumerate(entries):
        for b in entries[i + 1:]:
            if a["operator"] != b["operator"] or a["robot"] == b["robot"]:
                continue
            first, second = sorted([a, b], key=lambda e: (e["start"], e["end"]))
            if second["start"] < first["end"]:
                found.add("overlap")
            elif second["start"] < first["end"] + problem.switch_time:
                found.add("switch")
    return found


@RANDOM
@given(seed=st.integers(0, 2**32 - 1), moves=st.lists(st.tuples(st.integers(0, 1000), st.integers(0, 1000), st.integers(-6, 6)), min_size=1, max_size=4))
def test_operators_agree_with_every_pair(seed, moves):
    """Entries handed to other operators and moved by multiples of 0.5 s: the checker reports
    an overlap exactly when some pair overlaps, and overlap or switch exactly when some pair breaks either."""
    problem, record, _ = random_run(seed)
    assume(record["attention"])
    crew = [o.name for o in problem.crew]
    for k, who, half_ticks in moves:
        entry = record["attention"][k % len(record["attention"])]
        entry["operator"] = crew[who % len(crew)]
        entry["start"] += half_ticks / 2
        entry["end"] += half_ticks / 2
    found, brute = kinds(check_run(problem, record)), brute_operator_kinds(problem, record)
    assert ("overlap" in found) == ("overlap" in brute), (found, brute)
    assert bool(found & {"overlap", "switch"}) == bool(brute), (found, brute)
    assert "switch" not in found or "switch" in brute, (found, brute)


def tally(found: list[str], kind: str) -> int:
    """How many violations of ``kind`` the checker counts (listed, or in its count line)."""
    mine = [v for v in found if v.startswith(f"{kind}:")]
    if mine and mine[-1].endswith(" in all)"):
        return int(mine[-1].rsplit("(", 1)[1].split()[0].replace(",", ""))
    return len(mine)


@RANDOM
@given(seed=st.integers(0, 2**32 - 1), changes=st.lists(st.tuples(st.integers(0, 1000), st.integers(0, 1000), st.integers(0, 1000)), max_size=6),
       packed=st.booleans())
def test_collisions_and_swaps_agree_with_brute_force(seed, changes, packed):
    """Robots' cells replaced at random ticks: vertex conflicts (tick, cell) and swaps counted
    one by one (moves sorted on one packed key, or on three as for huge maps)."""
    import attnplan.check_lifelong as checker

    checker._KEY_LIMIT = 2**62 if packed else 0
    try:
        _collisions_and_swaps(seed, changes)
    finally:
        checker._KEY_LIMIT = 2**62


def _collisions_and_swaps(seed, changes):
    problem, record, built = random_run(seed)
    duration = record["duration"]
    walks = _cells(record, duration)
    free = built["free"]
    for r, t, c in changes:
        walks[r % len(walks)][t % (duration + 1)] = free[c % len(free)]
    _set_cells(record, walks)
    found = check_run(problem, record)
    crowded = sum(1 for t in range(duration + 1) for c in {w[t] for w in walks} if [w[t] for w in walks].count(c) > 1)
    swaps = sum(1 for t in range(1, duration + 1) for a in range(len(walks)) for b in range(a + 1, len(walks))
                if walks[a][t - 1] != walks[a][t] and walks[a][t - 1] == walks[b][t] and walks[a][t] == walks[b][t - 1])
    assert tally(found, "collision") == crowded, found
    assert (tally(found, "swap") > 0) == (swaps > 0), found
    if not crowded:
        assert tally(found, "swap") == swaps, found


def _paths(value, at=()):
    yield at
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _paths(item, (*at, key))
    elif isinstance(value, list):
        for k, item in enumerate(value):
            yield from _paths(item, (*at, k))


JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner, max_size=4), max_leaves=8,
)


@RANDOM
@given(seed=st.integers(0, 2**32 - 1), pick=st.integers(0, 10**6), value=JSON)
def test_any_edit_is_a_violation_or_an_input_error(seed, pick, value):
    """Any part of a record replaced by any JSON value: the checker lists violations or raises
    InputError, never anything else."""
    problem, record, _ = random_run(seed)
    paths = list(_paths(record))[1:]
    path = paths[pick % len(paths)]
    parent = record
    for key in path[:-1]:
        parent = parent[key]
    parent[path[-1]] = value
    try:
        found = check_run(problem, record)
    except InputError as error:
        assert "\n" not in str(error)
    else:
        assert all(isinstance(v, str) and "\n" not in v for v in found)


def test_robots_moves_and_tasks_out_of_place():
    problem, record = crossing()

    def broken(change) -> list[str]:
        mutated = copy.deepcopy(record)
        change(mutated)
        return check_run(problem, mutated)

    found = broken(lambda r: r["robots"].pop())
    assert kinds(found) == {"robots", "errand"} or kinds(found) == {"robots"}, found
    assert "no robot r2" in found[0]
    found = broken(lambda r: r["robots"].reverse())
    assert found == ["robots: the record lists the robots in another order than the problem"]
    found = broken(lambda r: r["robots"].append({"name": "r9", "moves": [[0, 6, 4]]}))
    assert kinds(found) == {"robots"} and "r9" in found[0]
    found = broken(lambda r: r["robots"][2]["moves"].append([3, 7, 3]) or r["robots"][2]["moves"].append([2, 7, 2]))
    assert "does not come after tick 3" in " ".join(found)
    found = broken(lambda r: r["robots"][2]["moves"].append([15, 7, 3]))
    assert kinds(found) == {"move"} and "outside the run's ticks 0..14" in found[0]
    found = broken(lambda r: r["robots"][2]["moves"].append([3, 8, 4]))
    assert kinds(found) == {"move"} and "outside the 8 x 5 map" in found[0]
    found = broken(lambda r: r["robots"][2]["moves"].append([3, 7, 4]))
    assert kinds(found) == {"move"} and "repeats its cell" in found[0]
    found = broken(lambda r: r["robots"][2]["moves"].clear())
    assert kinds(found) == {"start"}
    found = broken(lambda r: r["attention"].append({"operator": "ann", "robot": "r7", "start": 0.0, "end": 1.0}))
    assert kinds(found) == {"attention"} and "'r7' is not a robot" in found[0]
    found = broken(lambda r: r["tasks"][1]["done"].append(14))
    assert "errand" in kinds(found) and "3 errands done but it has 2" in " ".join(found)
    found = broken(lambda r: r["tasks"][1].update(done=[9, 15]))
    assert "outside the run's ticks" in " ".join(found)
    found = broken(lambda r: r["tasks"][0].update(robot="r5"))
    assert "task" in kinds(found) and "'r5' is not a robot" in " ".join(found)
    # Without a pool the problem's tasks are not cycled: a fifth task is not the problem's.
    listed = replace(problem, reveal=None, tasks=tuple(replace(t, release=0.0) for t in problem.tasks) * 2)
    found = check_run(listed, {**record, "tasks": record["tasks"] + [{**record["tasks"][0], "id": 4, "robot": None, "done": []}]})
    assert kinds(found) == {"task"} and "only 4 task(s)" in found[0], found


def test_a_loaded_problem_with_arrivals(tmp_path):
    """Tasks drawn from the problem's seeded arrivals: the record must list them all, as drawn."""
    from attnplan.lifelong.problem import load_lifelong, tasks_of

    path = tmp_path / "arrivals.yaml"
    path.write_text(
        "workspace: {width: 6, height: 4, dangerous: [[2, 0, 3, 3]]}\n"
        "robots: [{name: a, start: [0, 0]}, {name: b, start: [5, 3]}]\n"
        "arrivals: {rate: 0.5, errands: 2, seed: 3}\n"
        "operators: 1\n"
    )
    problem = load_lifelong(path)
    duration = 20
    drawn = tasks_of(problem, duration)
    assert drawn and problem.reveal is None
    # a enters the zone's cell (2, 0) at tick 2 and leaves it at tick 4: in danger over 1.5..3.5.
    walk_a = [(0, 0), (1, 0), (2, 0), (2, 0), (1, 0)] + [(1, 0)] * (duration - 4)
    walk_b = [(5, 3)] * (duration + 1)
    tasks = [{"id": k, "errands": [list(c) for c in t.errands], "revealed": t.release, "robot": None, "done": []} for k, t in enumerate(drawn)]
    record = record_of(problem, [walk_a, walk_b], [("operator 1", "a", 1.5, 3.5)], tasks)
    assert check_run(problem, record) == []
    short = copy.deepcopy(record)
    short["tasks"].pop()
    assert kinds(check_run(problem, short)) == {"task"}
    other = copy.deepcopy(record)
    other["tasks"][0]["errands"] = other["tasks"][0]["errands"][::-1] if other["tasks"][0]["errands"][0] != other["tasks"][0]["errands"][1] else [[0, 0], [0, 0]]
    assert kinds(check_run(problem, other)) == {"task"}
    early = copy.deepcopy(record)
    late = next(t for t in early["tasks"] if t["revealed"] >= 1)
    late["revealed"] -= 1
    assert kinds(check_run(problem, early)) == {"task"}
