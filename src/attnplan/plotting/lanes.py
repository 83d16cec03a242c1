"""The lane view for plans without a map: each robot's trajectory as a straight lane."""

from __future__ import annotations

from matplotlib.axes import Axes

from ..model import Plan
from .style import DANGER_COLOR, robot_color


def draw_lanes(ax: Axes, plan: Plan, *, title: str | None = None) -> None:
    """One horizontal lane per robot from 0 to its length, critical segments shaded."""
    for i, robot in enumerate(plan.robots):
        ax.plot([0, robot.length], [i, i], "-", color=robot_color(i), linewidth=2, alpha=0.5)
        for s, f in robot.critical:
            ax.plot([s, f], [i, i], "-", color=DANGER_COLOR, linewidth=9, solid_capstyle="butt", zorder=1)
        ax.plot(robot.length, i, "*", color=robot_color(i), markersize=10, markeredgecolor="black")
    longest = max((r.length for r in plan.robots), default=1.0) or 1.0  # robots of length 0 only
    ax.set_xlim(-0.02 * longest, longest * 1.04)
    ax.set_ylim(len(plan.robots) - 0.5, -0.5)
    ax.set_yticks(range(len(plan.robots)), [r.name for r in plan.robots], fontsize=8)
    ax.set_xlabel("arc length along the trajectory")
    ax.set_title(title or "trajectories (shaded: critical segments)")
