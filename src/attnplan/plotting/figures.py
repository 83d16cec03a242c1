"""Static figures of a plan: the views, which of them apply, and PNG/SVG/PDF output."""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cached_property

# Figures are built as matplotlib.figure.Figure, never through pyplot: no window, no display
# needed, and the backend of a user's own session (a notebook, say) is left alone.
import matplotlib
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure

from ..io import write_atomic
from ..model import Plan, SavedTree
from . import VIEWS  # noqa: F401 - re-exported
from .motion import has_paths
from .space import draw_space_2d, draw_space_3d, pairwise_robots, space_pairs
from .timeline import draw_speeds, draw_timeline
from .workspace import draw_workspace

WIDTH = 11.0  # inches; every view is this wide so that stacked views line up
DPI = 100
MAX_ROBOTS = 60  # views draw at most this many robots (rows, lanes, markers stay readable)


def limit_robots(plan: Plan, limit: int = MAX_ROBOTS) -> Plan:
    """The plan restricted to its first ``limit`` robots (and their attention), for drawing."""
    if len(plan.robots) <= limit:
        return plan
    keep = {r.name for r in plan.robots[:limit]}
    return replace(plan, robots=plan.robots[:limit], policies=plan.policies[:limit],
                   attention=tuple(a for a in plan.attention if a.robot in keep))


@dataclass(frozen=True)
class Scene:
    """What a figure draws: the plan, and optionally the map, a saved tree, the plan before re-planning."""

    plan: Plan
    grid: object = None
    tree: SavedTree | None = None
    other: Plan | None = None  # a second plan of the same robots, for the compare view

    @cached_property
    def before(self) -> Plan | None:
        """The plan without re-planning that a re-planned plan carries (as many robots as drawn)."""
        return limit_robots(self.plan.before) if self.plan.before is not None else None


def applicable_views(scene: Scene) -> list[str]:
    """The views that make sense for this scene, in drawing order."""
    views = []
    if has_paths(scene.plan):
        views.append("workspace")
    if len(scene.plan.robots) >= 2:
        views.append("space")
    if scene.tree is not None:
        views.append("tree")
    if scene.before is not None:
        views.append("replan")
    views.append("timeline")
    if any(p.velocities is not None for p in scene.plan.policies):
        views.append("speed")
    if scene.other is not None:
        views.append("compare")
    return views


def why_not(scene: Scene, view: str) -> str:
    """Why ``view`` does not apply to ``scene`` (for the error message)."""
    return {
        "workspace": "the plan has no robot paths (it is not a workspace plan)",
        "space": "a coordination space needs at least 2 robots",
        "tree": "no tree was given (save one with `solve --solver rrt --save-tree FILE`, then pass --tree FILE)",
        "replan": "the plan carries no plan from before re-planning (solve a workspace problem with --replan and at least one re-routed robot)",
        "compare": "no second plan was given (--compare PLAN)",
        "speed": "the plan has no speed profiles (robots with acceleration limits give plans of format 2)",
    }.get(view, "")


def view_height(scene: Scene, view: str) -> float:
    """Height in inches of one view's panel."""
    plan = scene.plan
    if view == "workspace":
        return 7.0
    if view == "space":
        m = len(plan.robots)
        if m == 2:
            return 6.0
        if m == 3:
            return 7.0
        return 2.6 * (len(pairwise_robots(plan)) - 1) + 0.6
    if view == "tree":
        return 6.5
    if view == "replan":
        return 10.5
    if view == "compare":
        return 2 * (1.2 + 0.32 * (plan.operators + len(plan.robots))) + 0.4
    if view == "speed":
        return 3.5
    return 1.2 + 0.32 * (plan.operators + len(plan.robots))


def _draw_space(fig, scene: Scene, *, tree: SavedTree | None = None) -> None:
    plan = scene.plan
    m = len(plan.robots)
    if m == 2 or (tree is not None and m != 3):
        ax = fig.add_subplot(1, 1, 1)
        axes = (0, 1) if m == 2 else tuple(pairwise_robots(plan)[:2])
        suffix = "" if m == 2 else f" (projection; {m} robots)"
        draw_space_2d(ax, plan, axes, tree=tree, title=(
            f"Attention RRT* tree{suffix}" if tree is not None else None))
        ax.set_aspect("equal", adjustable="box")
    elif m == 3:
        ax = fig.add_subplot(1, 1, 1, projection="3d")
        draw_space_3d(ax, plan, tree=tree, title="Attention RRT* tree in 3-D" if tree is not None else None)
    else:
        shown = pairwise_robots(plan)
        k = len(shown) - 1
        grid = fig.subplots(k, k, squeeze=False)
        for ax in grid.flat:
            ax.set_visible(False)
        for a, b in space_pairs(plan):
            ax = grid[shown.index(b) - 1][shown.index(a)]
            ax.set_visible(True)
            draw_space_2d(ax, plan, (a, b), title="", legend=False)
            ax.tick_params(labelsize=6)
            ax.xaxis.label.set_size(7)
            ax.yaxis.label.set_size(7)
        note = "" if len(shown) == m else f" (robots {', '.join(plan.robots[i].name for i in shown)} of {m})"
        fig.suptitle(f"coordination space, pairwise projections{note}: dark = attention obstacle when p = 1", fontsize=9)


def _replan_axes(plan: Plan) -> tuple[int, ...]:
    """Robots of the before/after coordination spaces: all of 2 or 3, else a re-routed pair."""
    m = len(plan.robots)
    if m <= 3:
        return tuple(range(m))
    moved = [i for i, r in enumerate(plan.robots) if plan.stats.get("robots", {}).get(r.name, {}).get("replanned")]
    shown = (moved + [i for i in pairwise_robots(plan) if i not in moved])[:2]
    return tuple(sorted(shown))


def _draw_replan(fig, scene: Scene) -> None:
    before, after = scene.before, scene.plan
    top, bottom = fig.subfigures(2, 1, height_ratios=(5.5, 5.0))
    left, right = top.subplots(1, 2)
    if has_paths(after):
        draw_workspace(left, before, scene.grid, title=f"without re-planning: {before.makespan:.2f} s", legend=False)
        draw_workspace(right, after, scene.grid, title=f"re-planned ({after.stats.get('replan', '')}): {after.makespan:.2f} s")
    else:
        draw_timeline(left, before, title=f"without re-planning: {before.makespan:.2f} s", legend=False)
        draw_timeline(right, after, title=f"re-planned: {after.makespan:.2f} s")
    # The paper's Figure 5: the coordination space without and with re-planning.
    axes = _replan_axes(after)
    for k, (plan, name) in enumerate(((before, "without re-planning"), (after, "re-planned"))):
        if len(axes) == 3:
            ax = bottom.add_subplot(1, 2, k + 1, projection="3d")
            draw_space_3d(ax, plan, axes, title=f"coordination space {name}")
        elif len(axes) == 2:
            ax = bottom.add_subplot(1, 2, k + 1)
            label = "" if len(plan.robots) == 2 else f" (projection on {plan.robots[axes[0]].name}, {plan.robots[axes[1]].name})"
            draw_space_2d(ax, plan, axes, title=f"coordination space {name}{label}", legend=k == 1)


def _label(plan: Plan) -> str:
    return "realised" if plan.solver == "realised" else f"planned ({plan.solver})"


def _draw_compare(fig, scene: Scene) -> None:
    """Two timelines on one time axis: e.g. the plan and a realised run (``simulate --trace``)."""
    top, bottom = fig.subplots(2, 1, sharex=True)
    first, second = scene.other, scene.plan
    if first.solver == "realised" and second.solver != "realised":
        first, second = second, first
    draw_timeline(top, first, title=f"{_label(first)}: makespan {first.makespan:.2f} s")
    draw_timeline(bottom, second, title=f"{_label(second)}: makespan {second.makespan:.2f} s", legend=False)
    end = max(first.makespan, second.makespan, 1e-9) * 1.02
    top.set_xlim(0, end)
    top.set_xlabel("")


def draw_view(fig, scene: Scene, view: str) -> None:
    """Draw ``view`` of ``scene`` into a (sub)figure."""
    if view == "workspace":
        draw_workspace(fig.add_subplot(1, 1, 1), scene.plan, scene.grid)
    elif view == "space":
        _draw_space(fig, scene)
    elif view == "tree":
        _draw_space(fig, scene, tree=scene.tree)
    elif view == "replan":
        _draw_replan(fig, scene)
    elif view == "timeline":
        draw_timeline(fig.add_subplot(1, 1, 1), scene.plan)
    elif view == "speed":
        draw_speeds(fig.add_subplot(1, 1, 1), scene.plan)
    elif view == "compare":
        _draw_compare(fig, scene)
    else:  # pragma: no cover - the CLI validates view names
        raise ValueError(f"unknown view {view!r}")


def plain_text(function):
    """Run ``function`` with text drawn as written: a robot named ``$\\frac$`` is a name, not
    mathtext (which would fail to parse it); tick labels are made while saving, so saving
    functions need this too, not only the drawing."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with matplotlib.rc_context({"text.parse_math": False, "text.usetex": False}):
            return function(*args, **kwargs)

    return wrapper


@plain_text
def render_figure(scene: Scene, views: Sequence[str]):
    """One matplotlib Figure with the views stacked top to bottom."""
    heights = [view_height(scene, v) for v in views]
    fig = Figure(figsize=(WIDTH, sum(heights)), dpi=DPI, layout="constrained")
    panels = fig.subfigures(len(views), 1, height_ratios=heights, squeeze=False)[:, 0] if len(views) > 1 else [fig]
    for panel, view in zip(panels, views, strict=True):
        draw_view(panel, scene, view)
    return fig


@plain_text
def save_figure(scene: Scene, views: Sequence[str], path: str | os.PathLike[str]) -> None:
    """Write the views to ``path``: PNG or SVG (one image) or PDF (a page per view), atomically."""
    kind = os.fspath(path).rsplit(".", 1)[-1].lower()
    if kind == "pdf":
        def write(handle):
            with PdfPages(handle) as pages:
                for view in views:
                    pages.savefig(render_figure(scene, [view]))
    else:
        def write(handle):
            render_figure(scene, views).savefig(handle, format=kind, dpi=DPI)
    write_atomic(path, write, binary=True)
