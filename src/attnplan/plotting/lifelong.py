"""A lifelong run drawn from its record: the fleet on the map (a GIF), and the throughput over
time beside the operators' timeline (a figure)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from PIL import Image

from ..io import write_atomic
from .figures import DPI, plain_text
from .style import DANGER_COLOR, FREE_COLOR, OBSTACLE_COLOR, STATE_COLORS, robot_color

FRAMES = 80
FPS = 8
MAX_OPERATORS_SHOWN = 40  # rows of the operators' timeline


def cells_over_time(record: dict) -> np.ndarray:
    """(duration + 1, robots, 2): each robot's cell (x, y) at every tick, from its moves."""
    duration = int(record["duration"])
    out = np.empty((duration + 1, len(record["robots"]), 2), np.int32)
    for r, robot in enumerate(record["robots"]):
        moves = robot["moves"]
        for (t, x, y), nxt in zip(moves, moves[1:] + [[duration + 1, 0, 0]]):
            out[t : nxt[0], r] = (x, y)
    return out


def finished_over_time(record: dict) -> np.ndarray:
    """Tasks finished by each tick (cumulative), from the tasks' last errands."""
    ends = [task["done"][-1] for task in record["tasks"] if task["done"] and len(task["done"]) == len(task["errands"])]
    counts = np.bincount(np.asarray(ends, np.int64), minlength=int(record["duration"]) + 1) if ends else np.zeros(int(record["duration"]) + 1, np.int64)
    return np.cumsum(counts[: int(record["duration"]) + 1])


def _draw_map(ax, grid) -> None:
    terrain = np.zeros(grid.blocked.shape, np.int8)
    terrain[grid.dangerous] = 1
    terrain[grid.blocked] = 2
    ax.imshow(terrain, cmap=ListedColormap([FREE_COLOR, DANGER_COLOR, OBSTACLE_COLOR]), vmin=0, vmax=2, origin="upper",
              extent=(-0.5, grid.width - 0.5, grid.height - 0.5, -0.5), interpolation="nearest")
    ax.set_xlim(-0.5, grid.width - 0.5)
    ax.set_ylim(grid.height - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def _draw_throughput(ax, record: dict) -> None:
    finished = finished_over_time(record)
    ticks = np.arange(finished.size)
    ax.plot(ticks, finished, color="#4e79a7", label="tasks finished")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tasks finished")
    window = max(1, min(600, finished.size // 10))
    if finished.size > window:
        rate = (finished[window:] - finished[:-window]) * 3600.0 / window
        twin = ax.twinx()
        twin.plot(ticks[window:], rate, color="#f28e2b", linewidth=1.0, label=f"tasks/h (last {window} s)")
        twin.set_ylabel("tasks per hour")
        twin.set_ylim(bottom=0)
        twin.legend(loc="lower right", fontsize=8)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"throughput: {int(finished[-1]):,} tasks in {finished.size - 1:,} s")


def _draw_operators(ax, record: dict) -> None:
    names = list(dict.fromkeys(a["operator"] for a in record["attention"]))
    shown = names[:MAX_OPERATORS_SHOWN]
    robots = {r["name"]: i for i, r in enumerate(record["robots"])}
    for row, name in enumerate(shown):
        spans = [(a["start"], a["end"] - a["start"], robots.get(a["robot"], 0)) for a in record["attention"] if a["operator"] == name]
        ax.broken_barh([(s, w) for s, w, _ in spans], (row - 0.4, 0.8), facecolors=[robot_color(i) for _, _, i in spans])
    ax.set_yticks(range(len(shown)))
    ax.set_yticklabels(shown, fontsize=7)
    ax.set_ylim(len(shown) - 0.5 if shown else 0.5, -0.5)
    ax.set_xlim(0, int(record["duration"]))
    ax.set_xlabel("time (s)")
    more = f" (first {MAX_OPERATORS_SHOWN} of {len(names)})" if len(names) > len(shown) else ""
    ax.set_title(f"operators' timeline: who watches whom{more}" if names else "operators' timeline: nobody needed watching")


@plain_text
def save_run_figure(problem, record: dict, path: str | os.PathLike[str]) -> None:
    """The map with the robots where the run ended, the throughput over time, and the
    operators' timeline (one bar per stay, in the robot's colour)."""
    fig = Figure(figsize=(13.0, 5.0), dpi=DPI, layout="constrained")
    left, middle, right = fig.subplots(1, 3, width_ratios=(1.0, 1.2, 1.2))
    _draw_map(left, problem.grid)
    cells = cells_over_time(record)
    left.scatter(cells[-1, :, 0], cells[-1, :, 1], s=max(2.0, 600.0 / max(problem.grid.width, problem.grid.height)),
                 c=[robot_color(i) for i in range(cells.shape[1])], edgecolors="black", linewidths=0.3, zorder=5)
    left.set_title(f"{cells.shape[1]} robots at t = {cells.shape[0] - 1:,} s")
    _draw_throughput(middle, record)
    _draw_operators(right, record)
    kind = Path(path).suffix.lower().lstrip(".")
    write_atomic(path, lambda handle: fig.savefig(handle, format=kind, dpi=DPI), binary=True)


@plain_text
def save_run_animation(problem, record: dict, path: str | os.PathLike[str], *, frames: int = FRAMES) -> None:
    """A GIF of the fleet on the map: robots as dots, a ring on the robots being watched,
    and a clock with the tasks finished so far."""
    grid = problem.grid
    cells = cells_over_time(record)
    finished = finished_over_time(record)
    ticks = np.unique(np.linspace(0, cells.shape[0] - 1, frames).round().astype(int))
    fig = Figure(figsize=(7.0, 7.0 * grid.height / grid.width + 0.6), dpi=DPI * 0.8, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    _draw_map(ax, grid)
    size = max(2.0, 900.0 / max(grid.width, grid.height))
    colours = [robot_color(i) for i in range(cells.shape[1])]
    dots = ax.scatter(cells[0, :, 0], cells[0, :, 1], s=size, c=colours, edgecolors="black", linewidths=0.4, zorder=5)
    clock = ax.text(0.01, 0.99, "", transform=ax.transAxes, va="top", fontsize=9,
                    bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"}, zorder=6)
    index = {r["name"]: i for i, r in enumerate(record["robots"])}
    starts = np.asarray([a["start"] for a in record["attention"]] or [0.0])
    ends = np.asarray([a["end"] for a in record["attention"]] or [0.0])
    who = np.asarray([index.get(a["robot"], 0) for a in record["attention"]] or [0])
    for artist in (dots, clock):
        artist.set_animated(True)
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    images = []
    for t in ticks.tolist():
        watched = set(who[(starts <= t) & (t < ends)].tolist()) if record["attention"] else set()
        dots.set_offsets(cells[t])
        dots.set_edgecolors([STATE_COLORS["supervised"] if i in watched else "black" for i in range(cells.shape[1])])
        dots.set_linewidths([2.0 if i in watched else 0.4 for i in range(cells.shape[1])])
        clock.set_text(f"t = {t:,} s   tasks finished {int(finished[t]):,}   watched {len(watched)}")
        fig.canvas.restore_region(background)
        for artist in (dots, clock):
            ax.draw_artist(artist)
        frame = Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[:, :, :3])
        images.append(frame.convert("P", palette=Image.Palette.ADAPTIVE, colors=128))

    def write(handle):
        images[0].save(handle, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / FPS), loop=0)

    write_atomic(path, write, binary=True)
