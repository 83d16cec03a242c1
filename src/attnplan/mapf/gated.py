"""Attended PIBT: plans that keep the operators' capacity by construction, step after step.

The operators' repair (``repair``) mends a plan made without them; on dense maps (400 robots
on a 32x32 map) most of its re-planned robots find no room and the excess load falls too
slowly. This module plans the robots step by step with PIBT (``pibt.next_configuration``)
instead, as the lifelong planner does, with the operators handed out as tokens:

- a robot outside the zones whose next cell (nearest its goal) is dangerous asks for an
  operator; free ones go to the askers of highest priority; the others are *fenced*: PIBT
  never moves them, nor pushes them, onto a dangerous vertex, and those that are near a way
  round the zones (at most ``DETOUR`` times the way through, plus ``DETOUR_STEPS``) head
  round instead while they wait;
- a robot inside keeps its operator until it steps out; one that stops on its dangerous goal
  gives it back there and is pinned for good (should it leave later, its waits on the goal
  would count again, after the operator left), a wall in everyone's distances from then on;
  unless that walls another robot off from its goal: then it keeps its operator, and may be
  pushed, until pinning it walls nobody off;
- robots inside move first (so operators come back soon), then those holding one, then
  PIBT's priorities (steps since the robot last stood on its goal).

So at each step only robots holding an operator can touch a dangerous cell: at most p robots
need one (``spacetime.supervision``'s rule), and the solver verifies it before using the plan.
PIBT is not complete (it can livelock, and the fences and walls make that likelier): after a
stall the fences are dropped (``attended_pibt``), and the run stops, with None, after a
number of steps.
"""

from __future__ import annotations

import numpy as np

from .graph import UNREACHED, Graph, distance_tables
from .pibt import hold, next_configuration

DETOUR, DETOUR_STEPS = 1.5, 6  # a robot without an operator goes round when that is at most this long
STUCK = 4  # steps a robot holding an operator may wait outside before it gives it back
STALL = 60  # steps without a new least summed distance home before the fences are dropped


def attended_pibt(graph: Graph, starts: np.ndarray, goals: np.ndarray, danger: np.ndarray,
                  operators: int, max_steps: int, rng: np.random.Generator) -> np.ndarray | None:
    """Configurations (T+1, robots) from starts to goals in which at most ``operators``
    robots touch a dangerous cell per step (the module docstring), or None when PIBT does not
    bring every robot home within ``max_steps`` steps. When the gated robots stall (``STALL``
    steps without a new least summed distance home), the rest is plain PIBT, unfenced: the
    caller must then count the load (``spacetime.supervision``) and repair the steps over
    capacity."""
    robots = len(starts)
    n = len(graph.xs)
    ids = np.arange(robots)
    buffers = np.full(n, -1, np.int32), np.full(n, -1, np.int32)
    pibt_rng = np.array([rng.integers(1, 2**63)], np.uint64)
    here = starts.astype(np.int32).copy()
    # A robot parked in danger (not on its goal) holds an operator from t = 0: the caller
    # refuses more of them than operators (shared_map.require_parked_watched).
    granted = danger[here] & (here != goals)
    if granted.sum() > operators:
        return None
    pinned = danger[here] & (here == goals)  # on a dangerous goal: never moves (it needs nobody)
    # Pinned robots are walls from then on: PIBT's distances must know it, or robots whose way
    # led through one swing back and forth beside it for ever.
    dist, around = _tables(graph, danger, here[pinned], goals)
    waited = np.zeros(robots, np.int64)  # steps a granted robot has stood outside
    elapsed = np.zeros(robots, np.int64)
    still = np.zeros(robots, np.int64)  # steps since the robot last moved
    # Vertices outside the zones next to a dangerous one.
    border = ~danger & (np.where(graph.neighbours >= 0, danger[np.maximum(graph.neighbours, 0)], False)).any(axis=1)
    tie = rng.random(robots)
    rounding = np.zeros(robots, bool)
    rows = dist.copy()
    configs = [here.copy()]
    resting = np.zeros(robots, np.int64)  # a hemmed robot asks again from this step on
    best, stall, loose = 1 << 62, 0, None
    for step in range(max_steps):
        if (here == goals).all():
            return np.array(configs, np.int32)
        # Progress: the robots' summed distance home (on a large map nobody is home for the
        # first hundreds of steps, so counting arrivals would call that a stall).
        potential = int(np.minimum(dist[ids, here], n).sum())
        best, stall = (potential, 0) if potential < best else (best, stall + 1)
        if loose is None and stall > STALL:
            # Stuck (PIBT is not complete, and the fences make it worse): plain PIBT brings
            # the rest home, unfenced, and the caller's repair mends what that overloads.
            loose = _tables(graph, danger, np.zeros(0, np.int64), goals)[0]
            unfenced = np.zeros(robots, bool)
        if loose is not None:
            q_to = np.full(robots, -1, np.int32)
            order = np.argsort(-(elapsed + tie), kind="stable").astype(np.int32)
            if not next_configuration(graph.neighbours, graph.degree, graph.xs, graph.ys, graph.index, loose, goals, here,
                                      q_to, order, buffers[0], buffers[1], pibt_rng, unfenced, danger):
                q_to = _held(here, q_to)
            elapsed = np.where(q_to == goals, 0, elapsed + 1)
            here = q_to
            configs.append(here.copy())
            continue
        inside = danger[here]
        # Where each robot would go if nobody were in the way (through the zones).
        options = graph.neighbours[here]
        d = np.where(options >= 0, dist[ids[:, None], np.maximum(options, 0)], UNREACHED)
        wish = options[ids, np.argmin(d, axis=1)]
        wish = np.where((here == goals) | (wish < 0), here, wish)
        enters = ~inside & danger[wish] & ~pinned
        # A robot hemmed in at a zone's boundary asks too (after the robots heading in): with
        # an operator it may be pushed into the zone to make way. Fenced robots there are
        # what jams a dense map (a corridor whose side is a zone), as in the lifelong planner.
        hemmed = ~inside & ~enters & ~pinned & (still >= STUCK) & border[here] & (resting <= step)
        # Operators held outside by robots that no longer ask, or waited too long, go back;
        # a hemmed robot that gave its operator back unused lets others ask for a while (or
        # the same robots, first by their tie-breakers, would take them for ever).
        keep = inside | ((enters | hemmed) & (waited < STUCK))
        resting = np.where(granted & ~keep & hemmed, step + 4 * STUCK, resting)
        granted &= keep
        free = operators - int(granted.sum())
        if free > 0:
            askers = np.nonzero((enters | hemmed) & ~granted)[0]
            if askers.size:
                key = elapsed[askers] + still[askers] + rng.random(askers.size) + (1 << 40) * enters[askers]
                askers = askers[np.argsort(-key, kind="stable")]
                granted[askers[:free]] = True
        fenced = ~granted
        # Without an operator, round the zones where that is not much longer.
        detour = fenced & ~inside & (around[ids, here] < UNREACHED) & \
            (around[ids, here] <= DETOUR * dist[ids, here] + DETOUR_STEPS)
        changed = np.nonzero(detour != rounding)[0]
        if changed.size:
            rows[changed] = np.where(detour[changed, None], around[changed], dist[changed])
            rounding = detour
        q_to = np.full(robots, -1, np.int32)
        q_to[pinned] = here[pinned]
        away = here != goals  # (a robot home keeps PIBT's low priority, or none could push it)
        key = elapsed + ((1 << 40) * inside + (1 << 39) * granted) * away + tie
        order = np.argsort(-key, kind="stable").astype(np.int32)
        if not next_configuration(graph.neighbours, graph.degree, graph.xs, graph.ys, graph.index, rows, goals, here,
                                  q_to, order, buffers[0], buffers[1], pibt_rng, fenced, danger):
            # PIBT gave up (its push budget): the robots it placed move, the others wait,
            # and so does every robot that would move into the cell of one that waits.
            q_to = _held(here, q_to)
        moved = q_to != here
        # A robot out of the zones gives its operator back. One home on a dangerous goal gives
        # it back and is pinned there, unless that would wall another robot off from its
        # goal: then it keeps its operator (its waits there are watched) and may be pushed,
        # until pinning it walls nobody off.
        granted &= ~(inside & ~danger[q_to])
        for i in np.nonzero(danger[q_to] & (q_to == goals) & ~pinned)[0].tolist():
            pinned[i] = True
            trial = _tables(graph, danger, q_to[pinned], goals)
            free_robots = ~pinned
            if (trial[0][ids[free_robots], q_to[free_robots]] < UNREACHED).all() or not granted[i]:
                granted[i] = False
                dist, around = trial
                best = 1 << 62  # distances changed: progress is measured anew
                rounding = np.zeros(robots, bool)
                rows = dist.copy()
            else:
                pinned[i] = False
        waited = np.where(granted & ~danger[q_to] & ~moved, waited + 1, 0)
        elapsed = np.where(q_to == goals, 0, elapsed + 1)
        still = np.where(moved, 0, still + 1)
        here = q_to
        configs.append(here.copy())
    return np.array(configs, np.int32) if (here == goals).all() else None


def _tables(graph: Graph, danger: np.ndarray, walls: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steps to each goal (robots x vertices) with ``walls`` left out of the grid: through the
    zones, and round them (dangerous vertices lead nowhere; none for a dangerous goal)."""
    open_ = np.ones(len(graph.xs), bool)
    open_[walls] = False
    tables = []
    for keep in (open_, open_ & ~danger):
        usable = np.where(graph.neighbours >= 0, keep[np.maximum(graph.neighbours, 0)], False)
        order = np.argsort(~usable, axis=1, kind="stable")
        neighbours = np.where(np.take_along_axis(usable, order, 1), np.take_along_axis(graph.neighbours, order, 1), -1).astype(np.int32)
        degree = usable.sum(axis=1).astype(np.int32)
        degree[~keep] = 0
        tables.append(distance_tables(neighbours, degree, goals))
    tables[1][danger[goals]] = UNREACHED
    return tables[0], tables[1]


def _held(here: np.ndarray, q_to: np.ndarray) -> np.ndarray:
    """The step with robots PIBT left unplaced (-1) standing still (``pibt.hold``)."""
    waits = q_to < 0
    return hold(here, np.where(waits, here, q_to), waits, int(max(here.max(), q_to.max())) + 1).astype(np.int32)
