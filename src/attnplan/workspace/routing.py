"""Routes for a scenario's robots, turning it into a scheduling problem."""

from __future__ import annotations

from ..errors import InfeasibleError
from ..model import Problem, Robot, RouteRequest, Scenario
from .astar import shortest_path
from .critical import routed_robot


def route(scenario: Scenario, request: RouteRequest) -> Robot:
    """The robot driving ``request``'s shortest path (:func:`~.critical.routed_robot`).

    Raises
    ------
    InfeasibleError
        When no path joins the start and the goal.
    """
    path = shortest_path(scenario.grid, request.start, request.goal)
    if path is None:
        raise InfeasibleError(
            f"infeasible: robot {request.name} has no route from {list(request.start)} to {list(request.goal)} "
            "(blocked cells cut them apart)"
        )
    return routed_robot(scenario.grid, request, path)


def shortest_routes(scenario: Scenario) -> Problem:
    """Every robot on its shortest path (``--replan none``): robots will wait for operators."""
    robots = tuple(route(scenario, r) if isinstance(r, RouteRequest) else r for r in scenario.robots)
    return Problem(scenario.operators, robots, scenario.switch_time, team=scenario.team)
