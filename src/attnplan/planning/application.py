"""A request -> a checked plan: the one place that picks the planner for a problem.

The command line (``attnplan solve``), sweeps (``experiments.sweep.execute_run``) and any
later service describe what they want as a :class:`PlanRequest` and call
:func:`checked_plan`; none of them chooses a planner itself. The choice:

- a :class:`~attnplan.model.Problem` (robots with fixed trajectories):
  :func:`attnplan.planning.planner.solve` with the solver;
- a :class:`~attnplan.model.Scenario` whose robots may drive through each other
  (``collisions: false``): :func:`attnplan.planning.replan.replan` with the re-planning mode,
  every scheduling call with the solver and its options;
- a scenario whose robots have bodies (``collisions: true``, the default):
  :func:`attnplan.planning.shared_map.replan_with_bodies`, whose candidate routes are kept
  apart through a plan graph; the solver and its options choose the routes of the
  re-planning mode's candidate.

A margin and a robust plan's speed noise go to whichever planner runs. Each of those entry
points runs the independent checker (and, for bodies, the exact collision test) on the plan
before returning it, so every plan this module returns has been checked.

A request that cannot be planned as asked is refused up front with one line in the
problem's words (:class:`~attnplan.errors.InputError`); callers with flags of their own
(the command line) name the flag themselves, from :func:`option_conflicts`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from ..errors import InputError
from ..model import Margin, Plan, Problem, Progress, Robustness, Scenario
from .planner import SOLVERS, solve
from .replan import REPLAN_MODES, replan
from .shared_map import replan_with_bodies

# Solver-specific options (keyword arguments of the solvers' functions) and the solvers that
# take them; a request naming another option is refused.
SOLVER_OPTIONS: dict[str, tuple[str, ...]] = {
    "workers": ("exact",),
    "samples": ("rrt",),
    "steer": ("rrt",),
    "gamma": ("rrt",),
    "goal_bias": ("rrt",),
    "metric": ("rrt",),
    "edge_test": ("rrt",),
    "on_tree": ("rrt",),
    "resolution": ("lattice",),
}

# The re-planning mode of a workspace when the request names none.
DEFAULT_REPLAN = "joint"

# The solvers each re-planning mode schedules with. sipp and joint schedule every candidate
# route set they try, which the coordination-space planners are far too slow for; paper's
# judge is always Attention RRT* (the paper's), so rrt or auto (the mode's own choice).
MODE_SOLVERS: dict[str, tuple[str, ...]] = {
    "none": tuple(SOLVERS),
    "paper": ("rrt", "auto"),
    "sipp": ("auto", "exact", "greedy"),
    "joint": ("auto", "exact", "greedy"),
}

# What the paper's judge draws is fixed by the paper, except how many samples.
PAPER_OPTIONS = ("samples",)


@dataclass(frozen=True)
class PlanRequest:
    """What to plan and how.

    Parameters
    ----------
    problem : Problem or Scenario
        Robots with fixed trajectories, or a workspace (a map with route requests).
    solver : str
        A name of :data:`attnplan.planning.planner.SOLVERS`.
    replan : str or None
        A workspace's re-planning mode (:data:`attnplan.planning.replan.REPLAN_MODES`);
        None: :data:`DEFAULT_REPLAN` for a workspace. A problem without a workspace has no
        routes to re-plan: only None or ``"none"``.
    margin : Margin or None
        Supervision padded around every stay; a margin of zero is no margin.
    robust : Robustness or None
        Plan for this drive noise (docs/robust.md).
    time_limit : float
        Seconds for the whole request (as each planner reads it).
    seed : int
        Every random choice follows from it.
    progress : callable or None
        Called with :class:`~attnplan.model.Progress` as the solver improves (problems, and
        workspaces without bodies).
    options : mapping
        Solver-specific options, names of :data:`SOLVER_OPTIONS` (``on_tree``: a callable
        given the RRT* tree, for saving it).
    """

    problem: Problem | Scenario
    solver: str = "auto"
    replan: str | None = None
    margin: Margin | None = None
    robust: Robustness | None = None
    time_limit: float = 10.0
    seed: int = 0
    progress: Callable[[Progress], None] | None = None
    options: Mapping[str, Any] = field(default_factory=dict)

    @property
    def mode(self) -> str | None:
        """The re-planning mode that runs: None for a problem without a workspace."""
        if not isinstance(self.problem, Scenario):
            return None
        return DEFAULT_REPLAN if self.replan is None else self.replan


def option_conflicts(request: PlanRequest) -> dict[str, str]:
    """The request's solver options that cannot apply to it, each with the reason (a phrase
    that follows the option's name: "applies to the rrt solver only, not exact").

    Options unknown to :data:`SOLVER_OPTIONS` are not listed here; :func:`checked_plan`
    refuses them.
    """
    mode = request.mode
    bodies = isinstance(request.problem, Scenario) and request.problem.collisions
    out: dict[str, str] = {}
    for name in request.options:
        solvers = SOLVER_OPTIONS.get(name)
        if solvers is None:
            continue
        if bodies and mode == "none":
            out[name] = (
                "does not apply to robots that share a map with bodies under re-planning 'none': they keep their shortest "
                "routes and are timed through their plan graph, so no solver runs"
            )
        elif mode == "paper" and name not in PAPER_OPTIONS:
            out[name] = (
                "does not apply to re-planning 'paper': its judge is Attention RRT* with the paper's settings, "
                f"of which only {', '.join(PAPER_OPTIONS)} may be changed"
            )
        elif mode != "paper" and request.solver not in solvers:
            out[name] = f"applies to the {_either(solvers)} solver only, not {request.solver}"
    return out


def _either(names: tuple[str, ...]) -> str:
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


def validate_request(request: PlanRequest) -> None:
    """Refuse a request that cannot be planned as asked, with one line saying why.

    Raises
    ------
    InputError
        An unknown solver, mode or option; a mode or option that does not apply; a time
        limit that is not a positive number.
    """
    if request.solver not in SOLVERS:
        raise InputError(f"unknown solver {request.solver!r}; choose one of {', '.join(sorted(SOLVERS))}")
    if not (isinstance(request.time_limit, (int, float)) and request.time_limit > 0 and not math.isnan(request.time_limit)):
        raise InputError(f"the time limit must be a positive number of seconds, not {request.time_limit!r}")
    if request.replan is not None and request.replan not in REPLAN_MODES:
        raise InputError(f"unknown re-planning mode {request.replan!r}; choose one of {', '.join(REPLAN_MODES)}")
    mode = request.mode
    if mode is None and request.replan not in (None, "none"):
        raise InputError(
            f"re-planning {request.replan!r} chooses routes on a map, and this problem has none: "
            "its robots have fixed trajectories (re-planning 'none' only)"
        )
    if mode is not None and request.solver not in MODE_SOLVERS[mode]:
        if mode == "paper":
            raise InputError(f"re-planning 'paper' judges routes with Attention RRT* (the paper's judge): solver rrt or auto, not {request.solver}")
        raise InputError(
            f"re-planning {mode!r} schedules every candidate route set it tries, with the {_either(MODE_SOLVERS[mode])} "
            f"solver, not {request.solver}"
        )
    unknown = [name for name in request.options if name not in SOLVER_OPTIONS]
    if unknown:
        raise InputError(f"unknown solver option {unknown[0]!r}; the options are {', '.join(SOLVER_OPTIONS)}")
    conflict = next(iter(option_conflicts(request).items()), None)
    if conflict is not None:
        raise InputError(f"solver option {conflict[0]!r} {conflict[1]}")


def checked_plan(request: PlanRequest) -> Plan:
    """Plan ``request`` with the planner its problem needs; the plan has passed the checker.

    Raises
    ------
    InputError
        The request cannot be planned as asked (see :func:`validate_request`), or the
        planner refuses the combination of features.
    InfeasibleError, NoPlanFoundError
        No plan exists, or none was found within the time limit.
    PlanCheckError
        The checker rejects a planner's plan: a bug in attnplan.
    """
    validate_request(request)
    problem, options = request.problem, dict(request.options)
    margin = request.margin if request.margin is not None and (request.margin.seconds > 0 or request.margin.fraction > 0) else None
    reserve: dict[str, Any] = {}
    if margin is not None:
        reserve["margin"] = margin
    if request.robust is not None:
        reserve["robust"] = request.robust
    progress = {} if request.progress is None else {"progress": request.progress}
    if not isinstance(problem, Scenario):
        return solve(problem, request.solver, time_limit=request.time_limit, seed=request.seed, **progress, **options, **reserve)
    mode = request.mode
    # The paper's judge takes its samples apart from the other scheduling calls' options.
    samples = {"samples": options["samples"]} if mode == "paper" and "samples" in options else {}
    if not problem.collisions:
        return replan(
            problem, mode, solver=request.solver, time_limit=request.time_limit, seed=request.seed, **samples,
            solver_options={**options, **reserve}, progress=request.progress,
        )
    # Robots that share a map: the solver and its options choose the mode's candidate routes
    # (bodies ignored there); the shared-map planner times every candidate.
    routing: dict[str, Any] = {"solver": request.solver, **samples}
    if options and mode != "none":
        routing["solver_options"] = options
    return replan_with_bodies(
        problem, mode, radius=problem.robot_radius, time_limit=request.time_limit, seed=request.seed, margin=margin,
        robust=request.robust, **routing,
    )
