"""The independent checker of a lifelong run record (format ``attnplan.lifelong-run/1``).

It rebuilds every robot's cell at every tick from the record's moves and judges them against
the problem alone: legal moves from the start cells, no two robots in a cell and no swaps,
every exposure (the half-edge rule) watched by as many able operators as its zone asks for,
operators free, switched and on shift, and the tasks: the problem's errands, done where the
robot stands, in order, one task at a time per robot, the pool never over its size.
It imports no planner code: only io's readers, the lifelong problem's types and the grid.

A malformed file (wrong format string, keys or types) is an input error (load_run raises);
a well-formed record that breaks a rule gives one line per violation, at most LIMIT of each
kind plus a line counting the rest, so that a huge bad record prints a bounded list.

Where the format leaves a choice, the checker takes the strict reading:
- an entry that repeats its robot's cell is refused (an entry is a move to a 4-neighbour);
- times within 1e-9 (relative, and 1e-9 absolute) of a boundary are on it, as in check.py;
- an operator watching a robot in a zone whose skill (or the robot's type) they lack is a
  violation (skill) even when enough able operators watch too; such a watch never counts;
- shift_grace above 60 s is a bad record (record), and shifts are judged with 60 s;
- an errand is not done before its task is revealed; a robot may finish a task and do its
  next task's first errand at one tick only on one cell (as errands within a task);
- without a pool, every task released by the run's last tick but one must be in the record;
- the record's problem path and seed are not compared with anything (delays are not redrawn).
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from itertools import chain, islice
from pathlib import Path
from typing import Any

import numpy as np

from .io import MAX_PLAN_TIME, _Fields, kind_of, read_document
from .lifelong import RUN_FORMAT
from .lifelong.problem import LifelongProblem, Task, tasks_of
from .workspace.grid import PLAIN

FORMAT = RUN_FORMAT
LIMIT = 20  # violations listed per kind; the rest are counted
MAX_SHIFT_GRACE = 60.0  # a record claiming more grace than this is a bad record
MAX_ROBOT_TICKS = 60_000_000  # robots x (duration + 1): the positions table kept in memory
MAX_COORDINATE = 2**31  # ticks and cells beyond this are not numbers a run can hold
_KEY_LIMIT = 2**62  # (tick, edge) packed in one int64 below this; sorted on three keys above

RUN_KEYS = {"format", "problem", "duration", "seed", "shift_grace", "robots", "attention", "tasks", "metrics"}
RUN_REQUIRED = {"format", "duration", "robots", "attention", "tasks"}
ROBOT_KEYS = {"name", "moves"}
ATTENTION_KEYS = {"operator", "robot", "start", "end"}
TASK_KEYS = {"id", "errands", "revealed", "robot", "done"}


def _tol(a: float, b: float = 0.0) -> float:
    """The slack of a time comparison: 1e-9 s, relative to times above 1 s (about check.py's rule)."""
    return 1e-9 * max(1.0, abs(a), abs(b))


def _time(value: float) -> str:
    return format(value, ".10g")


def _cell(vertex: int, width: int) -> list[int]:
    return [vertex % width, vertex // width]


# -- the record's shape -------------------------------------------------------------------------


@dataclass(frozen=True)
class _Entry:
    index: int
    operator: str
    robot: str
    start: float
    end: float


@dataclass(frozen=True)
class _TaskRecord:
    index: int
    id: int
    errands: tuple[tuple[int, int], ...]
    revealed: float
    robot: str | None
    done: tuple[int, ...]


@dataclass(frozen=True)
class _Run:
    duration: int
    shift_grace: float
    robots: tuple[tuple[str, np.ndarray], ...]  # name, moves (n, 3) int64: t, x, y
    attention: tuple[_Entry, ...]
    tasks: tuple[_TaskRecord, ...]
    tasks_finished: int | None


def load_run(path: str | os.PathLike[str]) -> dict:
    """Read a run record (JSON) and check its shape.

    Raises
    ------
    InputError
        One line naming the file and the field: a wrong format string, a missing or unknown
        key, a value of the wrong type (a move that is not [t, x, y], a time that is not a number).
    """
    path = Path(path)
    data = read_document(path)
    _parse(data, _Fields(path))
    return data


def _parse(data: Any, fields: _Fields) -> _Run:
    top = fields.mapping(data, "", RUN_KEYS, RUN_REQUIRED)
    if top["format"] != FORMAT:
        raise fields.fail("format", f"must be {FORMAT!r}, not {kind_of(top['format'])}")
    if "problem" in top:
        fields.string(top["problem"], "problem")
    if "seed" in top:
        fields.integer(top["seed"], "seed", minimum=0)
    duration = fields.integer(top["duration"], "duration", minimum=0, maximum=MAX_COORDINATE)
    grace = fields.number(top.get("shift_grace", 0.0), "shift_grace", minimum=0.0)
    names: set[str] = set()  # names already found well-formed (a record repeats a few names very often)

    def name(value: Any, where: str) -> str:
        if type(value) is str and value in names:
            return value
        names.add(fields.string(value, where))
        return value

    robots = []
    for k, raw in enumerate(_sequence(fields, top["robots"], "robots")):
        entry = _mapping(fields, raw, f"robots[{k}]", ROBOT_KEYS)
        robot = name(entry["name"], f"robots[{k}]: name")
        robots.append((robot, _moves(fields, entry["moves"], f"robots[{k}] ({robot}): moves")))
    if max(len(robots), 1) * (duration + 1) > MAX_ROBOT_TICKS:
        raise fields.fail("duration", f"{len(robots):,} robots x {duration + 1:,} ticks is more than the checker holds ({MAX_ROBOT_TICKS:,})")
    attention = []
    for k, raw in enumerate(_sequence(fields, top["attention"], "attention")):
        at = f"attention[{k}]"
        entry = _mapping(fields, raw, at, ATTENTION_KEYS)
        attention.append(_Entry(
            k, name(entry["operator"], f"{at}: operator"), name(entry["robot"], f"{at}: robot"),
            _time_of(fields, entry["start"], f"{at}: start"), _time_of(fields, entry["end"], f"{at}: end"),
        ))
    tasks = []
    for k, raw in enumerate(_sequence(fields, top["tasks"], "tasks")):
        at = f"tasks[{k}]"
        entry = _mapping(fields, raw, at, TASK_KEYS)
        errands = []
        for j, cell in enumerate(_sequence(fields, entry["errands"], f"{at}: errands")):
            if not isinstance(cell, list) or len(cell) != 2:
                raise fields.fail(f"{at}: errands[{j}]", f"must be a cell [x, y], not {kind_of(cell)}")
            errands.append((_whole(fields, cell[0], f"{at}: errands[{j}]"), _whole(fields, cell[1], f"{at}: errands[{j}]")))
        robot = entry["robot"]
        if robot is not None:
            robot = name(robot, f"{at}: robot")
        done = tuple(_whole(fields, t, f"{at}: done[{j}]") for j, t in enumerate(_sequence(fields, entry["done"], f"{at}: done")))
        tasks.append(_TaskRecord(
            k, _whole(fields, entry["id"], f"{at}: id"), tuple(errands), _time_of(fields, entry["revealed"], f"{at}: revealed"), robot, done,
        ))
    finished = None
    if "metrics" in top:
        metrics = top["metrics"]
        if not isinstance(metrics, Mapping):
            raise fields.fail("metrics", f"must be a mapping of keys to values, not {kind_of(metrics)}")
        if "tasks_finished" in metrics:
            finished = fields.integer(metrics["tasks_finished"], "metrics: tasks_finished", minimum=0)
    return _Run(duration, grace, tuple(robots), tuple(attention), tuple(tasks), finished)


def _mapping(fields: _Fields, value: Any, where: str, keys: set[str]) -> Mapping[str, Any]:
    """A mapping with exactly ``keys`` (checked at C speed when it has them; else the message)."""
    if type(value) is dict and value.keys() == keys:
        return value
    return fields.mapping(value, where, keys, keys)


def _whole(fields: _Fields, value: Any, where: str) -> int:
    if type(value) is int and -MAX_COORDINATE <= value <= MAX_COORDINATE:
        return value
    return fields.integer(value, where, minimum=-MAX_COORDINATE, maximum=MAX_COORDINATE)


def _time_of(fields: _Fields, value: Any, where: str) -> float:
    if type(value) in (float, int) and -MAX_PLAN_TIME <= value <= MAX_PLAN_TIME:  # NaN fails the test: the slow path refuses it
        return float(value)
    return fields.plan_number(value, where)


def _sequence(fields: _Fields, value: Any, where: str) -> list:
    if not isinstance(value, list):
        raise fields.fail(where, f"must be a list, not {kind_of(value)}")
    return value


def _moves(fields: _Fields, raw: Any, where: str) -> np.ndarray:
    """The entries [t, x, y] as an (n, 3) array; type checks run at C speed on well-formed
    lists (a record holds millions of entries), the slow path names the bad entry."""
    if not isinstance(raw, list):
        raise fields.fail(where, f"must be a list of entries [t, x, y], not {kind_of(raw)}")
    # type() is exact: a boolean (a subclass of int) takes the slow path and is refused there.
    if set(map(type, raw)) <= {list} and set(map(len, raw)) <= {3} and set(map(type, chain.from_iterable(raw))) <= {int}:
        try:
            moves = np.array(raw, dtype=np.int64).reshape(len(raw), 3)
        except OverflowError:
            moves = None
        if moves is not None and (moves.size == 0 or np.abs(moves).max() <= MAX_COORDINATE):
            return moves
    rows = []
    for j, entry in enumerate(raw):
        at = f"{where}[{j}]"
        if not isinstance(entry, list) or len(entry) != 3:
            raise fields.fail(at, f"must be an entry [t, x, y] (three whole numbers), not {kind_of(entry)}")
        rows.append([fields.integer(v, at, minimum=-MAX_COORDINATE, maximum=MAX_COORDINATE) for v in entry])
    return np.array(rows, dtype=np.int64).reshape(len(rows), 3)


# -- the violations -------------------------------------------------------------------------------


class _Report:
    """Violations by kind: the first LIMIT of each kept, all counted."""

    def __init__(self) -> None:
        self.shown: dict[str, list[str]] = {}
        self.counts: dict[str, int] = defaultdict(int)

    def add(self, kind: str, message: str) -> None:
        self.extend(kind, 1, (message,))

    def extend(self, kind: str, total: int, messages: Iterable[str]) -> None:
        """``total`` violations of ``kind``; ``messages`` (lazy) is read only as far as room remains."""
        if total <= 0:
            return
        shown = self.shown.setdefault(kind, [])
        shown.extend(islice(messages, max(0, min(total, LIMIT - len(shown)))))
        self.counts[kind] += total

    def lines(self) -> list[str]:
        out = []
        for kind, shown in self.shown.items():
            out += [f"{kind}: {m}" for m in shown]
            if self.counts[kind] > len(shown):
                out.append(f"{kind}: ... and {self.counts[kind] - len(shown):,} more ({self.counts[kind]:,} in all)")
        return out


# -- the checker ----------------------------------------------------------------------------------


def check_run(problem: LifelongProblem, record: Mapping) -> list[str]:
    """Every way ``record`` breaks the rules of a lifelong run of ``problem``, one line each
    (``kind: message``); an empty list means the record is valid.

    Kinds: robots, start, move, collision, swap, supervision, skill, attention, overlap,
    switch, shift, record, task, errand, order, interleave, pool, metrics.

    Raises
    ------
    InputError
        When the record is malformed (as :func:`load_run` would say).
    """
    fields = _Fields(Path("run record"))
    run = _parse(record, fields)
    if problem.robots * (run.duration + 1) > MAX_ROBOT_TICKS:
        raise fields.fail("duration", f"{problem.robots:,} robots x {run.duration + 1:,} ticks is more than the checker holds ({MAX_ROBOT_TICKS:,})")
    report = _Report()
    positions, known = _check_robots(problem, run, report)
    _check_collisions(problem, run, positions, known, report)
    entries = _check_entries(problem, run, report)
    _check_operators(problem, run, entries, report)
    _check_supervision(problem, run, positions, known, entries, report)
    _check_tasks(problem, run, positions, known, report)
    return report.lines()


def _check_robots(problem: LifelongProblem, run: _Run, report: _Report) -> tuple[np.ndarray, np.ndarray]:
    """Robots' names, starts and moves; the cell (row * width + column) of every robot at
    every tick, in the problem's order, and which robots' cells are known (their moves can be read)."""
    grid = problem.grid
    width, ticks = grid.width, run.duration + 1
    names = [name for name, _ in run.robots]
    if names != list(problem.names):
        ours, theirs = set(names), set(problem.names)
        missing = [n for n in problem.names if n not in ours]
        extra = [n for n in dict.fromkeys(names) if n not in theirs]
        twice = [n for n in dict.fromkeys(names) if names.count(n) > 1]
        if missing:
            report.add("robots", f"the record has no robot {', '.join(missing[:10])}{' ...' if len(missing) > 10 else ''} of the problem")
        if extra:
            report.add("robots", f"the record has robot(s) {', '.join(extra[:10])}{' ...' if len(extra) > 10 else ''} not in the problem")
        if twice:
            report.add("robots", f"the record lists robot(s) {', '.join(twice[:10])} more than once")
        if not (missing or extra or twice):
            report.add("robots", "the record lists the robots in another order than the problem")
    moves_of: dict[str, np.ndarray] = {}
    for name, moves in run.robots:
        moves_of.setdefault(name, moves)
    positions = np.full((problem.robots, ticks), -1, dtype=np.int64)
    known = np.zeros(problem.robots, dtype=bool)
    for i, (name, start) in enumerate(zip(problem.names, problem.starts)):
        moves = moves_of.get(name)
        if moves is None:
            continue
        if len(moves) == 0:
            report.add("start", f"robot {name}: no moves: the first entry must be [0, {start[0]}, {start[1]}]")
            continue
        t, x, y = moves[:, 0], moves[:, 1], moves[:, 2]
        readable = True
        if t[0] != 0:
            report.add("start", f"robot {name}: the first entry is at tick {t[0]}, not [0, {start[0]}, {start[1]}]")
            readable = False
        elif (x[0], y[0]) != tuple(start):
            report.add("start", f"robot {name}: starts at [{x[0]}, {y[0]}], not at its start cell [{start[0]}, {start[1]}]")
        back = np.flatnonzero(np.diff(t) <= 0) + 1
        report.extend("move", len(back), (f"robot {name}: entry {j} at tick {t[j]} does not come after tick {t[j - 1]}" for j in back))
        late = np.flatnonzero((t < 0) | (t > run.duration))
        report.extend("move", len(late), (f"robot {name}: entry {j} at tick {t[j]} is outside the run's ticks 0..{run.duration}" for j in late))
        outside = np.flatnonzero((x < 0) | (x >= grid.width) | (y < 0) | (y >= grid.height))
        report.extend("move", len(outside), (f"robot {name}: at tick {t[j]} on [{x[j]}, {y[j]}], outside the {grid.width} x {grid.height} map" for j in outside))
        readable = readable and not (len(back) or len(late) or len(outside))
        inside = np.flatnonzero((x >= 0) & (x < grid.width) & (y >= 0) & (y < grid.height))
        walled = inside[grid.blocked[y[inside], x[inside]]]
        report.extend("move", len(walled), (f"robot {name}: at tick {t[j]} on the blocked cell [{x[j]}, {y[j]}]" for j in walled))
        steps = np.abs(np.diff(x)) + np.abs(np.diff(y))
        jumps = np.flatnonzero(steps != 1) + 1
        report.extend("move", len(jumps), (
            f"robot {name}: entry {j} at tick {t[j]} repeats its cell [{x[j]}, {y[j]}] (an entry is a move to a 4-neighbour)"
            if steps[j - 1] == 0 else
            f"robot {name}: moves from [{x[j - 1]}, {y[j - 1]}] to [{x[j]}, {y[j]}] at tick {t[j]}, not a 4-neighbour"
            for j in jumps
        ))
        if readable:
            stays = np.diff(np.append(t, ticks))
            positions[i] = np.repeat(y * width + x, stays)
            known[i] = True
    return positions, known


def _check_collisions(problem: LifelongProblem, run: _Run, positions: np.ndarray, known: np.ndarray, report: _Report) -> None:
    """No two robots in one cell at a tick; no two robots trading cells during one tick."""
    rows = np.flatnonzero(known)
    if len(rows) < 2:
        return
    width, cells = problem.grid.width, problem.grid.width * problem.grid.height
    names = problem.names
    at = positions[rows]
    ticks = at.shape[1]
    keys = (at + np.arange(ticks, dtype=np.int64) * cells).ravel()
    keys.sort()
    shared = np.unique(keys[1:][keys[1:] == keys[:-1]])

    def crowded() -> Iterator[str]:
        for key in shared:
            t, vertex = divmod(int(key), cells)
            who = [names[r] for r in rows[at[:, t] == vertex]]
            yield f"robots {' and '.join(who)} are all at {_cell(vertex, width)} at tick {t}" if len(who) > 2 else \
                f"robots {who[0]} and {who[1]} are both at {_cell(vertex, width)} at tick {t}"

    report.extend("collision", len(shared), crowded())

    before, after = at[:, :-1], at[:, 1:]
    robot, tick = np.nonzero(before != after)
    if len(robot) < 2:
        return
    source, target = before[robot, tick], after[robot, tick]
    low, high = np.minimum(source, target), np.maximum(source, target)
    # Two robots trading cells cross one edge in one tick: the same (tick, edge) twice.
    if (ticks + 1) * cells * cells < _KEY_LIMIT:
        order = np.argsort((tick * cells + low) * cells + high, kind="stable")
    else:
        order = np.lexsort((high, low, tick))
    same = (tick[order][1:] == tick[order][:-1]) & (low[order][1:] == low[order][:-1]) & (high[order][1:] == high[order][:-1])
    pairs = []
    for j in np.flatnonzero(same):
        a, b = order[j], order[j + 1]
        if source[a] == target[b] and target[a] == source[b]:  # opposite ways (the same way is a collision, reported above)
            pairs.append((a, b))
    report.extend("swap", len(pairs), (
        f"robots {names[rows[robot[a]]]} and {names[rows[robot[b]]]} swap cells {_cell(source[a], width)} and {_cell(target[a], width)} at tick {tick[a] + 1}"
        for a, b in pairs
    ))


def _check_entries(problem: LifelongProblem, run: _Run, report: _Report) -> list[_Entry]:
    """The attention entries that name an operator and a robot of the problem and do not end before they start."""
    crew = {o.name for o in problem.crew}
    robots = set(problem.names)
    out = []
    for e in run.attention:
        ok = True
        if e.operator not in crew:
            report.add("attention", f"attention[{e.index}]: {e.operator!r} is not an operator of the problem")
            ok = False
        if e.robot not in robots:
            report.add("attention", f"attention[{e.index}]: {e.robot!r} is not a robot of the problem")
            ok = False
        if e.end < e.start - _tol(e.start):
            report.add("attention", f"attention[{e.index}]: ends ({_time(e.end)}) before it starts ({_time(e.start)})")
            ok = False
        if ok:
            out.append(e)
    return out


def _check_operators(problem: LifelongProblem, run: _Run, entries: list[_Entry], report: _Report) -> None:
    """Each operator watches one robot at a time, has the switch time between robots, and
    watches inside a shift (up to the record's grace after its end)."""
    grace = run.shift_grace
    if grace > MAX_SHIFT_GRACE:
        report.add("record", f"shift_grace is {_time(grace)} s; more than {MAX_SHIFT_GRACE:g} s is not a grace (checked with {MAX_SHIFT_GRACE:g})")
        grace = MAX_SHIFT_GRACE
    person = {o.name: o for o in problem.crew}
    for e in entries:
        shifts = person[e.operator].available
        if shifts is None:
            continue
        if not any(a - _tol(a) <= e.start and e.end <= b + grace + _tol(b, grace) for a, b in shifts):
            shown = ", ".join(f"{_time(a)}..{_time(b)}" for a, b in shifts[:5]) + (" ..." if len(shifts) > 5 else "")
            report.add("shift", f"attention[{e.index}]: operator {e.operator} watches {e.robot} at {_time(e.start)}..{_time(e.end)}, outside their shifts ({shown}) even with {_time(grace)} s of grace")
    switch = problem.switch_time
    by_operator: dict[str, list[_Entry]] = defaultdict(list)
    for e in entries:
        by_operator[e.operator].append(e)
    for operator, mine in by_operator.items():
        mine.sort(key=lambda e: (e.start, e.end))
        # The latest end so far, and the latest of another robot than that one: the entry a
        # new one (of any robot) must leave the switch time after.
        first: _Entry | None = None
        second: _Entry | None = None
        for e in mine:
            other = first if first is not None and first.robot != e.robot else second
            if other is not None:
                if e.start < other.end - _tol(other.end):
                    report.add("overlap", f"operator {operator}: watches {e.robot} from {_time(e.start)} (attention[{e.index}]) while watching {other.robot} until {_time(other.end)} (attention[{other.index}])")
                elif switch > 0 and e.start < other.end + switch - _tol(other.end, switch):
                    report.add("switch", f"operator {operator}: watches {e.robot} from {_time(e.start)} (attention[{e.index}]), {_time(e.start - other.end)} s after watching {other.robot} until {_time(other.end)}: less than the switch time {_time(switch)}")
            if first is None or e.robot == first.robot:
                if first is None or e.end > first.end:
                    first = e
            elif e.end > first.end:
                first, second = e, first
            elif second is None or e.end > second.end:
                second = e


def _zone_table(problem: LifelongProblem) -> tuple[np.ndarray, tuple]:
    """Per cell (row * width + column): 0 when safe, else z >= 1 asking for zones[z - 1]."""
    grid = problem.grid
    if grid.zone is None:
        return grid.dangerous.ravel().astype(np.int64), (PLAIN,)
    return np.where(grid.dangerous, grid.zone, 0).ravel().astype(np.int64), tuple(grid.zones)


def _check_supervision(problem: LifelongProblem, run: _Run, positions: np.ndarray, known: np.ndarray, entries: list[_Entry], report: _Report) -> None:
    """The half-edge rule: the cell a robot is in at tick t owns [t - 0.5, t + 0.5] (clipped
    to the run), so a stay owns whole ticks, and a move's first half belongs to the cell
    left and its second half to the cell entered. While the cell owning an instant is
    dangerous, its zone's count of operators, each with the zone's skill and the robot's
    type, must watch the robot at that instant."""
    zone_of, zones = _zone_table(problem)
    crew = {o.name: o for o in problem.crew}
    entries_of: dict[str, list[_Entry]] = defaultdict(list)
    for e in entries:
        entries_of[e.robot].append(e)
    duration = float(run.duration)
    exposed = zone_of[np.where(positions >= 0, positions, 0)]
    exposed[~known] = 0
    skillless: set[int] = set()
    for i in np.flatnonzero(exposed.any(axis=1)):
        name, kind = problem.names[i], problem.types[i]
        row = exposed[i]
        ticks = np.flatnonzero(row)
        mine = entries_of.get(name, [])
        for z in np.unique(row[ticks]):
            zone = zones[int(z) - 1]
            skills = frozenset(s for s in (kind, zone.skill) if s is not None)
            at = ticks[row[ticks] == z]
            cut = np.flatnonzero(np.diff(at) > 1)
            firsts, lasts = at[np.r_[0, cut + 1]], at[np.r_[cut, len(at) - 1]]
            lows = np.maximum(firsts - 0.5, 0.0)
            highs = np.minimum(lasts + 0.5, duration)
            able = [e for e in mine if crew[e.operator].can_watch(skills)]
            for e in mine:
                if e.index not in skillless and not crew[e.operator].can_watch(skills) and _meets(lows, highs, e.start, e.end):
                    skillless.add(e.index)
                    lacking = ", ".join(sorted(skills - crew[e.operator].skills))
                    report.add("skill", f"attention[{e.index}]: operator {e.operator} watches {name} at {_time(e.start)}..{_time(e.end)} in a zone that needs the skill(s) {lacking}, which they lack")
            for low, high, watched in _shortfalls(lows, highs, able, zone.operators):
                able_ones = f" with the skill(s) {', '.join(sorted(skills))}" if skills else ""
                report.add("supervision", f"robot {name}: in danger at {_time(low)}..{_time(high)}, where {zone.operators} operator(s){able_ones} must watch it, but {watched} do")


def _meets(lows: np.ndarray, highs: np.ndarray, start: float, end: float) -> bool:
    """Whether [start, end] overlaps one of the sorted disjoint runs [lows, highs] for more than an instant."""
    a, b = np.searchsorted(highs, start, side="right"), np.searchsorted(lows, end, side="left")
    overlap = np.minimum(highs[a:b], end) - np.maximum(lows[a:b], start)
    return bool((overlap > _tol(start, end)).any())


def _shortfalls(lows: np.ndarray, highs: np.ndarray, able: list[_Entry], count: int) -> list[tuple[float, float, int]]:
    """The parts of the exposure runs [lows, highs] that fewer than ``count`` distinct
    operators of ``able`` watch: (from, to, the fewest watching)."""
    by_operator: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for e in able:
        by_operator[e.operator].append((e.start, e.end))
    starts, ends = [], []
    for spans in by_operator.values():  # one operator's entries of one robot, merged (a union is one watch)
        spans.sort()
        lo, hi = spans[0]
        for a, b in spans[1:]:
            if a > hi + _tol(hi):
                starts.append(lo), ends.append(hi)
                lo, hi = a, b
            else:
                hi = max(hi, b)
        starts.append(lo), ends.append(hi)
    shown_starts, shown_ends = np.array(starts, dtype=float), np.array(ends, dtype=float)
    # Each watch widened by the tolerance: an entry within it of an exposure's end covers it.
    widened_starts = shown_starts - 1e-9 * np.maximum(1.0, np.abs(shown_starts))
    widened_ends = shown_ends + 1e-9 * np.maximum(1.0, np.abs(shown_ends))
    starts_sorted, ends_sorted = np.sort(widened_starts), np.sort(widened_ends)
    out = []
    point = lows == highs  # a run of no length: the instant at tick 0 of a run of duration 0
    for p in lows[point]:
        watched = int(np.searchsorted(starts_sorted, p, side="right") - np.searchsorted(ends_sorted, p, side="left"))
        if watched < count:
            out.append((float(p), float(p), watched))
    lows, highs = lows[~point], highs[~point]
    if not len(lows):
        return out
    values = np.concatenate([lows, highs, widened_starts, widened_ends])
    shown = np.concatenate([lows, highs, shown_starts, shown_ends])
    keep = (values >= lows[0]) & (values <= highs[-1])
    cuts, first = np.unique(values[keep], return_index=True)
    shown = shown[keep][first]
    middles = (cuts[:-1] + cuts[1:]) / 2
    run = np.searchsorted(lows, middles, side="right") - 1
    inside = (run >= 0) & (middles < highs[np.maximum(run, 0)])
    # On the open piece between two cuts the count is constant: the watches begun, less those ended.
    watched = np.searchsorted(starts_sorted, cuts[:-1], side="right") - np.searchsorted(ends_sorted, cuts[:-1], side="right")
    short = np.flatnonzero(inside & (watched < count))
    if not len(short):
        return out
    for g in np.split(short, np.flatnonzero(np.diff(short) > 1) + 1):
        out.append((float(shown[g[0]]), float(shown[g[-1] + 1]), int(watched[g].min())))
    return out


def _expected_tasks(problem: LifelongProblem, run: _Run) -> tuple[list[Task], bool]:
    """The problem's tasks in reveal order, and whether they cycle (LoRR's pool)."""
    if problem.reveal is not None:
        return list(problem.tasks), True
    return tasks_of(problem, run.duration), False


def _check_tasks(problem: LifelongProblem, run: _Run, positions: np.ndarray, known: np.ndarray, report: _Report) -> None:
    """The tasks are the problem's, revealed no earlier than released, their errands done
    where the robot stands and in order, one task at a time per robot; the pool holds no
    more than its size; the finished count is the record's claim."""
    grid, width = problem.grid, problem.grid.width
    expected, cycles = _expected_tasks(problem, run)
    index = {name: i for i, name in enumerate(problem.names)}
    finished = 0
    of_robot: dict[str, list[_TaskRecord]] = defaultdict(list)
    reached = []  # (task, errand, robot, tick, cell): where the robot must be, judged at once below
    for task in run.tasks:
        k = task.index
        if task.id != k:
            report.add("task", f"tasks[{k}]: id is {task.id}, not {k} (tasks are numbered 0.. in reveal order)")
        want = expected[k % len(expected)] if cycles else expected[k] if k < len(expected) else None
        if want is None:
            report.add("task", f"task {k}: the problem has only {len(expected):,} task(s) in a run of {run.duration} ticks")
        elif tuple(task.errands) != tuple(want.errands):
            source = k % len(expected) if cycles else k
            report.add("task", f"task {k}: errands {[list(c) for c in task.errands]} are not the problem's task {source}: {[list(c) for c in want.errands]}")
        if want is not None and want.release is not None and task.revealed < want.release - _tol(want.release):
            report.add("task", f"task {k}: revealed at {_time(task.revealed)}, before its release at {_time(want.release)}")
        if not 0 <= task.revealed <= run.duration:
            report.add("task", f"task {k}: revealed at {_time(task.revealed)}, outside the run's ticks 0..{run.duration}")
        if task.robot is not None and task.robot not in index:
            report.add("task", f"task {k}: robot {task.robot!r} is not a robot of the problem")
        if len(task.done) > len(task.errands):
            report.add("errand", f"task {k}: {len(task.done)} errands done but it has {len(task.errands)}")
        if task.done and task.robot is None:
            report.add("errand", f"task {k}: errands are done but no robot is assigned")
        i = index.get(task.robot) if task.robot is not None else None
        for j, (t, cell) in enumerate(zip(task.done, task.errands)):
            if not 0 <= t <= run.duration:
                report.add("errand", f"task {k}: errand {j} done at tick {t}, outside the run's ticks 0..{run.duration}")
                continue
            if t < task.revealed - _tol(task.revealed):
                report.add("errand", f"task {k}: errand {j} done at tick {t}, before the task is revealed at {_time(task.revealed)}")
            if i is not None and known[i]:
                if 0 <= cell[0] < grid.width and 0 <= cell[1] < grid.height:
                    reached.append((k, j, i, t, cell[1] * width + cell[0]))
                else:
                    report.add("errand", f"task {k}: errand {j} {list(cell)} is outside the map")
        for j in range(1, min(len(task.done), len(task.errands))):
            a, b = task.done[j - 1], task.done[j]
            if b < a or (b == a and task.errands[j] != task.errands[j - 1]):
                report.add("order", f"task {k}: errand {j} done at tick {b}, {'before' if b < a else 'at the same tick as'} errand {j - 1} (tick {a})")
        complete = len(task.done) == len(task.errands) > 0
        finished += complete
        if task.done and task.robot is not None:
            of_robot[task.robot].append(task)
    if reached:
        k, j, i, t, cell = (np.array(column, dtype=np.int64) for column in zip(*reached))
        wrong = np.flatnonzero(positions[i, t] != cell)
        report.extend("errand", len(wrong), (
            f"task {k[w]}: errand {j[w]} {_cell(int(cell[w]), width)} done at tick {t[w]}, but robot {problem.names[i[w]]} is at {_cell(int(positions[i[w], t[w]]), width)}"
            for w in wrong
        ))
    for robot, mine in of_robot.items():
        mine.sort(key=lambda task: (task.done[0], task.index))
        for before, after in zip(mine, mine[1:]):
            if len(before.done) < len(before.errands):
                report.add("interleave", f"robot {robot}: does task {after.index}'s first errand at tick {after.done[0]} while task {before.index} is unfinished ({len(before.done)} of {len(before.errands)} errands done)")
            elif after.done[0] < before.done[-1] or (after.done[0] == before.done[-1] and after.errands[0] != before.errands[-1]):
                report.add("interleave", f"robot {robot}: does task {after.index}'s first errand at tick {after.done[0]}, not after finishing task {before.index} at tick {before.done[-1]}")
    if problem.reveal is not None:
        _check_pool(problem.reveal, run, report)
    elif len(run.tasks) < len(expected):
        # A task released by the run's last tick but one is revealed by its last tick (a later
        # one may fall after the last tick it is revealed at).
        missing = [k for k in range(len(run.tasks), len(expected)) if (expected[k].release or 0.0) <= run.duration - 1]
        if missing:
            report.add("task", f"the record lists {len(run.tasks):,} tasks, but task {missing[0]} (and {len(missing) - 1:,} more) arrive(s) by tick {run.duration - 1}")
    if run.tasks_finished is not None and run.tasks_finished != finished:
        report.add("metrics", f"metrics.tasks_finished is {run.tasks_finished:,} but {finished:,} tasks have all their errands done")


def _check_pool(size: int, run: _Run, report: _Report) -> None:
    """At no tick more than ``size`` tasks revealed and not finished (a task is finished at
    the tick of its last errand, so a task revealed at that tick takes its place)."""
    times, changes = [], []
    for task in run.tasks:
        times.append(task.revealed), changes.append(1)
        if len(task.done) == len(task.errands) > 0:
            times.append(max(float(task.done[-1]), task.revealed)), changes.append(-1)
    if not times:
        return
    order = np.lexsort((np.array(changes), np.array(times)))  # at one time, finishing first
    times_sorted, open_tasks = np.array(times)[order], np.cumsum(np.array(changes)[order])
    # The count that holds at a time is the one after all of that time's changes.
    last = np.r_[times_sorted[1:] != times_sorted[:-1], True]
    at, count = times_sorted[last], open_tasks[last]
    over = np.flatnonzero(count > size)
    if not len(over):
        return
    spans = np.split(over, np.flatnonzero(np.diff(over) > 1) + 1)
    report.extend("pool", len(spans), (
        f"{int(count[s].max()):,} tasks revealed and unfinished from {_time(at[s[0]])}"
        f"{f' to {_time(at[s[-1] + 1])}' if s[-1] + 1 < len(at) else ' to the end'}: more than the pool of {size:,}"
        for s in spans
    ))
