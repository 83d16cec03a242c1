"""The checker on the combined model (issue 27): what a map's zones ask (skill, count, check)
is verified against the scenario with the checker's own reading of the grid; a plan's robots
keep the problem's paths (a lane robot has none); k-operator stays with margins; robust and
composed plans through the file and the command line. Each case is small enough to check by
hand; the property-based attacks on composed plans are in test_check_mutations.py."""

from __future__ import annotations

import dataclasses
import functools
import json

import pytest
import yaml
from rational_check import violation_sizes

from attnplan.check import check_plan
from attnplan.cli import main
from attnplan.errors import InfeasibleError
from attnplan.io import load_plan, problem_from_data, write_plan
from attnplan.model import Check, Distribution, Margin, Need, Operator, Problem, Robot, Robustness, RouteRequest, Scenario
from attnplan.planning.application import PlanRequest, checked_plan
from attnplan.planning.replan import replan
from attnplan.noise import DriveNoise
from attnplan.planning.shared_map import replan_with_bodies
from attnplan.workspace.critical import routed_robot
from attnplan.workspace.grid import Zone, empty_grid, with_rectangles

CHECK = Distribution("uniform", 1.0, 2.0)
TEAM = (Operator("ann", frozenset({"weld", "agv"})), Operator("bob", frozenset({"weld", "agv"})), Operator("cy", frozenset({"agv"})))
WELD = Zone("weld", 2, CHECK)


def corridor(*, collisions: bool, zones=(WELD, None), robots=None, team=TEAM) -> Scenario:
    """A 10 x 3 corridor: a weld zone (two welders, a check on the way out) in columns 3-4
    and a plain dangerous column 7; robots drive left to right along rows 1 and 0."""
    grid = with_rectangles(empty_grid(10, 3), dangerous=[[3, 0, 4, 2], [7, 0, 7, 2]], zones=list(zones))
    robots = robots or (RouteRequest("r1", (0, 1), (9, 1), type="agv"), RouteRequest("r2", (0, 0), (9, 0)))
    return Scenario(len(team), 0.0, grid, robots, collisions=collisions, team=team)


@functools.cache
def planned(collisions: bool):
    scenario = corridor(collisions=collisions)
    plan = replan_with_bodies(scenario, "none", time_limit=3.0) if collisions else replan(scenario, "none")
    return scenario, plan


def with_robot(plan, index: int, **change):
    robots = list(plan.robots)
    robots[index] = dataclasses.replace(robots[index], **change)
    return dataclasses.replace(plan, robots=tuple(robots))


def zone_messages(scenario, plan) -> list[str]:
    return [v.message for v in check_plan(scenario, plan) if v.kind == "zone"]


# --- Zones: planner plans are accepted, robots that skimp on a zone are not. ---


@pytest.mark.parametrize("collisions", [False, True])
def test_planner_plans_for_zones_are_accepted_on_the_scenario(collisions):
    scenario, plan = planned(collisions)
    assert check_plan(scenario, plan) == []
    assert all(size <= 1e-8 for _, size in violation_sizes(scenario, plan))  # the re-check agrees
    for robot in plan.robots:
        assert robot.needs[0] == Need("weld", 2) and [c.position for c in robot.checks] == [4.5]


@pytest.mark.parametrize("collisions", [False, True])
@pytest.mark.parametrize(
    "change, words",
    [
        (lambda r: {"needs": ()}, ["without the zone's skill weld", "asks for 1 operator, not the zone's 2"]),
        (lambda r: {"needs": (Need("weld", 1),) + r.needs[1:]}, ["asks for 1 operator, not the zone's 2"]),
        (lambda r: {"needs": (Need(None, 2),) + r.needs[1:]}, ["without the zone's skill weld"]),
        (lambda r: {"checks": ()}, ["leaves the zone at s=4.5 without a check there"]),
        (lambda r: {"checks": (Check(4.0, CHECK),)}, ["leaves the zone at s=4.5 without a check there"]),
        (lambda r: {"checks": (Check(4.5, Distribution("uniform", 0.0, 2.0)),)}, ["leaves the zone at s=4.5 without a check there"]),
    ],
)
def test_a_robot_that_asks_a_zone_for_less_is_refused_naming_robot_cell_and_zone(collisions, change, words):
    scenario, plan = planned(collisions)
    for index, robot in enumerate(plan.robots):
        mutated = with_robot(plan, index, **change(robot))
        found = zone_messages(scenario, mutated)
        assert len(found) == len(words), found  # one message per thing missing, not one per cell
        for message, word in zip(found, words):
            # Needs are told at the first cell of the zone, a missing check at the cell it leaves from.
            column = 4 if "check" in word else 3
            assert message.startswith(f"robot {robot.name}: dangerous cell [{column}, {1 - index}] of the zone asking for the skill weld, "
                                      "2 operators together and a check of 2 s where a robot leaves it"), message
            assert word in message, message
        # The independent re-check finds the same.
        assert any(kind.startswith("zone") for kind, _ in violation_sizes(scenario, mutated))


def test_a_robot_may_ask_a_zone_for_more():
    """More operators or a check where no zone asks for one is over-careful, not wrong: the
    zone check accepts it (the stays and attention are then judged as the robot asks)."""
    scenario, plan = planned(False)
    robot = plan.robots[0]
    more = dataclasses.replace(robot, needs=(Need("weld", 3),) + robot.needs[1:], checks=robot.checks + (Check(7.5, CHECK),))
    assert zone_messages(scenario, dataclasses.replace(plan, robots=(more,) + plan.robots[1:])) == []


def test_a_plain_grid_asks_nothing_beyond_one_operator():
    scenario = corridor(collisions=False, zones=(None, None))
    plan = replan(scenario, "none")
    assert plan.robots[0].needs == () and plan.robots[0].checks == ()
    assert check_plan(scenario, plan) == []


def test_a_goal_inside_a_checked_zone_needs_no_check_and_a_start_inside_does():
    grid = with_rectangles(empty_grid(6, 1), dangerous=[[0, 0, 1, 0], [4, 0, 5, 0]], zones=[Zone(supervision=CHECK)] * 2)
    request = RouteRequest("r1", (0, 0), (5, 0))
    robot = routed_robot(grid, request, [(x, 0) for x in range(6)])
    assert [c.position for c in robot.checks] == [1.5]  # leaving the start's zone; none at the goal
    scenario = Scenario(1, 0.0, grid, (request,))
    plan = replan(scenario, "none")
    assert check_plan(scenario, plan) == []
    assert [v.kind for v in check_plan(scenario, with_robot(plan, 0, checks=()))] == ["zone"]


def test_a_run_through_two_zones_asks_the_stricter_and_checks_inside_the_segment():
    # Columns 2-6 dangerous; 4-5 a crane zone of two operators with a check: one segment
    # 1.5..6.5 asking for the crane skill and two operators, a check at 5.5 inside it.
    team = (Operator("ann", frozenset({"crane"})), Operator("bob", frozenset({"crane"})))
    grid = with_rectangles(empty_grid(9, 1), dangerous=[[2, 0, 6, 0], [4, 0, 5, 0]], zones=[None, Zone("crane", 2, CHECK)])
    scenario = Scenario(2, 0.0, grid, (RouteRequest("r1", (0, 0), (8, 0)),), team=team)
    plan = replan(scenario, "none")
    assert plan.robots[0].critical == ((1.5, 6.5),) and [c.position for c in plan.robots[0].checks] == [5.5]
    assert check_plan(scenario, plan) == []
    found = zone_messages(scenario, with_robot(plan, 0, needs=(Need("crane", 1),), checks=()))
    assert len(found) == 2, found
    assert found[0].startswith("robot r1: dangerous cell [4, 0] of the zone asking for the skill crane") and "not the zone's 2" in found[0]
    assert found[1].startswith("robot r1: dangerous cell [5, 0] of the zone asking for the skill crane") and "leaves the zone at s=5.5" in found[1]


def test_the_command_line_refuses_a_plan_file_that_skimps_on_a_zone(tmp_path, capsys):
    data = {
        "operators": [{"name": o.name, "skills": sorted(o.skills)} for o in TEAM],
        "workspace": {"width": 10, "height": 3, "collisions": False,
                      "dangerous": [{"rect": [3, 0, 4, 2], "skill": "weld", "operators": 2, "supervision": {"extra": [1, 2]}}, [7, 0, 7, 2]]},
        "robots": [{"name": "r1", "start": [0, 1], "goal": [9, 1]}],
    }
    problem = tmp_path / "zones.yaml"
    problem.write_text(yaml.safe_dump(data))
    scenario = problem_from_data(data, str(problem))
    plan = replan(scenario, "none")
    good, bad = tmp_path / "good.json", tmp_path / "bad.json"
    write_plan(plan, good)
    write_plan(with_robot(plan, 0, needs=(), checks=()), bad)
    assert main(["check", str(problem), str(good)]) == 0
    capsys.readouterr()
    assert main(["check", str(problem), str(bad)]) == 1
    out = capsys.readouterr()
    text = out.out + out.err
    assert "robot r1: dangerous cell [3, 1] of the zone asking for the skill weld" in text
    assert check_plan(scenario, load_plan(bad))  # the file keeps what the robot asks


# --- Paths: the plan's robots drive the problem's paths. ---


def test_a_lane_robot_beside_bodies_may_not_gain_a_path_and_a_body_may_not_change_its():
    lane = Robot("lane", 12.0, 1.0, ((2.0, 5.0),))
    scenario = corridor(collisions=True, robots=(RouteRequest("r1", (0, 1), (9, 1), type="agv"), lane))
    plan = replan_with_bodies(scenario, "none", time_limit=3.0)
    assert check_plan(scenario, plan) == []
    k = [r.name for r in plan.robots].index("lane")
    # Given a path, the lane robot would be drawn and driven on the map, where nothing keeps
    # it apart from the robots with bodies.
    found = check_plan(scenario, with_robot(plan, k, path=((0, 1), (1, 1))))
    assert [str(v) for v in found] == ["problem: robot lane: the plan gives it a path, the problem none"]
    # The routed problem: a plan's robot with another path than the problem's.
    routed = Problem(scenario.operators, plan.robots, 0.0, robot_radius=scenario.robot_radius, team=scenario.team)
    r1 = plan.robots[1 - k]
    other = r1.path[:-1] + ((9, 2),)
    found = check_plan(routed, with_robot(plan, 1 - k, path=other))
    assert [str(v) for v in found] == [f"problem: robot r1: its path differs from the problem's at cell {len(other) - 1} ([9, 2], not [9, 1])"]
    # A path given as lists (as a plan file has it) is the same path.
    assert check_plan(routed, with_robot(plan, 1 - k, path=[list(c) for c in r1.path])) == []


# --- k operators with margins, robust plans. ---


def test_each_of_the_k_operators_keeps_the_margin():
    team = (Operator("ann"), Operator("bob"))
    robot = Robot("a", 10.0, 1.0, ((2.0, 4.0),), needs=(Need(None, 2),))
    problem = Problem(2, (robot,), team=team)
    from attnplan.planning.planner import solve

    plan = solve(problem, "greedy", margin=Margin(1.0))
    assert check_plan(problem, plan) == []
    entries = [a for a in plan.attention if a.robot == "a"]
    assert len(entries) == 2 and all(a.end - a.start == pytest.approx(4.0) for a in entries)
    # One of the two gives up half a second of its padding: the stay is still watched by two,
    # its margin by one only.
    k = plan.attention.index(entries[1])
    short = dataclasses.replace(plan, attention=plan.attention[:k] + (dataclasses.replace(entries[1], end=entries[1].end - 0.5),) + plan.attention[k + 1 :])
    found = [str(v) for v in check_plan(problem, short)]
    assert len(found) == 1 and "stay with margin 1 s" in found[0] and "needs 2 operators at once, but only 1 watch it" in found[0], found
    sizes = [(kind, float(size)) for kind, size in violation_sizes(problem, short)]
    assert [kind for kind, _ in sizes] == ["unsupervised margin"] and sizes[0][1] == pytest.approx(0.5, abs=1e-8)


def test_robust_composed_plans_hold_operators_for_their_reservations_and_check():
    """A robust plan of the combined model holds every operator at least while its robot is
    inside (the checker's stays) and often longer (the reserved time): longer entries are
    accepted, an entry shorter than the stay it covers is not."""
    scenario = corridor(collisions=True)
    plan = checked_plan(PlanRequest(scenario, replan="none", robust=Robustness(DriveNoise(0.2), scenarios=200, seed=2), time_limit=4.0))
    assert "robust" in plan.stats and check_plan(scenario, plan) == []
    entry = max(plan.attention, key=lambda a: a.end - a.start)
    k = plan.attention.index(entry)
    policy = plan.policies[[r.name for r in plan.robots].index(entry.robot)]
    # The robot leaves the segment (or its check) at `leave`; cut the entry just before.
    robot = next(r for r in plan.robots if r.name == entry.robot)
    leave = max(policy.departure(f) for s, f in robot.critical if entry.start <= policy.departure(s) + 1e-9 <= entry.end)
    cut = dataclasses.replace(entry, end=leave - 0.25)
    found = check_plan(scenario, dataclasses.replace(plan, attention=plan.attention[:k] + (cut,) + plan.attention[k + 1 :]))
    assert found and {v.kind for v in found} <= {"attention"}, [str(v) for v in found]


def test_a_composed_plan_survives_its_file_and_the_command_line(tmp_path):
    scenario, plan = planned(True)
    path = tmp_path / "plan.json"
    write_plan(plan, path)
    again = load_plan(path)
    assert check_plan(scenario, again) == []
    assert check_plan(scenario, with_robot(again, 0, needs=())) != []


# --- A robot parked in a dangerous start cell: watched from t = 0 (docs/glossary.md). ---


def test_a_robot_waiting_at_its_start_in_a_dangerous_cell_is_supervised():
    # b starts in the dangerous cell (0, 1) and must let a cross (1, 1) first: it waits where
    # it starts, inside its segment (the half-edge rule puts the segment's boundary at 0, the
    # cell's centre), so the one operator watches it from t = 0 until it leaves the cell.
    grid = with_rectangles(empty_grid(3, 3), dangerous=[[0, 1, 0, 1]])
    scenario = Scenario(1, 0.0, grid, (RouteRequest("a", (1, 0), (1, 2)), RouteRequest("b", (0, 1), (2, 1))), collisions=True)
    plan = replan_with_bodies(scenario, "none", time_limit=2.0)
    b = next(k for k, r in enumerate(plan.robots) if r.name == "b")
    assert plan.robots[b].starts_inside and plan.robots[b].critical == ((0.0, 0.5),)
    departs = plan.policies[b].departure(0.0)
    assert departs > 0  # b waits in its dangerous start cell while a passes
    watched = [a for a in plan.attention if a.robot == "b"]
    assert len(watched) == 1 and watched[0].start == 0.0 and watched[0].end >= departs + 0.5 - 1e-9, watched
    assert check_plan(scenario, plan) == []
    # Dropping the wait's supervision (the operator from departure only) is rejected.
    late = dataclasses.replace(watched[0], start=departs)
    mutated = dataclasses.replace(plan, attention=tuple(late if a == watched[0] else a for a in plan.attention))
    assert any(v.kind == "attention" and "robot b" in v.message for v in check_plan(scenario, mutated))
    # So is a plan whose robot forgets that it starts inside (the map says so).
    forgot = dataclasses.replace(plan.robots[b], starts_inside=False)
    unmarked = dataclasses.replace(plan, robots=tuple(forgot if k == b else r for k, r in enumerate(plan.robots)))
    assert any(v.kind == "path" and "starts_inside" in v.message for v in check_plan(scenario, unmarked))
    # Nor may a robot in a safe start cell claim it (a plan must read the map as it is).
    a = 1 - b
    claims = dataclasses.replace(plan.robots[a], starts_inside=True)
    claimed = dataclasses.replace(plan, robots=tuple(claims if k == a else r for k, r in enumerate(plan.robots)))
    assert any(v.kind == "path" and "is not dangerous" in v.message for v in check_plan(scenario, claimed))


def test_more_robots_starting_in_danger_than_operators_is_infeasible():
    # Both robots start in the dangerous columns 0-1: each needs an operator from t = 0 and
    # there is one (docs/glossary.md, attention and bodies together).
    grid = with_rectangles(empty_grid(6, 3), dangerous=[[0, 0, 1, 2]])
    scenario = Scenario(1, 0.0, grid, (RouteRequest("a", (0, 0), (5, 0)), RouteRequest("b", (0, 2), (5, 2))), collisions=True)
    with pytest.raises(InfeasibleError, match="start in dangerous cells and need 2 operators at t = 0"):
        replan_with_bodies(scenario, "joint", time_limit=2.0)
    plan = replan_with_bodies(dataclasses.replace(scenario, operators=2), "none", time_limit=2.0)
    assert all(r.starts_inside for r in plan.robots)
    assert sorted((a.robot, a.start) for a in plan.attention) == [("a", 0.0), ("b", 0.0)]


def test_a_workspace_with_a_dangerous_start_cell_solves_checks_and_simulates_from_the_command_line(tmp_path, capsys):
    data = {
        "operators": 1,
        "workspace": {"width": 3, "height": 3, "dangerous": [[0, 1, 0, 1]]},
        "robots": [{"name": "a", "start": [1, 0], "goal": [1, 2]}, {"name": "b", "start": [0, 1], "goal": [2, 1]}],
    }
    problem, plan_file, unmarked = tmp_path / "parked.yaml", tmp_path / "parked.json", tmp_path / "unmarked.json"
    problem.write_text(yaml.safe_dump(data))
    assert main(["solve", str(problem), "-o", str(plan_file), "--replan", "none", "--time-limit", "5"]) == 0
    assert main(["check", str(problem), str(plan_file)]) == 0
    plan = load_plan(plan_file)
    b = next(r for r in plan.robots if r.name == "b")
    assert b.starts_inside  # kept by the file
    assert min(a.start for a in plan.attention if a.robot == "b") == 0.0
    # The file without the mark: the checker reads the map itself and refuses it.
    written = json.loads(plan_file.read_text())
    for robot in written["robots"]:
        robot.pop("starts_inside", None)
    unmarked.write_text(json.dumps(written))
    capsys.readouterr()
    assert main(["check", str(problem), str(unmarked)]) == 1
    assert "starts_inside" in capsys.readouterr().out
    # Run: the controller asks for b's operator before b waits for a, so nothing is unwatched.
    assert main(["simulate", str(plan_file), "--runs", "3"]) == 0
    assert "violations 0" in capsys.readouterr().out


@pytest.mark.parametrize("collisions", [False, True])
def test_a_robot_parked_in_a_weld_zone_has_both_welders_from_the_start(collisions):
    # r2 starts in the weld zone (two welders, a check on the way out): both watch it from
    # t = 0 through its check; r1 crosses the zone later. Dropping one welder's first minute
    # is refused, as is a cy (no weld skill) standing in.
    scenario = corridor(collisions=collisions, robots=(RouteRequest("r1", (0, 1), (9, 1), type="agv"), RouteRequest("r2", (3, 0), (9, 0))))
    plan = replan_with_bodies(scenario, "none", time_limit=5.0) if collisions else replan(scenario, "none")
    r2 = next(r for r in plan.robots if r.name == "r2")
    assert r2.starts_inside and r2.need(0) == Need("weld", 2) and r2.checks
    first = sorted((a for a in plan.attention if a.robot == "r2"), key=lambda a: a.start)[:2]
    assert [a.start for a in first] == [0.0, 0.0] and {TEAM[a.operator].name for a in first} == {"ann", "bob"}
    assert check_plan(scenario, plan) == []
    late = dataclasses.replace(first[0], start=1.0)
    assert any("r2" in v.message for v in check_plan(scenario, dataclasses.replace(plan, attention=tuple(late if a == first[0] else a for a in plan.attention))))
    cy = dataclasses.replace(first[0], operator=2)
    assert any(v.kind in ("skill", "attention") and "r2" in v.message for v in check_plan(scenario, dataclasses.replace(plan, attention=tuple(cy if a == first[0] else a for a in plan.attention))))
