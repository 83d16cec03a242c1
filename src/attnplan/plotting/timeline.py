"""The operator timeline: a Gantt chart with a row per operator and a row per robot."""

from __future__ import annotations

from matplotlib.axes import Axes
from matplotlib.patches import Patch

from ..model import Plan
import numpy as np

from .motion import speeds_at, state_intervals
from .style import STATE_COLORS, robot_color


def draw_timeline(ax: Axes, plan: Plan, *, title: str | None = None, legend: bool = True) -> None:
    """Operators on top (bars coloured by the robot they supervise), robots below
    (moving, waiting, supervised), and the makespan as a dashed line."""
    index = {r.name: i for i, r in enumerate(plan.robots)}
    if plan.team:  # named operators: their names and skills, their time off hatched
        labels = [f"{o.name} [{', '.join(sorted(o.skills))}]" if o.skills else o.name for o in plan.team]
        horizon = max(plan.makespan, 1e-9) * 1.02
        for row, person in enumerate(plan.team):
            clock = 0.0
            for a, b in (person.available or ((0.0, float("inf")),)) + ((horizon, horizon),):
                if a > clock:
                    ax.broken_barh([(clock, min(a, horizon) - clock)], (row - 0.4, 0.8), facecolors="none", edgecolors="0.6", hatch="///", linewidth=0)
                clock = max(clock, b)
                if clock >= horizon:
                    break
    else:
        labels = [f"operator {k + 1}" for k in range(plan.operators)]
    labels += [r.name for r in plan.robots]
    rows = len(labels)
    for a in plan.attention:
        row = a.operator
        ax.broken_barh([(a.start, a.end - a.start)], (row - 0.4, 0.8), facecolors=robot_color(index[a.robot]), edgecolors="black", linewidth=0.5)
        if a.end - a.start > 0.04 * max(plan.makespan, 1e-9):
            ax.text(0.5 * (a.start + a.end), row, a.robot, ha="center", va="center", fontsize=7)
    for i, timeline in enumerate(state_intervals(plan)):
        row = plan.operators + i
        for piece in timeline:
            ax.broken_barh([(piece.start, piece.end - piece.start)], (row - 0.35, 0.7), facecolors=STATE_COLORS[piece.state], edgecolors="none")
        ax.plot([0, 0], [row - 0.4, row + 0.4], color=robot_color(i), linewidth=6, solid_capstyle="butt")
    if plan.operators:
        ax.axhline(plan.operators - 0.5, color="black", linewidth=0.8)
    ax.axvline(plan.makespan, color="black", linestyle="--", linewidth=1)
    ax.set_yticks(range(rows), labels, fontsize=8)
    ax.set_ylim(rows - 0.5, -0.5)
    ax.set_xlim(0, max(plan.makespan, 1e-9) * 1.02)
    ax.set_xlabel("time (s)")
    ax.set_title(title if title is not None else f"operator timeline: {plan.operators} operator(s), makespan {plan.makespan:.2f} s ({plan.status})")
    if legend:
        handles = [Patch(color=color, label=state) for state, color in STATE_COLORS.items()]
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)


def draw_speeds(ax: Axes, plan: Plan) -> None:
    """Speed over time, a line per robot, with its supervised stretches drawn thick."""
    end = max(plan.makespan, 1e-9)
    times = np.linspace(0.0, end, 1200)
    speeds = speeds_at(plan, times)
    for i, robot in enumerate(plan.robots):
        ax.plot(times, speeds[i], color=robot_color(i), linewidth=1.2, label=robot.name)
        for a in plan.attention:
            if a.robot == robot.name:
                inside = (times >= a.start) & (times <= a.end)
                ax.plot(times[inside], speeds[i][inside], color=robot_color(i), linewidth=3.5, solid_capstyle="butt")
    ax.set_xlim(0, end * 1.02)
    ax.set_ylim(0, max(r.speed for r in plan.robots) * 1.1 if plan.robots else 1)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("speed")
    ax.set_title("speed over time (thick: supervised)")
    if len(plan.robots) <= 16:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
