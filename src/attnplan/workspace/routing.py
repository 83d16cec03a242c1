"""Routes for a scenario's robots, turning it into a scheduling problem."""

from __future__ import annotations

from ..errors import InfeasibleError
from ..model import Problem, Robot, RouteRequest, Scenario
from .astar import shortest_path
from .critical import routed_robot


def route(scenario: Scenario, request: RouteRequest) -> Robot:
    """The robot driving ``request``'s shortest path (:func:`~.critical.routed_robot`), with
    the needs and checks of the zones it crosses.

    Raises
    ------
    InfeasibleError
        When no path joins the start and the goal, or when the path crosses a zone that too
        few operators can watch a robot of this type in (its skill and the type's together).
    """
    path = shortest_path(scenario.grid, request.start, request.goal)
    if path is None:
        raise InfeasibleError(
            f"infeasible: robot {request.name} has no route from {list(request.start)} to {list(request.goal)} "
            "(blocked cells cut them apart)"
        )
    robot = routed_robot(scenario.grid, request, path)
    _watchable(scenario, robot)
    return robot


def _watchable(scenario: Scenario, robot: Robot) -> None:
    """Refuse a route through a zone whose skill, with the robot's type, too few named operators
    have (io checks each alone; only a route says which robot meets which zone)."""
    if not scenario.team or robot.type is None:
        return
    for k, (s, f) in enumerate(robot.critical):
        skills, count = robot.skills_for(k), robot.need(k).operators
        able = [o.name for o in scenario.team if o.can_watch(skills)]
        if len(able) < count:
            who = f"only {len(able)} can ({', '.join(able)})" if able else "no operator has them all"
            raise InfeasibleError(
                f"infeasible: robot {robot.name} (type {robot.type}) crosses a dangerous zone between {s:g} and {f:g} along its "
                f"route that needs {count} operator(s) with the skill(s) {', '.join(sorted(skills))}; {who}"
            )


def shortest_routes(scenario: Scenario) -> Problem:
    """Every robot on its shortest path (``--replan none``): robots will wait for operators."""
    robots = tuple(route(scenario, r) if isinstance(r, RouteRequest) else r for r in scenario.robots)
    return Problem(scenario.operators, robots, scenario.switch_time, team=scenario.team)
