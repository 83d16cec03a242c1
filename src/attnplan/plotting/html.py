"""The interactive viewer: one self-contained HTML page (plotly.js inlined, no network at
view time) with the map or lanes, paths, a time slider that moves the robots, the Gantt
chart linked to the slider both ways, and the plan's numbers.

Plotly draws, zooms and hovers; the slider is a plain range input whose handler moves one
marker trace and the Gantt cursor, so the page stays smooth for long missions. Positions
come from :mod:`motion`, the same code the static figures and the GIF use.
"""

from __future__ import annotations

import html
import json
import os

import numpy as np
import plotly.graph_objects as go
from plotly.offline import get_plotlyjs
from plotly.subplots import make_subplots

from ..check import min_separation
from ..io import write_atomic
from ..model import Plan
from .figures import Scene
from .motion import has_paths, positions, state_intervals
from .style import DANGER_COLOR, FREE_COLOR, OBSTACLE_COLOR, STATE_COLORS, robot_color
from .workspace import plan_extent

STEPS = 400  # slider positions from 0 to the makespan


def _map_traces(fig, scene: Scene) -> None:
    plan = scene.plan
    if scene.grid is not None:
        grid = scene.grid
        code = np.where(grid.blocked, 2, np.where(grid.dangerous, 1, 0))
        fig.add_trace(go.Heatmap(
            z=code, zmin=0, zmax=2, showscale=False, hoverinfo="skip", name="map",
            colorscale=[[0, FREE_COLOR], [0.33, FREE_COLOR], [0.34, DANGER_COLOR], [0.66, DANGER_COLOR], [0.67, OBSTACLE_COLOR], [1, OBSTACLE_COLOR]],
        ), row=1, col=1)
    for i, robot in enumerate(plan.robots):
        if robot.path is not None:
            cells = np.asarray(robot.path, dtype=float)
            xs, ys = cells[:, 0], cells[:, 1]
        else:
            xs, ys = np.array([0.0, robot.length]), np.array([i, i], dtype=float)
            for s, f in robot.critical:
                fig.add_trace(go.Scatter(x=[s, f], y=[i, i], mode="lines", line={"color": DANGER_COLOR, "width": 12},
                                         hoverinfo="skip", showlegend=False), row=1, col=1)
        fig.add_trace(go.Scatter(x=xs, y=ys, mode="lines", name=robot.name, legendgroup=robot.name,
                                 line={"color": robot_color(i), "width": 3}, hovertemplate=f"{robot.name}<extra></extra>"), row=1, col=1)
        fig.add_trace(go.Scatter(x=[xs[0]], y=[ys[0]], mode="markers", legendgroup=robot.name, showlegend=False,
                                 marker={"symbol": "circle-open", "size": 11, "color": robot_color(i), "line": {"width": 2}},
                                 hovertemplate=f"{robot.name} start<extra></extra>"), row=1, col=1)
        fig.add_trace(go.Scatter(x=[xs[-1]], y=[ys[-1]], mode="markers", legendgroup=robot.name, showlegend=False,
                                 marker={"symbol": "star", "size": 13, "color": robot_color(i), "line": {"width": 1, "color": "black"}},
                                 hovertemplate=f"{robot.name} goal<extra></extra>"), row=1, col=1)


def _gantt_traces(fig, plan: Plan) -> list[str]:
    index = {r.name: i for i, r in enumerate(plan.robots)}
    rows = [f"operator {k + 1}" for k in range(plan.operators)] + [r.name for r in plan.robots]
    for a in plan.attention:
        i = index[a.robot]
        fig.add_trace(go.Bar(
            base=[a.start], x=[a.end - a.start], y=[rows[a.operator]], orientation="h", showlegend=False,
            marker={"color": robot_color(i), "line": {"color": "black", "width": 0.5}}, text=[a.robot], textposition="inside",
            hovertemplate=f"operator {a.operator + 1} supervises {a.robot}<br>{a.start:.2f} - {a.end:.2f} s<extra></extra>",
        ), row=2, col=1)
    seen = set()
    for robot, timeline in zip(plan.robots, state_intervals(plan), strict=True):
        for piece in timeline:
            fig.add_trace(go.Bar(
                base=[piece.start], x=[piece.end - piece.start], y=[robot.name], orientation="h",
                name=piece.state, legendgroup=piece.state, showlegend=piece.state not in seen,
                marker={"color": STATE_COLORS[piece.state]},
                hovertemplate=f"{robot.name} {piece.state}<br>{piece.start:.2f} - {piece.end:.2f} s<extra></extra>",
            ), row=2, col=1)
            seen.add(piece.state)
    return rows


def build_figure(scene: Scene) -> tuple[go.Figure, int]:
    """The plotly figure, and the index of the trace holding the robots' current positions."""
    plan = scene.plan
    fig = make_subplots(rows=2, cols=1, row_heights=(0.62, 0.38), vertical_spacing=0.08,
                        subplot_titles=("workspace" if has_paths(plan) else "trajectories (red: critical segments)", "operator timeline"))
    _map_traces(fig, scene)
    start = positions(plan, np.array([0.0]))[:, 0, :]
    fig.add_trace(go.Scatter(
        x=start[:, 0], y=start[:, 1], mode="markers+text", name="robots", showlegend=False,
        text=[r.name for r in plan.robots], textposition="top center",
        marker={"size": 14, "color": [robot_color(i) for i in range(len(plan.robots))], "line": {"color": "black", "width": 1}},
        hovertemplate="%{text}<extra></extra>",
    ), row=1, col=1)
    robots_trace = len(fig.data) - 1
    rows = _gantt_traces(fig, plan)
    shapes = [{"type": "line", "xref": "x2", "yref": "paper", "x0": 0, "x1": 0, "y0": 0, "y1": 0.34,
               "line": {"color": "black", "width": 2}}]
    if _bodies(plan):
        # Robots that share a map are discs of their true size (shapes[1 + i], moved by the slider).
        r = plan.robot_radius
        shapes += [{"type": "circle", "xref": "x", "yref": "y", "x0": x - r, "x1": x + r, "y0": y - r, "y1": y + r,
                    "fillcolor": robot_color(i), "opacity": 0.45, "line": {"color": "black", "width": 1}}
                   for i, (x, y) in enumerate(start)]
    fig.update_layout(
        barmode="overlay", height=900, margin={"l": 80, "r": 20, "t": 40, "b": 40}, plot_bgcolor="#f2f2f2",
        legend={"orientation": "h", "y": -0.06}, shapes=shapes,
    )
    fig.update_yaxes(autorange="reversed", row=1, col=1, title_text="y (cells)" if has_paths(plan) else "robot")
    fig.update_xaxes(title_text="x (cells)" if has_paths(plan) else "arc length", row=1, col=1)
    if has_paths(plan):
        fig.update_yaxes(scaleanchor="x", scaleratio=1, row=1, col=1)
        width, height = plan_extent(plan, scene.grid)
        fig.update_xaxes(range=[-0.5, width - 0.5], constrain="domain", row=1, col=1)
        fig.update_yaxes(range=[height - 0.5, -0.5], autorange=False, constrain="domain", row=1, col=1)
    else:
        fig.update_yaxes(tickvals=list(range(len(plan.robots))), ticktext=[r.name for r in plan.robots], row=1, col=1)
    fig.update_yaxes(categoryorder="array", categoryarray=rows, autorange="reversed", row=2, col=1)
    fig.update_xaxes(title_text="time (s)", range=[0, max(plan.makespan, 1e-9) * 1.02], row=2, col=1)
    return fig, robots_trace


def _bodies(plan: Plan) -> bool:
    return plan.robot_radius is not None and has_paths(plan)


def closest_approach(plan: Plan) -> dict | None:
    """When and where the two closest robots of a shared map come nearest (None without bodies)."""
    if not _bodies(plan):
        return None
    found = min_separation(list(plan.robots), list(plan.policies), reach=max(1.0, 2 * plan.robot_radius))
    if found is None:
        return None
    distance, time, a, b = found
    return {"distance": round(distance, 6), "time": round(time, 6), "robots": [a, b], "radius": plan.robot_radius}


def viewer_data(scene: Scene, steps: int = STEPS) -> dict:
    """What the page's script needs: times, positions and who supervises whom at each step;
    for robots with bodies, their radius and the closest approach (one of the times)."""
    plan = scene.plan
    times = np.linspace(0.0, max(plan.makespan, 0.0), steps + 1)
    closest = closest_approach(plan)
    if closest is not None and 0 <= closest["time"] <= times[-1]:
        times = np.unique(np.append(times, closest["time"]))  # the slider can stop exactly there
    where = positions(plan, times)
    index = {r.name: i for i, r in enumerate(plan.robots)}
    operator = np.full((len(plan.robots), len(times)), -1, dtype=int)
    for a in plan.attention:
        inside = (times >= a.start) & (times < a.end)
        operator[index[a.robot], inside] = a.operator
    return {
        "times": np.round(times, 4).tolist(),
        "x": np.round(where[:, :, 0], 4).tolist(),
        "y": np.round(where[:, :, 1], 4).tolist(),
        "operator": operator.tolist(),
        "names": [r.name for r in plan.robots],
        "colors": [robot_color(i) for i in range(len(plan.robots))],
        "operators": plan.operators,
        "supervisedColor": STATE_COLORS["supervised"],
        "radius": plan.robot_radius if _bodies(plan) else None,
        "closest": None if closest is None else {**closest, "step": int(np.searchsorted(times, closest["time"]))},
    }


def _numbers(plan: Plan) -> str:
    rows = [
        ("makespan", f"{plan.makespan:.3f} s"), ("lower bound", f"{plan.lower_bound:.3f} s"),
        ("gap", f"{100 * plan.gap:.2f} %"), ("status", plan.status), ("solver", plan.solver),
        ("operators", str(plan.operators)), ("switch time", f"{plan.switch_time:g} s"), ("robots", str(len(plan.robots))),
    ]
    if "makespan_without_replanning" in plan.stats:
        rows.append(("without re-planning", f"{plan.stats['makespan_without_replanning']:.3f} s ({plan.stats.get('replan', '')} saves {plan.stats.get('time_saved', 0):.3f} s)"))
    head = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    robots = "".join(
        f"<tr><td><span class='swatch' style='background:{robot_color(i)}'></span>{html.escape(r.name)}</td>"
        f"<td>{r.length:.2f}</td><td>{r.speed:g}</td><td>{p.finish_time:.2f}</td><td>{plan.waiting_time(i):.2f}</td>"
        f"<td>{sum(a.end - a.start for a in plan.attention if a.robot == r.name):.2f}</td></tr>"
        for i, (r, p) in enumerate(zip(plan.robots, plan.policies, strict=True))
    )
    return (f"<table class='numbers'>{head}</table><table class='robots'><tr><th>robot</th><th>length</th><th>speed</th>"
            f"<th>finish (s)</th><th>waiting (s)</th><th>supervised (s)</th></tr>{robots}</table>")


def _script_json(value) -> str:
    # Inside <script>, "</" would end the element early.
    return json.dumps(value, allow_nan=False).replace("</", "<\\/")


PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 1em 2em; color: #222; }}
#controls {{ display: flex; gap: 1em; align-items: center; margin: 0.5em 0; }}
#time-slider {{ flex: 1; }} #clock {{ font-variant-numeric: tabular-nums; min-width: 22em; }}
table {{ border-collapse: collapse; margin: 0.5em 2em 0.5em 0; display: inline-table; vertical-align: top; font-size: 0.9em; }}
th, td {{ border: 1px solid #ccc; padding: 2px 8px; text-align: left; }}
.swatch {{ display: inline-block; width: 0.9em; height: 0.9em; margin-right: 0.4em; vertical-align: middle; }}
</style>
<script>{plotly}</script>
</head><body>
<h1>{title}</h1>
<div id="controls"><button id="play" type="button">play</button>
<input id="time-slider" type="range" min="0" max="{steps}" value="0" step="1" aria-label="time">
<span id="clock"></span><button id="closest" type="button" hidden>closest approach</button></div>
<div id="plot"></div>
<h2>Numbers</h2>{numbers}
<script type="application/json" id="plan-data">{data}</script>
<script type="application/json" id="figure">{figure}</script>
<script>
(function () {{
  const data = JSON.parse(document.getElementById("plan-data").textContent);
  const figure = JSON.parse(document.getElementById("figure").textContent);
  const robots = {robots_trace};
  const plot = document.getElementById("plot");
  const slider = document.getElementById("time-slider");
  const clock = document.getElementById("clock");
  Plotly.newPlot(plot, figure.data, figure.layout, {{responsive: true, displaylogo: false}});
  function show(k) {{
    const xs = data.x.map(r => r[k]), ys = data.y.map(r => r[k]);
    const ops = data.operator.map(r => r[k]);
    const busy = ops.filter(o => o >= 0).length;
    Plotly.restyle(plot, {{
      x: [xs], y: [ys],
      text: [data.names.map((n, i) => ops[i] >= 0 ? n + " (op " + (ops[i] + 1) + ")" : n)],
      "marker.line.color": [ops.map(o => o >= 0 ? data.supervisedColor : "black")],
      "marker.line.width": [ops.map(o => o >= 0 ? 4 : 1)],
    }}, [robots]);
    const moved = {{"shapes[0].x0": data.times[k], "shapes[0].x1": data.times[k]}};
    if (data.radius !== null) {{
      xs.forEach((x, i) => {{
        moved["shapes[" + (i + 1) + "].x0"] = x - data.radius; moved["shapes[" + (i + 1) + "].x1"] = x + data.radius;
        moved["shapes[" + (i + 1) + "].y0"] = ys[i] - data.radius; moved["shapes[" + (i + 1) + "].y1"] = ys[i] + data.radius;
      }});
    }}
    Plotly.relayout(plot, moved);
    clock.textContent = "t = " + data.times[k].toFixed(2) + " s, supervised " + busy + " of " + data.operators + " operator(s)";
    const c = data.closest;
    if (c && k === c.step) {{
      clock.textContent += "; closest approach: " + c.robots.join(" and ") + " " + c.distance.toFixed(3) + " cells apart";
    }}
  }}
  const closest = document.getElementById("closest");
  if (data.closest) {{
    closest.hidden = false;
    closest.addEventListener("click", () => {{ slider.value = data.closest.step; show(data.closest.step); }});
  }}
  slider.addEventListener("input", () => show(Number(slider.value)));
  plot.on("plotly_click", (event) => {{
    const point = event.points && event.points[0];
    if (!point || point.xaxis._id !== "x2") return;
    const t = Number(point.x), last = data.times[data.times.length - 1] || 1;
    slider.value = Math.round(Math.min(Math.max(t / last, 0), 1) * (data.times.length - 1));
    show(Number(slider.value));
  }});
  let timer = null;
  document.getElementById("play").addEventListener("click", (event) => {{
    if (timer) {{ clearInterval(timer); timer = null; event.target.textContent = "play"; return; }}
    event.target.textContent = "pause";
    timer = setInterval(() => {{
      const next = (Number(slider.value) + 1) % (data.times.length);
      slider.value = next; show(next);
    }}, 40);
  }});
  show(0);
}})();
</script>
</body></html>
"""


def save_html(scene: Scene, path: str | os.PathLike[str], *, title: str | None = None) -> None:
    """Write the self-contained viewer page for ``scene`` (atomically)."""
    plan = scene.plan
    fig, robots_trace = build_figure(scene)
    title = title or f"attnplan: {len(plan.robots)} robots, {plan.operators} operator(s), makespan {plan.makespan:.2f} s"
    data = viewer_data(scene)
    page = PAGE.format(
        title=html.escape(title), plotly=get_plotlyjs(), steps=len(data["times"]) - 1, numbers=_numbers(plan),
        data=_script_json(data), figure=fig.to_json().replace("</", "<\\/"), robots_trace=robots_trace,
    )
    write_atomic(path, lambda handle: handle.write(page))
