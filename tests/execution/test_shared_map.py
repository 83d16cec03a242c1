"""Executing plans of robots that share a map: the controller keeps the plan's order of cells
and of stays per operator, so faults cannot make robots collide or deadlock."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from attnplan.execution.robot import FaultModel
from attnplan.execution.simulate import realised_collisions, simulate
from attnplan.planning.shared_map import DEFAULT_RADIUS, plan_shared_map
from attnplan.instances import random_scenario

FAULTS = FaultModel(speed_noise=0.2, message_loss=0.1, stall_prob=0.02)


@pytest.fixture(scope="module")
def crossing_plan():
    # Ten robots on a 20 x 20 map with one operator; their shortest routes cross.
    return plan_shared_map(random_scenario(10, 1, rng=np.random.default_rng(2), width=20, height=20))


def test_noisy_runs_never_collide_and_always_finish(crossing_plan):
    report = simulate(crossing_plan, 8, FAULTS, seed=3)
    summary = report.summary()
    assert summary["completed"] == 8
    assert summary["collisions"] == 0 and summary["violations"] == 0
    assert max(summary["max_supervised"]) <= 1
    # Robots pass each other as close as the plan allows (touching diagonally), never closer.
    assert summary["min_separation"] >= 2 * DEFAULT_RADIUS - 1e-9


def test_without_the_order_the_same_faults_drive_robots_through_each_other(crossing_plan):
    bare = simulate(replace(crossing_plan, robot_radius=None), 8, FAULTS, seed=3)
    assert sum(len(realised_collisions(crossing_plan, run.policies)[0]) for run in bare.runs) > 0


def test_robots_behind_a_failed_robot_are_reported_blocked(crossing_plan):
    failing = replace(FAULTS, failure_prob=0.03)
    report = simulate(crossing_plan, 6, failing, seed=5)
    summary = report.summary()
    assert summary["collisions"] == 0 and summary["violations"] == 0
    assert report.completed < 6  # failures were injected
    reports = [f["report"] for f in summary["failures"]]
    assert any("waits for robot" in r and "to pass (failed" in r for r in reports), reports[:5]
