"""Fixed routes on a shared map: when each robot moves so that none drives through another.

Prioritized planning in discrete steps: robots are planned one after another along their own
routes (at each step a robot waits or advances one cell), avoiding the cells, swaps and
diagonal blocks that robots planned before it use, and never both following a robot into
its cell and being followed into its own at one step (a rotation the temporal plan graph
cannot time). A robot stays at its goal once there, so a robot planned later may not pass
through it afterwards. When an order fails, the robot that failed moves to the front and
planning starts again; when no order found works, the pair that blocks is named.

The result is a discrete solution; its temporal plan graph (tpg.py) gives the precedences
that keep any timing collision-free.
"""

from __future__ import annotations

import heapq
import time
from collections import defaultdict
from collections.abc import Sequence

from ..errors import InfeasibleError
from ..model import Cell


class _Reservations:
    """What the robots planned so far use, step by step."""

    def __init__(self) -> None:
        self.cells: dict[int, dict[Cell, int]] = defaultdict(dict)     # step -> cell -> robot
        self.moves: dict[int, dict[Cell, Cell]] = defaultdict(dict)    # step -> from -> to (move during step -> step + 1)
        self.blocks: dict[int, set[Cell]] = defaultdict(set)
        self.entered: dict[int, set[Cell]] = defaultdict(set)          # step -> cells moved into
        self.parked: dict[Cell, tuple[int, int]] = {}                  # cell -> (from step, robot) forever
        self.last_use: dict[Cell, int] = defaultdict(lambda: -1)       # the last step a cell is held
        self.supervised: dict[int, int] = defaultdict(int)             # step -> robots needing an operator

    def holder(self, cell: Cell, step: int) -> int | None:
        parked = self.parked.get(cell)
        if parked is not None and step >= parked[0]:
            return parked[1]
        return self.cells[step].get(cell)

    def add(self, robot: int, path: list[Cell], supervised: Sequence[bool]) -> None:
        for step, flag in enumerate(supervised):
            self.supervised[step] += flag
        for step, cell in enumerate(path):
            self.cells[step][cell] = robot
            self.last_use[cell] = max(self.last_use[cell], step)
        for step, (a, b) in enumerate(zip(path, path[1:])):
            if a != b:
                self.moves[step][a] = b
                self.entered[step].add(b)
                if a[0] != b[0] and a[1] != b[1]:
                    self.blocks[step].add((min(a[0], b[0]), min(a[1], b[1])))
        self.parked[path[-1]] = (len(path) - 1, robot)


def needs_operator(danger: Sequence[bool], k: int, k_next: int) -> bool:
    """Whether a robot going from route cell ``k`` to ``k_next`` (the same cell: a wait) in
    one step is strictly inside a critical segment at some time of that step.

    A move touching a dangerous cell is (the segment starts halfway into the edge entering
    it); a wait is when the cell is dangerous, also at the robot's start (parked in danger,
    it is watched from t = 0: docs/glossary.md), but not at its goal (arrived: finished).
    """
    if k_next != k:
        return danger[k] or danger[k_next]
    return danger[k] and k < len(danger) - 1


def _plan_one(
    route: Sequence[Cell], danger: Sequence[bool], taken: _Reservations, horizon: int, operators: int | None,
    deadline: float | None = None,
) -> tuple[list[int] | None, int | None]:
    """The earliest arrival along ``route`` (A* over (index, step)), as the route index at
    each step; with ``operators``, at most that many robots need one at any step. On
    failure, also the robot most in the way (a parked robot on the route, or the holder of
    the start). Past ``deadline`` it gives up (None, None)."""
    goal_index = len(route) - 1
    start = route[0]
    if taken.holder(start, 0) is not None:
        return None, taken.holder(start, 0)
    queue = [(goal_index, 0, 0)]  # (step + remaining cells, step, index)
    parent: dict[tuple[int, int], tuple[int, int] | None] = {(0, 0): None}
    blocker: int | None = None
    popped = 0
    while queue:
        _, step, k = heapq.heappop(queue)
        popped += 1
        if deadline is not None and popped % 4096 == 0 and time.monotonic() > deadline:
            return None, None
        cell = route[k]
        if k == goal_index and _free_forever(taken, cell, step):
            states = [(k, step)]
            while parent[states[-1]] is not None:
                states.append(parent[states[-1]])
            return [i for i, _ in reversed(states)], None
        if step >= horizon:
            continue
        entering_mine = cell in taken.entered[step]  # somebody follows into my cell
        options = []
        # Wait: the cell must stay mine at step + 1.
        if taken.holder(cell, step + 1) is None:
            options.append(k)
        if k < goal_index:
            nxt = route[k + 1]
            holder_next = taken.holder(nxt, step + 1)
            occupant = taken.holder(nxt, step)
            swap = taken.moves[step].get(nxt) == cell
            diagonal = nxt[0] != cell[0] and nxt[1] != cell[1]
            crossing = diagonal and (min(cell[0], nxt[0]), min(cell[1], nxt[1])) in taken.blocks[step]
            following = occupant is not None  # it leaves this step (else holder_next is set)
            if holder_next is None and not swap and not crossing and not (following and entering_mine):
                options.append(k + 1)
            elif holder_next is not None and nxt in taken.parked and step + 1 >= taken.parked[nxt][0]:
                blocker = taken.parked[nxt][1]
        full = operators is not None and taken.supervised[step] >= operators
        for option in options:
            if full and needs_operator(danger, k, option):
                continue  # every operator is busy during this step
            state = (option, step + 1)
            if state not in parent:
                parent[state] = (k, step)
                heapq.heappush(queue, (step + 1 + goal_index - option, step + 1, option))
    return None, blocker


def _free_forever(taken: _Reservations, cell: Cell, step: int) -> bool:
    """No robot planned so far comes to ``cell`` at or after ``step`` (so we may park there)."""
    return taken.last_use[cell] < step and cell not in taken.parked


def plan_fixed_routes(
    routes: Sequence[Sequence[Cell]],
    names: Sequence[str],
    *,
    danger: Sequence[Sequence[bool]] | None = None,
    operators: int | None = None,
    attempts: int = 20,
    time_limit: float | None = None,
) -> list[list[Cell]]:
    """Synchronous discrete paths (one cell per step, the same length for all) that follow
    ``routes`` with waits and keep the robots apart.

    With ``danger`` (per route cell, whether it is dangerous) and ``operators``, at most
    that many robots need an operator at any step (:func:`needs_operator`), so that the
    operators can be ordered along the steps (see ``schedule.operator_order``).

    Raises
    ------
    InfeasibleError
        When no priority order found within ``attempts`` (or ``time_limit`` seconds) lets
        every robot through; the message names a robot and the one in its way.
    """
    deadline = None if time_limit is None else time.monotonic() + time_limit
    danger = [[False] * len(r) for r in routes] if danger is None else danger
    order = sorted(range(len(routes)), key=lambda r: -len(routes[r]))  # longest routes first
    horizon = 2 * sum(len(r) for r in routes) + len(routes) + 1
    last_failure = None
    for attempt in range(attempts):
        if attempt and deadline is not None and time.monotonic() > deadline:
            break
        taken = _Reservations()
        indices: dict[int, list[int]] = {}
        failed = None
        for r in order:
            if deadline is not None and time.monotonic() > deadline:
                raise InfeasibleError(f"no way found to keep the robots apart along their routes within {time_limit:g} s")
            route = [tuple(c) for c in routes[r]]
            along, blocker = _plan_one(route, danger[r], taken, horizon, operators, deadline)
            if along is None:
                failed, last_failure = r, (r, blocker)
                break
            indices[r] = along
            flags = [needs_operator(danger[r], a, b) for a, b in zip(along, along[1:])]
            taken.add(r, [route[k] for k in along], flags)
        if failed is None:
            length = max(len(p) for p in indices.values())
            return [[tuple(routes[r][k]) for k in indices[r]] + [tuple(routes[r][-1])] * (length - len(indices[r])) for r in range(len(routes))]
        order.remove(failed)
        order.insert(0, failed)
    r, blocker = last_failure
    other = f" (robot {names[blocker]} is in its way)" if blocker is not None else ""
    raise InfeasibleError(
        f"infeasible: robot {names[r]} cannot follow its route without driving through another robot{other}; "
        "re-route the robots (joint re-planning) or move a start or goal"
    )
