"""OMPL's geometric RRT* on an attnplan coordination-space instance, for comparison benchmarks.

The coordination space is X = [0, l_0] x ... x [0, l_{m-1}]; a point is free when at most p
robots are strictly inside one of their critical segments. OMPL (PyPI ``ompl==2.0.1``, nanobind
bindings) plans in a ``RealVectorStateSpace(m)`` with Python subclasses of
``StateValidityChecker`` (point test), ``MotionValidator`` (exact, monotone edge test) and
``OptimizationObjective`` (weighted L-infinity motion cost, summed along the path). The
returned path is re-checked and re-costed here in Python, independently of OMPL.

    python bench/ompl_rrt.py        # a 3-robot demo, p = 1
"""

from __future__ import annotations

import bisect
import time
from collections.abc import Sequence

try:
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou
except ImportError:  # pragma: no cover - depends on the environment
    ob = og = ou = None

Segment = tuple[float, float]


def ompl_available() -> bool:
    """True when OMPL's Python bindings (base, geometric, util) can be imported."""
    return ob is not None and og is not None and ou is not None


# --- exact geometry, independent of OMPL -------------------------------------------------


class _Instance:
    """Per-robot segment tables with the point test, the exact edge test and the edge cost."""

    def __init__(self, lengths, speeds, segments, operators):
        self.m = len(lengths)
        if not (len(speeds) == len(segments) == self.m):
            raise ValueError("lengths, speeds and segments must have one entry per robot")
        self.lengths = [float(x) for x in lengths]
        self.inv_speeds = [1.0 / float(v) for v in speeds]
        self.p = int(operators)
        self.starts = [[float(s) for s, _ in segs] for segs in segments]
        self.ends = [[float(f) for _, f in segs] for segs in segments]
        self.goal_tolerance = 1e-6 * max(self.lengths)

    def inside(self, i: int, x: float) -> bool:
        """Whether robot i at coordinate x is strictly inside one of its segments."""
        k = bisect.bisect_right(self.ends[i], x)  # first segment with f > x
        return k < len(self.ends[i]) and self.starts[i][k] < x

    def point_free(self, x: Sequence[float]) -> bool:
        """At most p robots strictly inside a critical segment."""
        return sum(1 for i in range(self.m) if self.inside(i, x[i])) <= self.p

    def edge_free(self, x: Sequence[float], y: Sequence[float]) -> bool:
        """Exact test of the straight edge x -> y (direction-agnostic; see ``edge_valid``).

        Each robot is inside each segment on an open lam-interval of [0, 1]; the edge is free
        iff no lam is covered by more than p intervals over a positive length.
        """
        events = []  # (lam, +1 start / -1 end); ends sort before starts at equal lam
        for i in range(self.m):
            xi, d = x[i], y[i] - x[i]
            ss, ff = self.starts[i], self.ends[i]
            if d == 0.0:
                if self.inside(i, xi):
                    events.append((0.0, 1))
                    events.append((1.0, -1))
                continue
            lo, hi = (xi, xi + d) if d > 0 else (xi + d, xi)
            k = bisect.bisect_right(ff, lo)
            while k < len(ss) and ss[k] < hi:
                a, b = (ss[k] - xi) / d, (ff[k] - xi) / d
                if a > b:
                    a, b = b, a
                a, b = max(a, 0.0), min(b, 1.0)
                if b > a:
                    events.append((a, 1))
                    events.append((b, -1))
                k += 1
        if len(events) <= 2 * self.p:
            return True
        events.sort()
        count = 0
        for _, delta in events:
            count += delta
            if count > self.p:
                return False
        return True

    def edge_valid(self, x: Sequence[float], y: Sequence[float]) -> bool:
        """Monotone (y >= x componentwise) and free."""
        return all(y[i] >= x[i] for i in range(self.m)) and self.edge_free(x, y)

    def edge_cost(self, x: Sequence[float], y: Sequence[float]) -> float:
        """Weighted L-infinity length max_i |y_i - x_i| / v_i, in seconds."""
        return max(abs(y[i] - x[i]) * self.inv_speeds[i] for i in range(self.m))

    def path_cost(self, path: Sequence[Sequence[float]]) -> float:
        """Makespan of a polyline: the sum of its edge costs."""
        return sum(self.edge_cost(a, b) for a, b in zip(path, path[1:]))

    def path_problem(self, path: Sequence[Sequence[float]]) -> str | None:
        """None for a valid plan from 0 to l, else what is wrong with it."""
        if not path:
            return "empty path"
        if any(c != 0.0 for c in path[0]):
            return f"path starts at {list(path[0])}, not at the origin"
        if any(abs(c - l) > self.goal_tolerance for c, l in zip(path[-1], self.lengths)):
            return f"path ends at {list(path[-1])}, not at {self.lengths}"
        for k, (a, b) in enumerate(zip(path, path[1:])):
            if not all(b[i] >= a[i] for i in range(self.m)):
                return f"edge {k} is not monotone"
            if not self.edge_free(a, b):
                return f"edge {k} is not free"
        return None


# --- OMPL glue ---------------------------------------------------------------------------

if ompl_available():

    class _PointChecker(ob.StateValidityChecker):
        """Point test: at most p robots strictly inside a critical segment."""

        def __init__(self, si, inst: _Instance):
            super().__init__(si)
            self._inst = inst

        def isValid(self, state) -> bool:
            return self._inst.point_free(state[0 : self._inst.m])

    class _EdgeValidator(ob.MotionValidator):
        """Exact edge test that also rejects non-monotone motions."""

        def __init__(self, si, inst: _Instance):
            super().__init__(si)
            self._inst = inst
            self.calls = 0
            self.valid = 0

        def checkMotion(self, s1, s2) -> bool:
            self.calls += 1
            m = self._inst.m
            ok = self._inst.edge_valid(s1[0:m], s2[0:m])
            self.valid += ok
            return ok

    class _MakespanObjective(ob.OptimizationObjective):
        """Motion cost max_i |dx_i| / v_i; state cost zero; costs add along the path."""

        def __init__(self, si, inst: _Instance):
            super().__init__(si)
            self._inst = inst

        def stateCost(self, state):
            return ob.Cost(0.0)

        def motionCost(self, s1, s2):
            m = self._inst.m
            return ob.Cost(self._inst.edge_cost(s1[0:m], s2[0:m]))


def _set_state(state, values: Sequence[float]) -> None:
    for i, v in enumerate(values):
        state[i] = float(v)


def ompl_rrtstar(
    lengths,
    speeds,
    segments,
    operators,
    *,
    time_limit: float,
    seed: int,
    max_iterations: int | None = None,
) -> dict:
    """Run OMPL's geometric RRTstar on one instance; see the module docstring.

    Stops after ``time_limit`` seconds, or earlier once ``planner.numIterations()`` reaches
    ``max_iterations``. Returns iterations, seconds (wall time of solve), iterations_per_second,
    solved (an exact solution that passes our own check), cost (recomputed here from the
    path's states), path (list of states) and note.
    """
    if not ompl_available():
        raise RuntimeError("OMPL's Python bindings are not installed (pip install ompl==2.0.1)")
    inst = _Instance(lengths, speeds, segments, operators)
    m = inst.m
    notes: list[str] = []

    previous_level = ou.getLogLevel()
    try:
        # setSeed logs an error (yet still reseeds the seed generator) once any RNG exists.
        ou.setLogLevel(ou.LOG_NONE)
        ou.RNG.setSeed(int(seed))
        ou.setLogLevel(ou.LOG_WARN)

        space = ob.RealVectorStateSpace(m)
        bounds = ob.RealVectorBounds(m)
        for i, length in enumerate(inst.lengths):
            bounds.setLow(i, 0.0)
            bounds.setHigh(i, length)
        space.setBounds(bounds)

        si = ob.SpaceInformation(space)
        checker = _PointChecker(si, inst)
        validator = _EdgeValidator(si, inst)
        si.setStateValidityChecker(checker)
        si.setMotionValidator(validator)
        si.setup()

        start, goal = si.allocState(), si.allocState()
        _set_state(start, [0.0] * m)
        _set_state(goal, inst.lengths)
        pdef = ob.ProblemDefinition(si)
        pdef.setStartAndGoalStates(start, goal, inst.goal_tolerance)
        objective = _MakespanObjective(si, inst)
        pdef.setOptimizationObjective(objective)

        planner = og.RRTstar(si)
        planner.setProblemDefinition(pdef)
        planner.setup()

        ptc = ob.timedPlannerTerminationCondition(float(time_limit))
        if max_iterations is not None:
            limit = int(max_iterations)
            ptc = ob.plannerOrTerminationCondition(
                ptc, ob.PlannerTerminationCondition(lambda: planner.numIterations() >= limit)
            )

        t0 = time.perf_counter()
        status = planner.solve(ptc)
        seconds = time.perf_counter() - t0

        iterations = int(planner.numIterations())
        data = ob.PlannerData(si)
        planner.getPlannerData(data)
        vertices = int(data.numVertices())
        del data
        exact = status.getStatus() == ob.PlannerStatus.EXACT_SOLUTION and pdef.hasExactSolution()
        path = None
        if pdef.hasSolution():
            path = [list(s[0:m]) for s in pdef.getSolutionPath().getStates()]
        ompl_cost = planner.bestCost().value() if exact else None
        notes.append(
            f"status {status.asString()}; iterations = RRTstar.numIterations(); "
            f"{validator.calls} motion checks ({validator.valid} valid)"
        )
        # Drop the C++-held Python objects in order, so nanobind sees no leaks at exit.
        del planner, ptc, pdef, objective, validator, checker, si, space, start, goal
    finally:
        ou.setLogLevel(previous_level)

    solved, cost = False, None
    if exact and path is not None:
        problem = inst.path_problem(path)
        if problem is None:
            solved, cost = True, inst.path_cost(path)
            if ompl_cost is not None and abs(ompl_cost - cost) > 1e-6 * max(1.0, cost):
                notes.append(f"OMPL's own cost {ompl_cost:.6g} differs from ours")
        else:
            notes.append(f"OMPL's exact solution fails our check: {problem}")
    elif path is not None:
        notes.append("approximate solution only")
    if max_iterations is not None and iterations >= max_iterations:
        notes.append(f"stopped at max_iterations={max_iterations}")

    return {
        "iterations": iterations,
        "vertices": vertices,
        "seconds": seconds,
        "iterations_per_second": iterations / seconds if seconds > 0 else 0.0,
        "solved": solved,
        "cost": cost,
        "path": path if solved else None,
        "note": "; ".join(notes),
    }


if __name__ == "__main__":
    if not ompl_available():
        raise SystemExit("OMPL is not installed: pip install ompl==2.0.1")
    result = ompl_rrtstar(
        [60.0, 58.0, 55.0],
        [1.0, 1.0, 1.0],
        [[(5, 12), (18, 26), (44, 50)], [(15, 24), (36, 40), (45, 52)], [(20, 30)]],
        1,
        time_limit=2.0,
        seed=1,
    )
    print({k: v for k, v in result.items() if k != "path"})
