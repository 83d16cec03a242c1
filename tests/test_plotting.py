"""Figures, the GIF and the HTML viewer: files open, have the expected size and contents,
one figure matches a stored reference image, colours agree across views, bad input fails
cleanly, and the viewer works in headless Chromium."""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from attnplan.cli import main
from attnplan.io import load_plan, load_problem, load_tree
from attnplan.plotting.animation import FRAMES, animation_size
from attnplan.plotting.figures import (
    Scene,
    applicable_views,
    figure_size,
    render_figure,
)
from attnplan.plotting.html import save_html, viewer_data
from attnplan.plotting.motion import positions, state_intervals, waits
from attnplan.plotting.style import robot_color

ROOT = Path(__file__).parent.parent
DATA = Path(__file__).parent / "data"
FIGURE4_PLAN = DATA / "figure4.plan.json"
CORRIDOR_PLAN = DATA / "corridor.plan.json"
CORRIDOR = ROOT / "examples" / "corridor.yaml"


def corridor_scene() -> Scene:
    return Scene(load_plan(CORRIDOR_PLAN), load_problem(CORRIDOR).grid)


# --- motion: the numbers every view draws ---------------------------------------------------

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

@pytest.mark.parametrize("plan_file, problem, views", [
    (FIGURE4_PLAN, None, ["space", "timeline"]),
    (CORRIDOR_PLAN, CORRIDOR, ["workspace", "space", "replan", "timeline"]),
])
def test_show_png_has_every_view_and_the_expected_size(tmp_path, plan_file, problem, views):
    out = tmp_path / "plan.png"
    argv = ["show", str(plan_file), "-o", str(out), "-q"] + (["--problem", str(problem)] if problem else [])
    assert main(argv) == 0
    scene = Scene(load_plan(plan_file), load_problem(problem).grid if problem else None)
    assert applicable_views(scene) == views
    with Image.open(out) as image:
        assert image.format == "PNG"
        assert image.size == figure_size(scene, views)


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
        assert image.size == figure_size(scene, ["tree"])


# --- animation ------------------------------------------------------------------------------

def test_gif_has_every_frame_at_the_expected_size(tmp_path):
    out = tmp_path / "plan.gif"
    assert main(["show", str(CORRIDOR_PLAN), "--problem", str(CORRIDOR), "-o", str(out), "-q"]) == 0
    with Image.open(out) as image:
        assert image.format == "GIF"
        assert image.size == animation_size()
        assert image.n_frames == FRAMES
        first = np.asarray(image.convert("RGB")).copy()
        image.seek(FRAMES // 2)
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


@pytest.fixture(scope="module")
def browser():
    """One headless Chromium for the module's viewer tests."""
    from browser import CHROMIUM_ARGS, find_or_install_chromium

    path, why = find_or_install_chromium()
    if path is None:
        pytest.skip(why)
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("the playwright package is not installed (pip install -e '.[dev]')")
    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=path, args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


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
    expected = positions(plan, np.array([0.0, t]))
    assert start[0] == pytest.approx(list(expected[:, 0, 0]), abs=1e-3)
    assert moved[0] == pytest.approx(list(expected[:, 1, 0]), abs=1e-3)
    assert moved[1] == pytest.approx(list(expected[:, 1, 1]), abs=1e-3)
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
        assert image.size == figure_size(scene, ["compare"])


def test_compare_needs_the_same_robots(tmp_path, capsys):
    five = tmp_path / "five.yaml"
    five.write_text("operators: 1\nrobots:\n" + "".join(f"  - {{name: q{i}, length: 5}}\n" for i in range(5)))
    plan = tmp_path / "five.plan.json"
    assert main(["solve", str(five), "-o", str(plan), "-q"]) == 0
    assert main(["show", str(FIGURE4_PLAN), "--compare", str(plan), "-o", str(tmp_path / "x.png")]) == 2
    assert "--compare needs a plan of the same robots" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("text, views", [
    ("operators: 1\nrobots:\n  - {name: a, length: 10}\n", ["timeline"]),
    ("operators: 0\nrobots:\n  - {name: a, length: 10}\n  - {name: b, length: 4}\n", ["space", "timeline"]),
])
def test_small_plans_draw_in_every_format(tmp_path, text, views):
    problem, plan = tmp_path / "p.yaml", tmp_path / "p.plan.json"
    problem.write_text(text)
    assert main(["solve", str(problem), "-o", str(plan), "-q"]) == 0
    assert applicable_views(Scene(load_plan(plan))) == views
    for kind in ("png", "gif", "html"):
        assert main(["show", str(plan), "-o", str(tmp_path / f"p.{kind}"), "-q"]) == 0
        assert (tmp_path / f"p.{kind}").stat().st_size > 0


def test_large_plans_draw_their_first_robots(tmp_path, capsys):
    from attnplan.instances import random_problem
    from attnplan.io import write_problem
    from attnplan.plotting.figures import MAX_ROBOTS

    problem, plan, out = tmp_path / "big.yaml", tmp_path / "big.plan.json", tmp_path / "big.png"
    write_problem(random_problem(MAX_ROBOTS + 20, 4, rng=np.random.default_rng(2)), problem)
    assert main(["solve", str(problem), "--solver", "greedy", "-o", str(plan), "-q"]) == 0
    assert main(["show", str(plan), "--what", "timeline", "-o", str(out)]) == 0
    assert f"drawing the first {MAX_ROBOTS} of {MAX_ROBOTS + 20} robots" in capsys.readouterr().err
    from attnplan.plotting.figures import limit_robots

    with Image.open(out) as image:
        assert image.size == figure_size(Scene(limit_robots(load_plan(plan))), ["timeline"])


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
        assert image.size == figure_size(scene, ["compare"])
