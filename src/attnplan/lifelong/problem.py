"""Lifelong problems: a map, robots, tasks that keep arriving, dangerous zones and operators.

Two inputs, one problem:

- a League of Robot Runners (LoRR) 2026 problem file as it is: its JSON names the map, the
  agents (start cells, linearised row * width + column) and the tasks (ordered errands); the
  task pool is kept at ``numTasksReveal x teamSize`` revealed tasks, cycling through the task
  file as LoRR does; ``delayConfig`` draws the robots' delays;
- attnplan's own (YAML): a ``workspace`` (as in problem files, 4-connected unless it says),
  ``robots`` with start cells, ``tasks`` (ordered errands, each with an optional release
  time) or ``arrivals`` (a seeded Poisson stream of random errands), ``operators`` and
  ``switch_time``; or ``lorr: FILE.json`` with zones and operators added to it:
  ``{lorr: random-example_400.json, operators: 8, workspace: {dangerous: [[x0, y0, x1, y1]]}}``.

Cells are (x, y) as everywhere in attnplan: x the column, y the row. A tick is one second;
a robot moves to a 4-neighbour cell (or waits) each tick. LoRR's turning actions and
``agentCounter`` (ticks per action) are read and not modelled: robots here turn in place
at no cost.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import InputError
from ..files import read_bytes
from ..io import MAX_AGENTS, _Fields, _parse_grid, _parse_operators, kind_of, read_document
from ..model import Cell, Operator
from ..workspace.grid import Grid
from ..workspace.movingai import load_map

LORR_KEYS = {"mapFile", "agentFile", "taskFile", "teamSize", "numTasksReveal", "delayConfig", "agentCounter", "agentSize", "version"}
DELAY_KEYS = {"seed", "minDelay", "maxDelay", "eventModel", "pDelay", "durationModel", "gaussMeanRatio", "gaussStdRatio"}
LIFELONG_KEYS = {"lorr", "workspace", "robots", "tasks", "arrivals", "reveal", "operators", "switch_time", "delays"}
LIFELONG_ROBOT_KEYS = {"name", "start", "type"}
TASK_KEYS = {"errands", "release"}
ARRIVAL_KEYS = {"rate", "errands", "seed"}
MAX_TASKS = 10_000_000
MAX_ERRANDS = 1_000


@dataclass(frozen=True)
class Task:
    """Errands to visit in order; ``release``: when it arrives (None: when the pool reveals it)."""

    errands: tuple[Cell, ...]
    release: float | None = None


@dataclass(frozen=True)
class Delays:
    """LoRR's ``delayConfig``: per tick, each robot is delayed (stands still) with chance
    ``p_delay`` (``bernoulli``) or the fleet gets Poisson(teamSize x p_delay) delays
    (``poisson``), each lasting ``min_delay`` to ``max_delay`` ticks (``uniform``, or a
    ``gaussian`` centred at ``mean_ratio`` of the range with ``std_ratio`` of it as sigma)."""

    seed: int = 0
    min_delay: int = 1
    max_delay: int = 1
    event_model: str = "bernoulli"
    p_delay: float = 0.0
    duration_model: str = "uniform"
    mean_ratio: float = 0.5
    std_ratio: float = 0.22


@dataclass(frozen=True)
class Arrivals:
    """A seeded stream of tasks: Poisson arrivals at ``rate`` per second, each with
    ``errands`` errands on free cells drawn uniformly."""

    rate: float
    errands: int = 2
    seed: int = 0


@dataclass(frozen=True, eq=False)
class LifelongProblem:
    """What a lifelong run needs. ``tasks`` in the order they are revealed; ``reveal``: the
    pool size kept revealed (None: every task arrives at its release time, or from
    ``arrivals``); ``operators`` 0 with no dangerous cell means nobody is needed."""

    grid: Grid
    names: tuple[str, ...]
    starts: tuple[Cell, ...]
    types: tuple[str | None, ...]
    tasks: tuple[Task, ...]
    reveal: int | None
    operators: int
    team: tuple[Operator, ...] = ()
    switch_time: float = 0.0
    delays: Delays | None = None
    arrivals: Arrivals | None = None
    source: str = "<lifelong>"

    @property
    def robots(self) -> int:
        return len(self.starts)

    @property
    def crew(self) -> tuple[Operator, ...]:
        """The operators as people (numbered when the problem gives a count)."""
        return self.team or tuple(Operator(f"operator {k + 1}") for k in range(self.operators))


def load_lifelong(path: str | os.PathLike[str]) -> LifelongProblem:
    """Read a LoRR problem file (``.json`` with ``mapFile``) or attnplan's lifelong YAML.

    Raises
    ------
    InputError
        One line naming the file and what is wrong: a start or an errand outside the map or
        on a blocked cell, two robots on one start cell, an errand no robot can reach, or one
        in a zone no operator can ever watch.
    """
    path = Path(path)
    data = read_document(path)
    if isinstance(data, Mapping) and "mapFile" in data:
        problem = _from_lorr(path, data)
    else:
        problem = _from_yaml(path, data)
    _validate(problem)
    return problem


# -- LoRR ---------------------------------------------------------------------------------


def _from_lorr(path: Path, data: Any, *, fields: _Fields | None = None) -> LifelongProblem:
    fields = fields or _Fields(path)
    top = fields.mapping(data, "", LORR_KEYS, {"mapFile", "agentFile", "taskFile", "teamSize"})
    folder = path.parent
    grid = load_map(folder / fields.string(top["mapFile"], "mapFile"), 4, lorr=True)
    team = fields.integer(top["teamSize"], "teamSize", minimum=1, maximum=MAX_AGENTS)
    agents_path = folder / fields.string(top["agentFile"], "agentFile")
    starts = _linear_cells(agents_path, _numbers(agents_path, team), grid, "agent")
    if len(starts) < team:
        raise fields.fail("teamSize", f"is {team:,} but {agents_path} lists only {len(starts):,} start cells")
    tasks_path = folder / fields.string(top["taskFile"], "taskFile")
    tasks = _lorr_tasks(tasks_path, grid)
    reveal = fields.number(top.get("numTasksReveal", 1), "numTasksReveal", positive=True)
    fields.integer(top.get("agentCounter", 1), "agentCounter", minimum=1)  # read, not modelled (the module docstring says why)
    size = fields.number(top.get("agentSize", 1.0), "agentSize", positive=True)
    if size > 1.0:
        raise fields.fail("agentSize", f"robots larger than a cell ({size:g}) are not supported: one robot per cell")
    delays = _delays(fields, top["delayConfig"]) if "delayConfig" in top else None
    return LifelongProblem(
        grid, tuple(f"r{k}" for k in range(team)), tuple(starts[:team]), (None,) * team, tuple(tasks),
        max(1, int(reveal * team)), 0, delays=delays, source=str(path),
    )


def _data_lines(path: Path) -> list[str]:
    """The lines of a LoRR agents or tasks file, without comments (``#``) and blank lines."""
    try:
        text = read_bytes(path, "LoRR file").decode("ascii")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None
    return [line.strip() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]


def _numbers(path: Path, wanted: int | None = None) -> list[int]:
    """An agents file: a count, then one linearised cell per line."""
    lines = _data_lines(path)
    if not lines or not lines[0].isdigit():
        raise InputError(f"{path}: the first line must be the number of agents")
    count = int(lines[0])
    if len(lines) - 1 < count:
        raise InputError(f"{path}: says {count:,} agents but lists {len(lines) - 1:,}")
    out = []
    for k, line in enumerate(lines[1 : count + 1]):
        if not line.lstrip("-").isdigit():
            raise InputError(f"{path}: agent {k}: {line!r} is not a cell number (row * width + column)")
        out.append(int(line))
    return out


def _linear_cells(path: Path, numbers: list[int], grid: Grid, what: str) -> list[Cell]:
    cells = []
    for k, n in enumerate(numbers):
        if not 0 <= n < grid.width * grid.height:
            raise InputError(f"{path}: {what} {k}: cell {n:,} is outside the {grid.width} x {grid.height} map")
        cells.append((n % grid.width, n // grid.width))
    return cells


def _lorr_tasks(path: Path, grid: Grid) -> list[Task]:
    lines = _data_lines(path)
    if not lines or not lines[0].isdigit():
        raise InputError(f"{path}: the first line must be the number of tasks")
    count = int(lines[0])
    if count == 0 or len(lines) - 1 < count:
        raise InputError(f"{path}: says {count:,} tasks but lists {len(lines) - 1:,}")
    if count > MAX_TASKS:
        raise InputError(f"{path}: {count:,} tasks is too many (at most {MAX_TASKS:,})")
    tasks = []
    for k, line in enumerate(lines[1 : count + 1]):
        parts = [p.strip() for p in line.split(",") if p.strip()]
        if not parts or not all(p.isdigit() for p in parts):
            raise InputError(f"{path}: task {k}: {line!r} is not a list of cell numbers")
        tasks.append(Task(tuple(_linear_cells(path, [int(p) for p in parts], grid, f"task {k}: errand"))))
    return tasks


def _delays(fields: _Fields, raw: Any) -> Delays:
    where = "delayConfig"
    entry = fields.mapping(raw, where, DELAY_KEYS, set())
    low = fields.integer(entry.get("minDelay", 1), f"{where}: minDelay", minimum=0)
    high = fields.integer(entry.get("maxDelay", low), f"{where}: maxDelay", minimum=low)
    event = fields.string(entry.get("eventModel", "bernoulli"), f"{where}: eventModel")
    if event not in ("bernoulli", "poisson"):
        raise fields.fail(f"{where}: eventModel", f"must be 'bernoulli' or 'poisson', not {event!r}")
    duration = fields.string(entry.get("durationModel", "uniform"), f"{where}: durationModel")
    if duration not in ("uniform", "gaussian"):
        raise fields.fail(f"{where}: durationModel", f"must be 'uniform' or 'gaussian', not {duration!r}")
    p = fields.number(entry.get("pDelay", 0.0), f"{where}: pDelay", minimum=0.0)
    if event == "bernoulli" and p > 1:
        raise fields.fail(f"{where}: pDelay", f"is a chance per robot and tick: at most 1, not {p:g}")
    return Delays(
        fields.integer(entry.get("seed", 0), f"{where}: seed", minimum=0), low, high, event, p, duration,
        fields.number(entry.get("gaussMeanRatio", 0.5), f"{where}: gaussMeanRatio", minimum=0.0),
        fields.number(entry.get("gaussStdRatio", 0.22), f"{where}: gaussStdRatio", minimum=0.0),
    )


# -- attnplan's lifelong YAML ------------------------------------------------------------------


def _from_yaml(path: Path, data: Any) -> LifelongProblem:
    fields = _Fields(path)
    top = fields.mapping(data, "", LIFELONG_KEYS, set())
    operators, team = _parse_operators(fields, top.get("operators", 0))
    switch = fields.number(top.get("switch_time", 0.0), "switch_time", minimum=0.0)
    delays = _delays(fields, top["delays"]) if "delays" in top else None
    if "lorr" in top:
        for key in ("robots", "tasks", "arrivals", "reveal"):
            if key in top:
                raise fields.fail(key, "comes from the LoRR file named by 'lorr'; give one or the other")
        lorr_path = Path(fields.string(top["lorr"], "lorr"))
        lorr_path = lorr_path if lorr_path.is_absolute() else path.parent / lorr_path
        base = _from_lorr(lorr_path, read_document(lorr_path))
        grid = base.grid
        if "workspace" in top:
            grid = _zones_on(fields, top["workspace"], grid, operators, team)
        return LifelongProblem(grid, base.names, base.starts, base.types, base.tasks, base.reveal, operators, team, switch,
                               delays or base.delays, source=str(path))
    for key in ("workspace", "robots"):
        if key not in top:
            raise fields.fail("", f"missing key {key!r} (or name a LoRR problem file with 'lorr')")
    spec = dict(fields.mapping(top["workspace"], "workspace", set(_WORKSPACE_KEYS), set()))
    spec.setdefault("connectivity", 4)
    if spec["connectivity"] != 4:
        raise fields.fail("workspace: connectivity", "lifelong robots move to 4-neighbours (as LoRR's): must be 4")
    grid = _parse_grid(fields, spec, path.parent, operators, team)
    names, starts, types = [], [], []
    robots = fields.sequence(top["robots"], "robots")
    if not robots:
        raise fields.fail("robots", "must list at least one robot")
    for k, raw in enumerate(robots):
        entry = fields.mapping(raw, f"robots[{k}]", LIFELONG_ROBOT_KEYS, {"start"})
        name = fields.string(entry.get("name", f"r{k}"), f"robots[{k}]: name")
        names.append(name)
        starts.append(_cell(fields, entry["start"], f"robots[{k}] ({name}): start", grid))
        types.append(fields.string(entry["type"], f"robots[{k}] ({name}): type") if "type" in entry else None)
    if len(set(names)) < len(names):
        twice = next(n for n in names if names.count(n) > 1)
        raise fields.fail("robots", f"two robots are named {twice!r}")
    if ("tasks" in top) == ("arrivals" in top):
        raise fields.fail("", "give 'tasks' (a list) or 'arrivals' (a rate), one of the two")
    tasks: list[Task] = []
    arrivals = None
    if "tasks" in top:
        for k, raw in enumerate(fields.sequence(top["tasks"], "tasks")):
            entry = fields.mapping(raw, f"tasks[{k}]", TASK_KEYS, {"errands"})
            errands = fields.sequence(entry["errands"], f"tasks[{k}]: errands")
            if not 1 <= len(errands) <= MAX_ERRANDS:
                raise fields.fail(f"tasks[{k}]: errands", f"must list 1 to {MAX_ERRANDS:,} cells, not {len(errands):,}")
            cells = tuple(_cell(fields, c, f"tasks[{k}]: errands[{j}]", grid) for j, c in enumerate(errands))
            release = fields.number(entry["release"], f"tasks[{k}]: release", minimum=0.0) if "release" in entry else None
            tasks.append(Task(cells, release))
        if not tasks:
            raise fields.fail("tasks", "must list at least one task")
    else:
        entry = fields.mapping(top["arrivals"], "arrivals", ARRIVAL_KEYS, {"rate"})
        arrivals = Arrivals(
            fields.number(entry["rate"], "arrivals: rate", positive=True),
            fields.integer(entry.get("errands", 2), "arrivals: errands", minimum=1, maximum=MAX_ERRANDS),
            fields.integer(entry.get("seed", 0), "arrivals: seed", minimum=0),
        )
    reveal = None
    if "reveal" in top:
        if any(t.release is not None for t in tasks) or arrivals is not None:
            raise fields.fail("reveal", "keeps a pool of tasks revealed; it cannot go with release times or arrivals")
        reveal = fields.integer(top["reveal"], "reveal", minimum=1)
    elif tasks and all(t.release is None for t in tasks):
        reveal = len(tasks)  # no release times: all are known from the start
    elif tasks and any(t.release is None for t in tasks):
        raise fields.fail("tasks", "give every task a release time, or none (then all are known from the start)")
    return LifelongProblem(grid, tuple(names), tuple(starts), tuple(types), tuple(tasks), reveal, operators, team, switch,
                           delays, arrivals, source=str(path))


_WORKSPACE_KEYS = ("width", "height", "connectivity", "obstacles", "dangerous", "map", "terrain")


def _zones_on(fields: _Fields, raw: Any, grid: Grid, operators: int, team) -> Grid:
    """A LoRR map with dangerous rectangles (and obstacles) added on top."""
    spec = fields.mapping(raw, "workspace", {"dangerous", "obstacles"}, set())
    # Parse on a stand-in of the map's size, then lay the rectangles on the map itself.
    stand_in = _parse_grid(fields, {"width": grid.width, "height": grid.height, "connectivity": 4, **spec}, Path("."), operators, team)
    blocked = grid.blocked | stand_in.blocked
    return with_zone_table(grid, blocked, stand_in)


def with_zone_table(grid: Grid, blocked: np.ndarray, zoned: Grid) -> Grid:
    """``grid`` with the blocked cells ``blocked`` and the dangerous cells and zones of
    ``zoned`` (a grid of the same size)."""
    return Grid(grid.width, grid.height, blocked, zoned.dangerous & ~blocked, 4, zoned.zone, zoned.zones)


def _cell(fields: _Fields, raw: Any, where: str, grid: Grid) -> Cell:
    if not isinstance(raw, list) or len(raw) != 2:
        raise fields.fail(where, f"must be a cell [x, y], not {kind_of(raw)}")
    x, y = (fields.integer(v, where, minimum=0) for v in raw)
    if not grid.inside((x, y)):
        raise fields.fail(where, f"cell [{x}, {y}] is outside the {grid.width} x {grid.height} map")
    return x, y


# -- what every problem must satisfy --------------------------------------------------------------


def _validate(problem: LifelongProblem) -> None:
    grid, source = problem.grid, problem.source
    where = {}
    for name, cell in zip(problem.names, problem.starts):
        if grid.is_blocked(cell):
            raise InputError(f"{source}: robot {name} starts on the blocked cell {list(cell)}")
        if cell in where:
            raise InputError(f"{source}: robots {where[cell]} and {name} both start on cell {list(cell)}")
        where[cell] = name
    checked = next((z for z in grid.zones if z.supervision is not None), None)
    if checked is not None:
        raise InputError(f"{source}: a zone asks for a supervision check; lifelong runs do not plan checks yet (leave 'supervision' out)")
    if grid.zone is not None:
        # A robot granted for one zone must not step straight into another that asks for
        # something else: it is granted at the boundary of safe and dangerous cells only.
        z = grid.zone
        for a, b, axis in ((z[:, :-1], z[:, 1:], "x"), (z[:-1, :], z[1:, :], "y")):
            touching = (a > 0) & (b > 0) & (a != b)
            if touching.any():
                y, x = map(int, np.argwhere(touching)[0])
                other = (x + 1, y) if axis == "x" else (x, y + 1)
                raise InputError(f"{source}: dangerous cells {[x, y]} and {list(other)} belong to zones that ask for different operators and touch; "
                                 "lifelong runs grant operators on entering from a safe cell: keep such zones a safe cell apart")
    labels = _components(grid)
    reachable = {labels[y, x] for x, y in problem.starts}
    crew = problem.crew
    for k, task in enumerate(problem.tasks):
        for j, cell in enumerate(task.errands):
            at = f"{source}: task {k}: errand {j} {list(cell)}"
            if grid.is_blocked(cell):
                raise InputError(f"{at} is on a blocked cell")
            if labels[cell[1], cell[0]] not in reachable:
                raise InputError(f"{at} cannot be reached from any robot's start")
            zone = grid.zone_at(cell)
            if zone is not None:
                _servable(problem, zone, at, crew)
    in_danger = [(n, c, t) for n, c, t in zip(problem.names, problem.starts, problem.types) if grid.is_dangerous(c)]
    for name, cell, kind in in_danger:
        _servable(problem, grid.zone_at(cell), f"{source}: robot {name} starts in a dangerous cell {list(cell)} and", crew, kind)
    needed = sum(grid.zone_at(c).operators for _, c, _ in in_danger)
    if needed > problem.operators:
        raise InputError(f"{source}: {len(in_danger)} robots start in dangerous cells and need {needed} operators from the start; there are {problem.operators}")


def _servable(problem: LifelongProblem, zone, at: str, crew, kind: str | None = None) -> None:
    """Refuse a dangerous cell that no set of operators can ever watch (count, skill, shifts)."""
    kinds = {kind} if kind is not None else set(problem.types)
    for robot_type in kinds:
        skills = frozenset(x for x in (robot_type, zone.skill) if x is not None)
        able = [o for o in crew if o.can_watch(skills)]
        if len(able) < zone.operators:
            who = f" with the skills {sorted(skills)}" if skills else ""
            raise InputError(f"{at} is in a zone that needs {zone.operators} operator(s){who}; only {len(able)} can ever watch it")


def _components(grid: Grid) -> np.ndarray:
    """Connected components of the free cells (4-connected); blocked cells are -1."""
    from scipy.ndimage import label

    labels, _ = label(~grid.blocked)
    labels = labels.astype(np.int64) - 1
    return labels


def tasks_of(problem: LifelongProblem, duration: float) -> list[Task]:
    """The tasks of a run of ``duration`` seconds: the problem's, or drawn from its arrivals."""
    if problem.arrivals is None:
        return list(problem.tasks)
    arrivals = problem.arrivals
    rng = np.random.default_rng(arrivals.seed)
    free = np.argwhere(~problem.grid.blocked)  # (y, x)
    labels = _components(problem.grid)
    reachable = {labels[y, x] for x, y in problem.starts}
    free = np.array([c for c in free if labels[c[0], c[1]] in reachable])
    out: list[Task] = []
    t = 0.0
    while True:
        t += float(rng.exponential(1.0 / arrivals.rate))
        if t >= duration or len(out) >= MAX_TASKS:
            return out
        picks = free[rng.integers(len(free), size=arrivals.errands)]
        out.append(Task(tuple((int(x), int(y)) for y, x in picks), math.floor(t)))
