"""Sweeps of robots that share a map: a generator setting, kept apart in every run."""

from __future__ import annotations

import json

from attnplan.experiments.sweep import execute_run, expand_runs, sweep_from_data
from attnplan.io import plan_from_data


def _config(tmp_path, collisions):
    generator = {"size": "20x20", "dangerous": 2, "obstacles": 2}
    if collisions is not None:
        generator["collisions"] = collisions
    data = {"name": "bodies", "generator": generator, "robots": [5], "operators": [1],
            "methods": [{"solver": "exact", "replan": "none"}], "seeds": [0, 1, 2], "time_limit": 2}
    return sweep_from_data(data, tmp_path / "bodies.yaml")


def test_collisions_false_keeps_the_run_keys_of_sweeps_without_bodies(tmp_path):
    plain = [r.key for r in expand_runs(_config(tmp_path, None))]
    assert [r.key for r in expand_runs(_config(tmp_path, False))] == plain
    assert not set(r.key for r in expand_runs(_config(tmp_path, True))) & set(plain)


def test_every_run_with_collisions_is_kept_apart_or_fails_naming_the_robots(tmp_path):
    from attnplan.check import check_collisions
    from attnplan.model import DEFAULT_ROBOT_RADIUS

    rows = [execute_run(spec) for spec in expand_runs(_config(tmp_path, True))]
    planned = 0
    for row in rows:
        if row["status"] == "failed":
            assert "robot" in row["error"], row["error"]
            continue
        planned += 1
        plan = plan_from_data(json.loads(row["plan"]))
        assert plan.robot_radius == DEFAULT_ROBOT_RADIUS
        assert check_collisions(list(plan.robots), list(plan.policies), DEFAULT_ROBOT_RADIUS) == []
    assert planned >= 2
