"""Figures, the GIF and the HTML viewer: files open, have the expected size and contents,
one figure matches a stored reference image, colours agree across views, bad input fails
cleanly, and the viewer works in headless Chromium."""

from __future__ import annotations

import json
import math
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from attnplan.cli import main
from attnplan.io import load_plan, load_problem, load_tree
from attnplan.plotting.figures import Scene, applicable_views, render_figure
from attnplan.plotting.html import save_html, viewer_data
from attnplan.plotting.motion import positions, state_intervals, waits
from attnplan.plotting.style import robot_color

ROOT = Path(__file__).parents[2]
DATA = Path(__file__).parents[1] / "data"
FIGURE4_PLAN = DATA / "figure4.plan.json"
CORRIDOR_PLAN = DATA / "corridor.plan.json"
CORRIDOR = DATA / "corridor.yaml"  # examples/corridor.yaml without bodies: corridor.plan.json's problem

# Written out by hand from the figure code's constants, not computed by it: every view is
# 11 in wide at 100 dpi (1100 px); a timeline is 1.2 + 0.32 in per operator and robot (2.48 in
# for figure4's and corridor's 1 operator and 3 robots); a 3-robot space view 7 in, a 2-robot
# one 6 in, the map 7 in, before/after 10.5 in, the tree 6.5 in, compare two timelines + 0.4 in.
# GIF frames are 11 x 5.5 in at 80 dpi; there are 60 of them.
GIF_SIZE, GIF_FRAMES = (880, 440), 60
# The first colours of the robot palette (Tableau 10) and the supervised colour.
BLUE, ORANGE, RED, TEAL = (0x4E, 0x79, 0xA7), (0xF2, 0x8E, 0x2B), (0xE1, 0x57, 0x59), (0x76, 0xB7, 0xB2)
SUPERVISED, MOVING = (0xD6, 0x27, 0x28), (0x9E, 0xCA, 0xE1)


def pixel_count(image: Image.Image, rgb: tuple[int, int, int]) -> int:
    """How many pixels of the image have exactly this colour."""
    return int((np.asarray(image.convert("RGB")) == rgb).all(axis=-1).sum())


def bar_lengths(image: Image.Image, rgb: tuple[int, int, int]) -> list[int]:
    """Top to bottom, the longest horizontal run of this colour in each band of rows that has
    it: the pixel length of each horizontal bar (a legend patch is a shorter run)."""
    mask = (np.asarray(image.convert("RGB")) == rgb).all(axis=-1)
    bars, current = [], 0
    for row in mask:
        edges = np.flatnonzero(np.diff(np.concatenate(([0], row.astype(np.int8), [0]))))
        longest = int((edges[1::2] - edges[::2]).max()) if len(edges) else 0
        if longest > 1:
            current = max(current, longest)
        elif current:
            bars.append(current)
            current = 0
    return bars + ([current] if current else [])


def expected_position(plan, i: int, t: float) -> tuple[float, float]:
    """Independently of motion.py: the arc length at ``t`` from the policy's pieces, then the
    point that far along the robot's path, walked cell to cell (or along lane i at height i)."""
    points = plan.policies[i].breakpoints
    arc = points[0][1] if t <= points[0][0] else points[-1][1]
    for (t0, x0), (t1, x1) in zip(points, points[1:]):
        if t0 <= t <= t1 and t1 > t0:
            arc = x0 + (x1 - x0) * (t - t0) / (t1 - t0)
            break
    path = plan.robots[i].path
    if path is None:
        return arc, float(i)
    for a, b in zip(path, path[1:]):
        step = math.dist(a, b)
        if arc <= step:
            return a[0] + (b[0] - a[0]) * arc / step, a[1] + (b[1] - a[1]) * arc / step
        arc -= step
    return float(path[-1][0]), float(path[-1][1])


def corridor_scene() -> Scene:
    return Scene(load_plan(CORRIDOR_PLAN), load_problem(CORRIDOR).grid)


# --- motion: the numbers every view draws ---------------------------------------------------

@pytest.mark.parametrize("plan_file", [CORRIDOR_PLAN, FIGURE4_PLAN])
def test_positions_agree_with_an_independent_walk(plan_file):
    plan = load_plan(plan_file)
    times = np.linspace(-1.0, plan.makespan + 1.0, 97)
    at = positions(plan, times)
    for i in range(len(plan.robots)):
        assert at[i].tolist() == [pytest.approx(expected_position(plan, i, t), abs=1e-6) for t in times]


def test_positions_follow_the_policy_along_the_path():
    plan = load_plan(CORRIDOR_PLAN)
    at = positions(plan, np.array([0.0, plan.makespan + 5]))
    for i, robot in enumerate(plan.robots):
        assert tuple(at[i, 0]) == robot.path[0]
        assert tuple(at[i, 1]) == robot.path[-1]
    # Halfway along r1's first straight step the robot sits between the two cells.
    r1 = plan.robots[0]
    t = next(t for t, x in plan.policies[0].breakpoints if x > 0)
    half = plan.policies[0].breakpoints[0][0] + 0.5 * min(t, 1.0) if r1.speed == 1.0 else 0.5
    point = positions(plan, np.array([half]))[0, 0]
    assert np.linalg.norm(point - np.asarray(r1.path[0], float)) == pytest.approx(plan.policies[0].position(half), abs=1e-9)


def test_states_cover_each_robot_until_it_finishes():
    plan = load_plan(FIGURE4_PLAN)
    for robot, policy, timeline in zip(plan.robots, plan.policies, state_intervals(plan), strict=True):
        assert timeline[0].start == 0.0
        assert timeline[-1].end == pytest.approx(policy.finish_time)
        for a, b in zip(timeline, timeline[1:]):
            assert a.end == pytest.approx(b.start)
        supervised = sum(p.end - p.start for p in timeline if p.state == "supervised")
        assert supervised == pytest.approx(sum(a.end - a.start for a in plan.attention if a.robot == robot.name))
        waiting = sum(p.end - p.start for p in timeline if p.state == "waiting")
        # Waiting inside a critical segment shows as supervised, so waiting <= the plan's waiting time.
        assert waiting <= plan.waiting_time(plan.robots.index(robot)) + 1e-9
    assert sum(w.duration for w in waits(plan)) == pytest.approx(sum(plan.waiting_time(i) for i in range(3)))


# --- static figures -------------------------------------------------------------------------

@pytest.mark.parametrize("plan_file, problem, views, size", [
    (FIGURE4_PLAN, None, ["space", "timeline"], (1100, 948)),  # 7 + 2.48 in
    (CORRIDOR_PLAN, CORRIDOR, ["workspace", "space", "replan", "timeline"], (1100, 2698)),  # 7 + 7 + 10.5 + 2.48 in
])
@pytest.mark.slow
def test_show_png_has_every_view_and_the_expected_size(tmp_path, plan_file, problem, views, size):
    out = tmp_path / "plan.png"
    argv = ["show", str(plan_file), "-o", str(out), "-q"] + (["--problem", str(problem)] if problem else [])
    assert main(argv) == 0
    scene = Scene(load_plan(plan_file), load_problem(problem).grid if problem else None)
    assert applicable_views(scene) == views
    with Image.open(out) as image:
        assert image.format == "PNG"
        assert image.size == size
        # Each of the three robots is drawn in its colour (bars, paths), a fourth colour nowhere.
        for colour in (BLUE, ORANGE, RED, SUPERVISED):
            assert pixel_count(image, colour) > 1000, colour
        assert pixel_count(image, TEAL) == 0


def test_show_svg_is_svg_with_labelled_axes(tmp_path):
    out = tmp_path / "plan.svg"
    assert main(["show", str(FIGURE4_PLAN), "-o", str(out), "--what", "timeline", "-q"]) == 0
    root = ET.parse(out).getroot()
    assert root.tag.endswith("svg")
    text = out.read_text()
    for label in ("time (s)", "operator 1", "r1", "r2", "r3", "supervised", "makespan 69.00"):
        assert label in text  # svg.fonttype "path" would drop text; matplotlib keeps ids and titles


def test_show_pdf_has_a_page_per_view(tmp_path):
    out = tmp_path / "plan.pdf"
    assert main(["show", str(CORRIDOR_PLAN), "--problem", str(CORRIDOR), "-o", str(out), "-q"]) == 0
    raw = out.read_bytes()
    assert raw.startswith(b"%PDF")
    assert len(re.findall(rb"/Type\s*/Page[^s]", raw)) == 4


def test_timeline_figure_matches_the_reference_image(tmp_path):
    """A pixel comparison against tests/data/figure4-timeline.png (RMS tolerance 2 of 255)."""
    from matplotlib.testing.compare import compare_images

    out = tmp_path / "timeline.png"
    assert main(["show", str(FIGURE4_PLAN), "-o", str(out), "--what", "timeline", "-q"]) == 0
    reference = DATA / "figure4-timeline.png"
    if os.environ.get("ATTNPLAN_UPDATE_REFERENCES"):
        reference.write_bytes(out.read_bytes())
    assert compare_images(str(reference), str(out), tol=2) is None


def test_figures_draw_what_the_plan_says():
    """Structure: one operator bar per attention interval, in its robot's colour, on its
    operator's row; the workspace draws each path in the same colour."""
    scene = corridor_scene()
    plan = scene.plan
    fig = render_figure(scene, ["workspace", "timeline"])
    workspace_ax, timeline_ax = fig.axes
    lines = {tuple(map(tuple, line.get_xydata())): line.get_color() for line in workspace_ax.get_lines()}
    for i, robot in enumerate(plan.robots):
        assert lines[tuple(map(tuple, np.asarray(robot.path, float)))] == robot_color(i)
    bars = [c for c in timeline_ax.collections if len(c.get_paths()) == 1]
    operator_bars = [b for b in bars if b.get_paths()[0].get_extents().y0 < plan.operators - 0.5]
    assert len(operator_bars) == len(plan.attention)
    for bar, a in zip(operator_bars, plan.attention, strict=True):
        box = bar.get_paths()[0].get_extents()
        assert (box.x0, box.x1) == pytest.approx((a.start, a.end))
        assert round(box.y0 + 0.4) == a.operator
        index = [r.name for r in plan.robots].index(a.robot)
        assert tuple(bar.get_facecolor()[0][:3]) == pytest.approx(tuple(int(robot_color(index)[k:k + 2], 16) / 255 for k in (1, 3, 5)))


def test_pairwise_projections_for_many_robots(tmp_path):
    plan_file = tmp_path / "many.plan.json"
    scenario = tmp_path / "many.yaml"
    assert main(["generate", "--robots", "5", "--operators", "1", "--size", "16x16", "--seed", "3", "-o", str(scenario), "-q"]) == 0
    assert main(["solve", str(scenario), "--solver", "greedy", "--replan", "none", "-o", str(plan_file), "-q"]) == 0
    scene = Scene(load_plan(plan_file))
    fig = render_figure(scene, ["space"])
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == 10  # 5 robots: every pair once
    labels = {(ax.get_xlabel().split(":")[0], ax.get_ylabel().split(":")[0]) for ax in visible}
    assert len(labels) == 10


def test_tree_view_draws_the_saved_tree(tmp_path):
    plan_file, tree_file, out = tmp_path / "rrt.plan.json", tmp_path / "tree.json", tmp_path / "tree.png"
    assert main(["solve", str(ROOT / "examples" / "figure4.yaml"), "--solver", "rrt", "--samples", "1500",
                 "--save-tree", str(tree_file), "-o", str(plan_file), "-q"]) == 0
    assert main(["show", str(plan_file), "--tree", str(tree_file), "--what", "tree", "-o", str(out), "-q"]) == 0
    tree = load_tree(tree_file)
    scene = Scene(load_plan(plan_file), tree=tree)
    fig = render_figure(scene, ["tree"])
    (ax,) = fig.axes
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig).draw()  # 3-D collections hand out their segments once projected
    segments = [c for c in ax.collections if c.__class__.__name__ == "Line3DCollection"]
    assert len(segments) == 1 and len(segments[0].get_segments()) == int((tree.parents >= 0).sum())
    with Image.open(out) as image:
        assert image.size == (1100, 650)  # 6.5 in


# --- animation ------------------------------------------------------------------------------

def test_gif_has_every_frame_at_the_expected_size(tmp_path):
    out = tmp_path / "plan.gif"
    assert main(["show", str(CORRIDOR_PLAN), "--problem", str(CORRIDOR), "-o", str(out), "-q"]) == 0
    with Image.open(out) as image:
        assert image.format == "GIF"
        assert image.size == GIF_SIZE
        assert image.n_frames == GIF_FRAMES
        first = np.asarray(image.convert("RGB")).copy()
        image.seek(GIF_FRAMES // 2)
        middle = np.asarray(image.convert("RGB"))
    assert (first != middle).any()  # the robots moved


# --- errors ---------------------------------------------------------------------------------

@pytest.mark.parametrize("extra, message", [
    (["-o", "{tmp}/plan.txt"], "unknown figure format '.txt'"),
    (["-o", "{tmp}/missing/plan.png"], "does not exist"),
    (["-o", "{tmp}/plan.gif", "--what", "space"], "--what picks the views"),
    (["-o", "{tmp}/plan.png", "--what", "workspace"], "--what workspace: does not apply"),
    (["-o", "{tmp}/plan.png", "--what", "tree"], "--what tree: does not apply"),
    (["-o", "{tmp}/plan.png", "--problem", str(CORRIDOR)], "is not a valid plan for"),
    (["-o", "{tmp}/plan.png", "--tree", str(FIGURE4_PLAN)], "unknown key 'operators'"),
])
def test_bad_show_requests_fail_with_one_line_and_write_nothing(tmp_path, capsys, extra, message):
    argv = ["show", str(FIGURE4_PLAN), *(a.replace("{tmp}", str(tmp_path)) for a in extra)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]


def test_show_refuses_to_overwrite_the_plan(tmp_path, capsys):
    plan = tmp_path / "plan.png"
    plan.write_bytes(FIGURE4_PLAN.read_bytes())
    assert main(["show", str(plan), "-o", str(plan)]) == 2
    assert plan.read_bytes() == FIGURE4_PLAN.read_bytes()


# --- the HTML viewer ------------------------------------------------------------------------

def test_html_page_is_self_contained(tmp_path):
    out = tmp_path / "plan.html"
    save_html(corridor_scene(), out)
    page = out.read_text()
    assert not re.search(r"<script[^>]+src=", page)
    assert not re.search(r"<link[^>]+href=", page)
    assert "Plotly.newPlot" in page and 'id="time-slider"' in page
    data = viewer_data(corridor_scene())
    assert data["colors"] == [robot_color(i) for i in range(3)]
    assert len(data["times"]) == len(data["x"][0]) and data["times"][-1] == pytest.approx(load_plan(CORRIDOR_PLAN).makespan, abs=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("plan_file, problem", [(CORRIDOR_PLAN, CORRIDOR), (FIGURE4_PLAN, None)])
def test_html_viewer_in_headless_chromium(tmp_path, browser, plan_file, problem):
    out = tmp_path / "plan.html"
    assert main(["show", str(plan_file), "-o", str(out), "-q"] + (["--problem", str(problem)] if problem else [])) == 0
    read = "() => { const t = document.getElementById('plot').data.find(d => d.name === 'robots'); return [Array.from(t.x), Array.from(t.y)]; }"
    page = browser.new_page(viewport={"width": 1200, "height": 1100})
    try:
        errors = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(out.as_uri())
        page.wait_for_function("document.getElementById('plot').data !== undefined", timeout=30_000)
        start = page.evaluate(read)
        page.focus("#time-slider")
        for _ in range(15):
            page.keyboard.press("ArrowRight")
        moved = page.evaluate(read)
        clock = page.inner_text("#clock")
        cursor = page.evaluate("() => document.getElementById('plot').layout.shapes[0].x0")
        shot = tmp_path / "viewer.png"
        page.screenshot(path=str(shot), full_page=True)
    finally:
        page.close()
    assert errors == []
    plan = load_plan(plan_file)
    t = plan.makespan * 15 / 400  # 15 steps of the slider's 400
    assert float(re.search(r"t = ([0-9.]+) s", clock).group(1)) == pytest.approx(t, abs=0.006)
    at_start = [expected_position(plan, i, 0.0) for i in range(len(plan.robots))]
    at_t = [expected_position(plan, i, t) for i in range(len(plan.robots))]
    assert start[0] == pytest.approx([x for x, _ in at_start], abs=1e-3)
    assert start[1] == pytest.approx([y for _, y in at_start], abs=1e-3)
    assert moved[0] == pytest.approx([x for x, _ in at_t], abs=1e-3)
    assert moved[1] == pytest.approx([y for _, y in at_t], abs=1e-3)
    assert moved != start
    assert cursor == pytest.approx(t, abs=1e-3)
    with Image.open(shot) as image:
        assert image.size[0] == 1200 and image.size[1] >= 1000


def test_compare_view_draws_both_plans_on_one_time_axis(tmp_path):
    other = tmp_path / "greedy.plan.json"
    assert main(["solve", str(ROOT / "examples" / "figure4.yaml"), "--solver", "greedy", "-o", str(other), "-q"]) == 0
    scene = Scene(load_plan(FIGURE4_PLAN), other=load_plan(other))
    assert applicable_views(scene)[-1] == "compare"
    fig = render_figure(scene, ["compare"])
    top, bottom = fig.axes
    assert top.get_xlim() == bottom.get_xlim()
    assert "planned (exact)" in bottom.get_title() + top.get_title()
    out = tmp_path / "compare.png"
    assert main(["show", str(FIGURE4_PLAN), "--compare", str(other), "--what", "compare", "-o", str(out), "-q"]) == 0
    with Image.open(out) as image:
        assert image.size == (1100, 536)  # two timelines of 2.48 in + 0.4 in


def test_compare_needs_the_same_robots(tmp_path, capsys):
    five = tmp_path / "five.yaml"
    five.write_text("operators: 1\nrobots:\n" + "".join(f"  - {{name: q{i}, length: 5}}\n" for i in range(5)))
    plan = tmp_path / "five.plan.json"
    assert main(["solve", str(five), "-o", str(plan), "-q"]) == 0
    assert main(["show", str(FIGURE4_PLAN), "--compare", str(plan), "-o", str(tmp_path / "x.png")]) == 2
    assert "--compare needs a plan of the same robots" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("text, views, height", [
    ("operators: 1\nrobots:\n  - {name: a, length: 10}\n", ["timeline"], 1.84),  # 1.2 + 0.32 * 2
    ("operators: 0\nrobots:\n  - {name: a, length: 10}\n  - {name: b, length: 4}\n", ["space", "timeline"], 7.84),  # + 6
])
@pytest.mark.slow
def test_small_plans_draw_in_every_format(tmp_path, text, views, height):
    problem, plan = tmp_path / "p.yaml", tmp_path / "p.plan.json"
    problem.write_text(text)
    assert main(["solve", str(problem), "-o", str(plan), "-q"]) == 0
    assert applicable_views(Scene(load_plan(plan))) == views
    names = ["a", "b"][: text.count("name:")]
    for kind in ("png", "svg", "pdf", "gif", "html"):
        assert main(["show", str(plan), "-o", str(tmp_path / f"p.{kind}"), "-q"]) == 0
    with Image.open(tmp_path / "p.png") as image:
        assert image.format == "PNG" and image.size == (1100, round(100 * height))
        for colour in (BLUE, ORANGE)[: len(names)]:
            assert pixel_count(image, colour) > 20, colour  # the robot's tab on its row
        assert pixel_count(image, (BLUE, ORANGE, RED)[len(names)]) == 0
        assert max(bar_lengths(image, SUPERVISED)) < 50  # the legend's patch, no bar
        # One moving bar per robot over its travel time: b's (4 s) is 0.4 of a's (10 s).
        bars = [b for b in bar_lengths(image, MOVING) if b > 100]
        assert len(bars) == len(names) and bars[0] > 800
        if len(names) == 2:
            assert bars[1] / bars[0] == pytest.approx(0.4, abs=0.02)
    root = ET.parse(tmp_path / "p.svg").getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    assert (root.get("width"), root.get("height")) == ("792pt", f"{72 * height:g}pt")  # 72 pt per inch
    assert sum(1 for e in root.iter() if e.tag.endswith("}path")) > 10
    raw = (tmp_path / "p.pdf").read_bytes()
    assert raw.startswith(b"%PDF") and len(re.findall(rb"/Type\s*/Page[^s]", raw)) == len(views)
    with Image.open(tmp_path / "p.gif") as image:
        assert image.format == "GIF" and image.size == GIF_SIZE and image.n_frames == GIF_FRAMES
        first = np.asarray(image.convert("RGB")).copy()
        image.seek(GIF_FRAMES - 1)
        assert (np.asarray(image.convert("RGB")) != first).any()  # the robots moved
    page = (tmp_path / "p.html").read_text()
    data = json.loads(re.search(r'<script type="application/json" id="plan-data">(.*?)</script>', page, re.S).group(1))
    assert data["names"] == names and len(data["times"]) == 401
    # Along its lane robot a is at x = t (speed 1, length 10) and b at min(t, 4).
    times = np.array(data["times"])
    assert times[-1] == 10.0
    assert data["x"][0] == pytest.approx(times.tolist(), abs=1e-4)
    if len(names) == 2:
        assert data["x"][1] == pytest.approx(np.minimum(times, 4.0).tolist(), abs=1e-4)
    assert all(len(set(row)) == 1 for row in data["y"]) and len({row[0] for row in data["y"]}) == len(names)


@pytest.mark.slow
def test_large_plans_draw_their_first_robots(tmp_path, capsys):
    from attnplan.instances import random_problem
    from attnplan.io import write_problem
    from attnplan.plotting.figures import MAX_ROBOTS

    problem, plan, out = tmp_path / "big.yaml", tmp_path / "big.plan.json", tmp_path / "big.png"
    write_problem(random_problem(MAX_ROBOTS + 20, 4, rng=np.random.default_rng(2)), problem)
    assert main(["solve", str(problem), "--solver", "greedy", "-o", str(plan), "-q"]) == 0
    assert main(["show", str(plan), "--what", "timeline", "-o", str(out)]) == 0
    assert f"drawing the first {MAX_ROBOTS} of {MAX_ROBOTS + 20} robots" in capsys.readouterr().err
    with Image.open(out) as image:
        assert image.size == (1100, 2168)  # 1.2 + 0.32 * (4 operators + 60 robots) in


def test_two_robot_space_draws_one_obstacle_per_pair_of_segments(tmp_path):
    """Figure 2: with p = 1, each pair of critical segments of the two robots is an obstacle."""
    from matplotlib.colors import to_hex

    from attnplan.plotting.style import OBSTACLE_COLOR

    problem, plan_file = tmp_path / "two.yaml", tmp_path / "two.plan.json"
    problem.write_text("operators: 1\nrobots:\n  - {name: a, length: 20, critical: [[2, 5], [10, 12]]}\n"
                       "  - {name: b, length: 15, critical: [[3, 8]]}\n")
    assert main(["solve", str(problem), "-o", str(plan_file), "-q"]) == 0
    plan = load_plan(plan_file)
    fig = render_figure(Scene(plan), ["space"])
    (ax,) = fig.axes
    dark = [p for p in ax.patches if to_hex(p.get_facecolor()) == OBSTACLE_COLOR]
    boxes = sorted((p.get_x(), p.get_x() + p.get_width(), p.get_y(), p.get_y() + p.get_height()) for p in dark)
    assert boxes == [(2, 5, 3, 8), (10, 12, 3, 8)]
    (path,) = [line for line in ax.get_lines() if len(line.get_xdata()) > 2]
    xy = path.get_xydata()
    assert tuple(xy[0]) == (0, 0) and tuple(xy[-1]) == (20, 15)
    # The plan's path never enters an obstacle's interior.
    for x0, x1, y0, y1 in boxes:
        assert not any(x0 + 1e-6 < x < x1 - 1e-6 and y0 + 1e-6 < y < y1 - 1e-6 for x, y in xy)


@pytest.mark.slow
def test_planned_vs_realised_figure_from_a_noisy_run(tmp_path):
    trace, out = tmp_path / "realised.plan.json", tmp_path / "pvr.png"
    assert main(["simulate", str(FIGURE4_PLAN), "--runs", "1", "--speed-noise", "0.2", "--message-loss", "0.1",
                 "--stall-prob", "0.02", "--seed", "1", "--trace", str(trace), "--json"]) == 0
    realised = load_plan(trace)
    assert realised.solver == "realised"
    scene = Scene(realised, other=load_plan(FIGURE4_PLAN))
    assert main(["show", str(FIGURE4_PLAN), "--compare", str(trace), "--what", "compare", "-o", str(out), "-q"]) == 0
    fig = render_figure(scene, ["compare"])
    top, bottom = fig.axes
    assert top.get_title().startswith("planned (exact)") and bottom.get_title().startswith("realised")
    assert top.get_xlim()[1] >= realised.makespan  # both on the longer of the two time axes
    with Image.open(out) as image:
        assert image.size == (1100, 536)  # two timelines of 2.48 in + 0.4 in
