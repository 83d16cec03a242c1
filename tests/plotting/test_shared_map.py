"""Figures of robots that share a map: discs of their true size, and the closest approach."""

from __future__ import annotations

import numpy as np
import pytest

from attnplan.check import min_separation
from attnplan.plotting.figures import Scene
from attnplan.plotting.html import save_html, viewer_data
from attnplan.planning.shared_map import plan_shared_map
from attnplan.instances import random_scenario


@pytest.fixture(scope="module")
def scene():
    scenario = random_scenario(6, 1, rng=np.random.default_rng(2), width=16, height=16)
    return Scene(plan_shared_map(scenario), scenario.grid)


def test_the_viewer_knows_the_radius_and_stops_at_the_closest_approach(scene):
    plan = scene.plan
    data = viewer_data(scene)
    distance, time, a, b = min_separation(list(plan.robots), list(plan.policies), reach=1.0)
    assert data["radius"] == pytest.approx(plan.robot_radius)
    closest = data["closest"]
    assert closest["robots"] == [a, b] and closest["distance"] == pytest.approx(distance, abs=1e-6)
    # The slider has a stop exactly at that time, and the two robots are that far apart there.
    k = closest["step"]
    assert data["times"][k] == pytest.approx(time, abs=1e-4)
    i, j = data["names"].index(a), data["names"].index(b)
    apart = np.hypot(data["x"][i][k] - data["x"][j][k], data["y"][i][k] - data["y"][j][k])
    assert apart == pytest.approx(distance, abs=1e-3)


@pytest.mark.slow
def test_discs_move_with_the_slider_and_the_button_finds_the_closest_approach(tmp_path, browser, scene):
    out = tmp_path / "shared.html"
    save_html(scene, out)
    data = viewer_data(scene)
    page = browser.new_page(viewport={"width": 1200, "height": 1100})
    try:
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.goto(out.as_uri())
        page.wait_for_function("document.getElementById('plot').data !== undefined", timeout=30_000)
        page.click("#closest")
        clock = page.inner_text("#clock")
        discs = page.evaluate("() => document.getElementById('plot').layout.shapes.slice(1).map(s => [(s.x0 + s.x1) / 2, (s.y0 + s.y1) / 2, s.x1 - s.x0])")
    finally:
        page.close()
    assert errors == []
    closest = data["closest"]
    assert "closest approach: " + " and ".join(closest["robots"]) in clock
    k = closest["step"]
    assert [d[0] for d in discs] == pytest.approx([x[k] for x in data["x"]], abs=1e-3)
    assert [d[1] for d in discs] == pytest.approx([y[k] for y in data["y"]], abs=1e-3)
    assert all(d[2] == pytest.approx(2 * scene.plan.robot_radius) for d in discs)
