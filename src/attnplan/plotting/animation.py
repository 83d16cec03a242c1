"""The animation: a GIF of the robots moving over the map (or their lanes), with the
operator assignment shown and a timeline cursor."""

from __future__ import annotations

import os

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection
from matplotlib.figure import Figure
from PIL import Image

from ..io import write_atomic
from .figures import DPI, Scene, plain_text
from .lanes import draw_lanes
from .motion import has_paths, positions
from .style import STATE_COLORS, robot_color
from .timeline import draw_timeline
from .workspace import draw_workspace

FRAMES = 60
FPS = 8
SIZE = (11.0, 5.5)


def frame_times(plan, frames: int = FRAMES) -> np.ndarray:
    """Evenly spaced times from 0 to the makespan (the last frame shows the end)."""
    return np.linspace(0.0, max(plan.makespan, 0.0), frames)


@plain_text
def save_animation(scene: Scene, path: str | os.PathLike[str], *, frames: int = FRAMES) -> None:
    """Write a GIF of the plan: robots as dots (discs of their size when they share a map),
    a ring and the operator's number on the robots being supervised, a timeline cursor."""
    plan = scene.plan
    fig = Figure(figsize=SIZE, dpi=DPI * 0.8, layout="constrained")
    FigureCanvasAgg(fig)  # frames are read from its pixel buffer
    left, right = fig.subplots(1, 2, width_ratios=(1.1, 1.0))
    if has_paths(plan):
        draw_workspace(left, plan, scene.grid, legend=False, title=f"{len(plan.robots)} robots, {plan.operators} operator(s)")
    else:
        draw_lanes(left, plan)
    draw_timeline(right, plan, legend=False, title=f"operators and robots over time (makespan {plan.makespan:.2f} s)")
    times = frame_times(plan, frames)
    where = positions(plan, times)
    colours = [robot_color(i) for i in range(len(plan.robots))]
    if plan.robot_radius is not None and has_paths(plan):
        # Robots that share a map are drawn as the discs the checker keeps apart.
        size = 2 * plan.robot_radius
        dots = EllipseCollection(np.full(len(colours), size), np.full(len(colours), size), np.zeros(len(colours)), units="xy",
                                 offsets=where[:, 0, :], offset_transform=left.transData, facecolors=colours,
                                 edgecolors="black", linewidths=1.0, zorder=10)
        left.add_collection(dots)
    else:
        dots = left.scatter(where[:, 0, 0], where[:, 0, 1], s=90, c=colours, edgecolors="black", linewidths=1.0, zorder=10)
    labels = [left.annotate("", (0, 0), xytext=(7, 7), textcoords="offset points", fontsize=8, fontweight="bold",
                            color=STATE_COLORS["supervised"], zorder=11,
                            bbox={"facecolor": "white", "alpha": 0.75, "edgecolor": "none", "pad": 1}) for _ in plan.robots]
    cursor = right.axvline(0.0, color="black", linewidth=1.5)
    clock = left.text(0.01, 0.99, "", transform=left.transAxes, va="top", fontsize=9,
                      bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"}, zorder=12)
    index = {r.name: i for i, r in enumerate(plan.robots)}

    def update(k: int):
        t = times[k]
        dots.set_offsets(where[:, k, :])
        watching = {index[a.robot]: a.operator for a in plan.attention if a.start <= t < a.end}
        dots.set_linewidths([3.0 if i in watching else 1.0 for i in range(len(plan.robots))])
        dots.set_edgecolors([STATE_COLORS["supervised"] if i in watching else "black" for i in range(len(plan.robots))])
        for i, label in enumerate(labels):
            label.xy = tuple(where[i, k, :])
            label.set_text(f"op {watching[i] + 1}" if i in watching else "")
        cursor.set_xdata([t, t])
        clock.set_text(f"t = {t:6.2f} s   supervised: {len(watching)}/{plan.operators}")
        return [dots, cursor, clock, *labels]

    images = []
    moving = [dots, cursor, clock, *labels]
    # Blitting: draw the map and the chart once, then only the artists that move.
    for artist in moving:
        artist.set_animated(True)
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    for k in range(len(times)):
        fig.canvas.restore_region(background)
        for artist in update(k):
            artist.axes.draw_artist(artist)
        frame = Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[:, :, :3])
        images.append(frame.convert("P", palette=Image.Palette.ADAPTIVE, colors=128))

    def write(handle):
        images[0].save(handle, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / FPS), loop=0)

    write_atomic(path, write, binary=True)
