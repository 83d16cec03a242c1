"""The workspace view (the paper's Figures 4 and 6): map, dangerous cells, paths, waits."""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import to_rgb
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from ..model import Plan
from .motion import arcs_to_xy, waits
from .style import DANGER_COLOR, FREE_COLOR, OBSTACLE_COLOR, robot_color


def grid_image(grid) -> np.ndarray:
    """RGB image (height, width, 3) of a grid: free white, dangerous pink, blocked dark."""
    image = np.empty((grid.height, grid.width, 3))
    image[:] = to_rgb(FREE_COLOR)
    image[grid.dangerous] = to_rgb(DANGER_COLOR)
    image[grid.blocked] = to_rgb(OBSTACLE_COLOR)
    return image


def plan_extent(plan: Plan, grid=None) -> tuple[int, int]:
    """(width, height) to draw: the grid's, or the smallest box around every path."""
    if grid is not None:
        return grid.width, grid.height
    cells = np.array([c for r in plan.robots for c in (r.path or ())] or [(0, 0)])
    return int(cells[:, 0].max()) + 2, int(cells[:, 1].max()) + 2


def draw_workspace(ax: Axes, plan: Plan, grid=None, *, title: str | None = None, legend: bool = True) -> None:
    """Draw every robot's path with its start (circle), goal (star) and waits (squares).

    Without ``grid`` only the paths are drawn. The wait squares grow with the waiting time
    and carry it in seconds.
    """
    width, height = plan_extent(plan, grid)
    if grid is not None:
        ax.imshow(grid_image(grid), origin="upper", extent=(-0.5, width - 0.5, height - 0.5, -0.5), interpolation="nearest")
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)
    ax.set_aspect("equal")
    handles = []
    for i, robot in enumerate(plan.robots):
        if robot.path is None:
            continue
        color = robot_color(i)
        cells = np.asarray(robot.path, dtype=float)
        ax.plot(cells[:, 0], cells[:, 1], "-", color=color, linewidth=2, alpha=0.9, zorder=3)
        ax.plot(*cells[0], "o", color=color, markersize=7, markeredgecolor="black", zorder=4)
        ax.plot(*cells[-1], "*", color=color, markersize=12, markeredgecolor="black", zorder=4)
        handles.append(Line2D([], [], color=color, linewidth=2, label=robot.name))
    stops = waits(plan)
    longest = max((w.duration for w in stops), default=1.0)
    for wait in stops:
        robot = plan.robots[wait.robot]
        if robot.path is None:
            continue
        x, y = arcs_to_xy(robot, wait.robot, np.array([wait.arc]))[0]
        size = 6 + 10 * wait.duration / longest
        ax.plot(x, y, "s", color=robot_color(wait.robot), markersize=size, markeredgecolor="black", alpha=0.85, zorder=5)
        ax.annotate(f"{wait.duration:.1f}s" if wait.duration >= 0.1 else f"{wait.duration:.2f}s", (x, y), xytext=(5, 5), textcoords="offset points", fontsize=7, zorder=6)
    ax.set_xlabel("x (cells)")
    ax.set_ylabel("y (cells)")
    ax.set_title(title if title is not None else f"workspace: {len(plan.robots)} robots, makespan {plan.makespan:.2f} s")
    if legend:
        marks = [
            Line2D([], [], marker="o", linestyle="", color="grey", markeredgecolor="black", label="start"),
            Line2D([], [], marker="*", linestyle="", color="grey", markeredgecolor="black", markersize=10, label="goal"),
            Line2D([], [], marker="s", linestyle="", color="grey", markeredgecolor="black", label="wait"),
        ]
        if grid is not None:
            marks += [Patch(color=DANGER_COLOR, label="dangerous"), Patch(color=OBSTACLE_COLOR, label="obstacle")]
        ax.legend(handles=handles + marks, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
