"""Coordination-space views: 2-D (the paper's Figure 2), 3-D (Figure 5), pairwise
projections for more robots, and the Attention RRT* tree (Figure 1)."""

from __future__ import annotations

import itertools

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.patches import Patch, Rectangle
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

from ..coordination import attention_obstacles, coordination_space, policies_to_path
from ..model import Plan, Problem, SavedTree
from .style import DANGER_COLOR, OBSTACLE_COLOR

PATH_COLOR = "#1f3a93"
TREE_COLOR = "#7f7f7f"
MAX_PAIRWISE_ROBOTS = 6


def plan_space(plan: Plan):
    """The coordination space of the plan's own robots."""
    return coordination_space(Problem(plan.operators, plan.robots, plan.switch_time))


def pairwise_robots(plan: Plan) -> list[int]:
    """Robots shown in the pairwise projections: critical robots first, at most six."""
    critical = [i for i, r in enumerate(plan.robots) if r.critical]
    others = [i for i, r in enumerate(plan.robots) if not r.critical]
    return sorted((critical + others)[:MAX_PAIRWISE_ROBOTS])


def _tree_axes(plan: Plan, tree: SavedTree, axes: tuple[int, ...]) -> tuple[int, ...]:
    names = [plan.robots[a].name for a in axes]
    missing = [n for n in names if n not in tree.robots]
    if missing:
        raise ValueError(f"the tree has no robot {missing[0]!r}; it was saved for {', '.join(tree.robots)}")
    return tuple(tree.robots.index(n) for n in names)


def draw_space_2d(ax: Axes, plan: Plan, axes: tuple[int, int] = (0, 1), *, tree: SavedTree | None = None,
                  path: np.ndarray | None = None, title: str | None = None, legend: bool = True) -> None:
    """The plane of robots ``axes``: critical segments crossing (light), attention obstacles
    (dark: both robots supervised needs more than p operators), the plan's path, and the tree."""
    space = plan_space(plan)
    i, j = axes
    for s_i, f_i in plan.robots[i].critical:
        for s_j, f_j in plan.robots[j].critical:
            ax.add_patch(Rectangle((s_i, s_j), f_i - s_i, f_j - s_j, facecolor=DANGER_COLOR, edgecolor="none", alpha=0.6))
    for s_i, f_i in plan.robots[i].critical:
        ax.axvspan(s_i, f_i, color=DANGER_COLOR, alpha=0.15, linewidth=0)
    for s_j, f_j in plan.robots[j].critical:
        ax.axhspan(s_j, f_j, color=DANGER_COLOR, alpha=0.15, linewidth=0)
    if plan.operators < 2:
        for box in attention_obstacles(space, (i, j)):
            (x0, x1), (y0, y1) = box
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor=OBSTACLE_COLOR, edgecolor="black", alpha=0.85))
    if tree is not None:
        a, b = _tree_axes(plan, tree, axes)
        child = np.flatnonzero(tree.parents >= 0)
        segments = np.stack([tree.nodes[tree.parents[child]][:, [a, b]], tree.nodes[child][:, [a, b]]], axis=1)
        ax.add_collection(LineCollection(segments, colors=TREE_COLOR, linewidths=0.4, alpha=0.6))
    trace = policies_to_path(plan.policies) if path is None else path
    ax.plot(trace[:, i], trace[:, j], "-", color=PATH_COLOR, linewidth=2, zorder=5)
    ax.plot(0, 0, "o", color="black", zorder=6)
    ax.plot(space.lengths[i], space.lengths[j], "*", color="black", markersize=12, zorder=6)
    # A robot of length 0 (at its goal from the start) still gets a visible axis.
    ax.set_xlim(0, space.lengths[i] or 1.0)
    ax.set_ylim(0, space.lengths[j] or 1.0)
    ax.set_xlabel(f"{plan.robots[i].name}: arc length")
    ax.set_ylabel(f"{plan.robots[j].name}: arc length")
    ax.set_title(f"coordination space {plan.robots[i].name} x {plan.robots[j].name}" if title is None else title)
    if legend:
        handles = [Patch(color=DANGER_COLOR, alpha=0.6, label="both critical"), Patch(color=PATH_COLOR, label="plan")]
        if plan.operators < 2:
            handles.insert(1, Patch(color=OBSTACLE_COLOR, label="attention obstacle"))
        if tree is not None:
            handles.append(Patch(color=TREE_COLOR, label=f"RRT* tree ({len(tree.nodes)} nodes)"))
        ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.8)


def _cuboid_faces(box: np.ndarray) -> list[list[tuple[float, float, float]]]:
    (x0, x1), (y0, y1), (z0, z1) = box
    corners = np.array(list(itertools.product((x0, x1), (y0, y1), (z0, z1))))
    faces = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
    return [[tuple(corners[k]) for k in face] for face in faces]


def draw_space_3d(ax, plan: Plan, axes: tuple[int, int, int] = (0, 1, 2), *, tree: SavedTree | None = None,
                  title: str | None = None) -> None:
    """Three robots' coordination space in 3-D: obstacle cuboids (where more than p of the
    three are supervised), the plan's path and the tree."""
    space = plan_space(plan)
    boxes = attention_obstacles(space, axes) if plan.operators < 3 else []
    faces = [face for box in boxes for face in _cuboid_faces(box)]
    if faces:
        ax.add_collection3d(Poly3DCollection(faces, facecolors=OBSTACLE_COLOR, edgecolors="black", linewidths=0.2, alpha=0.25))
    if tree is not None:
        cols = _tree_axes(plan, tree, axes)
        child = np.flatnonzero(tree.parents >= 0)
        segments = np.stack([tree.nodes[tree.parents[child]][:, cols], tree.nodes[child][:, cols]], axis=1)
        ax.add_collection3d(Line3DCollection(segments, colors=TREE_COLOR, linewidths=0.3, alpha=0.5))
    trace = policies_to_path(plan.policies)[:, list(axes)]
    ax.plot(trace[:, 0], trace[:, 1], trace[:, 2], "-", color=PATH_COLOR, linewidth=2)
    ax.scatter([0], [0], [0], color="black")
    ax.scatter(*space.lengths[list(axes)], color="black", marker="*", s=80)
    limits = space.lengths[list(axes)]
    ax.set_xlim(0, limits[0] or 1.0)
    ax.set_ylim(0, limits[1] or 1.0)
    ax.set_zlim(0, limits[2] or 1.0)
    ax.set_xlabel(f"{plan.robots[axes[0]].name}: arc length")
    ax.set_ylabel(f"{plan.robots[axes[1]].name}: arc length")
    ax.set_zlabel(f"{plan.robots[axes[2]].name}: arc length")
    ax.set_title(title or f"coordination space of {', '.join(plan.robots[a].name for a in axes)} "
                 f"({len(boxes)} obstacle boxes, p = {plan.operators})")


def space_pairs(plan: Plan) -> list[tuple[int, int]]:
    """Robot pairs for the pairwise projections."""
    return list(itertools.combinations(pairwise_robots(plan), 2))
