"""Map zones with properties: dangerous rectangles and a map's terrain that ask for a skill,
several operators or a check, as lane segments do (issue 27). Small grids, answers by hand."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from attnplan.check import check_plan
from attnplan.cli import main
from attnplan.errors import InfeasibleError, InputError
from attnplan.io import load_problem, problem_from_data
from attnplan.model import Check, Distribution, Need, Robot, RouteRequest
from attnplan.planning.replan import replan
from attnplan.workspace.critical import critical_segments, routed_robot
from attnplan.workspace.grid import PLAIN, Zone, empty_grid, with_rectangles
from attnplan.workspace.routing import route, shortest_routes

TEAM = [
    {"name": "ann", "skills": ["weld"]},
    {"name": "bob", "skills": ["weld", "agv"]},
    {"name": "cy", "skills": ["agv"]},
]
CHECK = Distribution("uniform", low=1.0, high=2.0)


def scenario_data(dangerous, *, operators=None, robots=None, **workspace):
    """A 10 x 3 corridor, robots driving left to right along rows 1 and 0."""
    return {
        "operators": TEAM if operators is None else operators,
        "workspace": {"width": 10, "height": 3, "collisions": False, "dangerous": dangerous, **workspace},
        "robots": robots or [{"name": "r1", "start": [0, 1], "goal": [9, 1]}, {"name": "r2", "start": [0, 0], "goal": [9, 0]}],
    }


WELD = {"rect": [3, 0, 4, 2], "skill": "weld", "operators": 2, "supervision": {"extra": [1, 2]}}


# --- parsing ---


def test_a_dangerous_rectangle_with_properties_is_a_zone():
    scenario = problem_from_data(scenario_data([WELD, [7, 0, 7, 2]]), "p.yaml")
    grid = scenario.grid
    assert grid.zones == (Zone("weld", 2, CHECK), PLAIN)
    assert grid.zone[1].tolist() == [0, 0, 0, 1, 1, 0, 0, 2, 0, 0]
    assert (grid.dangerous == (grid.zone > 0)).all()
    assert grid.zone_at((3, 1)) == Zone("weld", 2, CHECK) and grid.zone_at((7, 0)) == PLAIN and grid.zone_at((0, 0)) is None


def test_plain_rectangles_make_the_grid_of_today():
    plain = problem_from_data(scenario_data([[3, 0, 4, 2], {"rect": [7, 0, 7, 2]}]), "p.yaml").grid
    assert plain.zone is None and plain.zones == ()
    assert plain.zone_at((3, 0)) == PLAIN
    request = RouteRequest("r", (0, 1), (9, 1))
    cells = [(x, 1) for x in range(10)]
    length, critical = critical_segments(plain, cells)
    assert routed_robot(plain, request, cells) == Robot("r", length, 1.0, critical, tuple(cells))


def test_zones_covered_by_obstacles_leave_a_plain_grid():
    data = scenario_data([{"rect": [3, 0, 3, 0], "operators": 2}, [5, 0, 5, 2]], obstacles=[[3, 0, 3, 0]])
    grid = problem_from_data(data, "p.yaml").grid
    assert grid.zone is None and not grid.dangerous[0, 3] and grid.dangerous[:, 5].all()


def test_overlapping_zones_ask_for_the_most_of_them():
    # A plain band with a two-operator weld zone inside it: the shared cells ask for both.
    grid = with_rectangles(
        empty_grid(6, 3), dangerous=[[1, 0, 4, 2], [2, 1, 3, 1], [3, 0, 3, 2]],
        zones=[None, Zone("weld"), Zone(None, 2)],
    )
    assert grid.zone_at((1, 1)) == PLAIN
    assert grid.zone_at((2, 1)) == Zone("weld")
    assert grid.zone_at((3, 1)) == Zone("weld", 2)
    assert grid.zone_at((3, 0)) == Zone(None, 2)


def test_map_terrain_has_properties_and_rectangles_go_on_top(tmp_path):
    (tmp_path / "yard.map").write_text("type octile\nheight 2\nwidth 6\nmap\n..SS..\n..WW..\n")
    data = {
        "operators": TEAM,
        "workspace": {
            "map": "yard.map", "collisions": False,
            "terrain": {"skill": "weld", "supervision": {"dist": "lognormal", "mean": 2, "sd": 0.5}},
            "dangerous": [{"rect": [3, 0, 4, 0], "operators": 2}],
        },
        "robots": [{"name": "r1", "start": [0, 0], "goal": [5, 0]}],
    }
    path = tmp_path / "problem.yaml"
    import yaml

    path.write_text(yaml.safe_dump(data))
    grid = load_problem(path).grid
    wade = Zone("weld", 1, Distribution("lognormal", mean=2.0, sd=0.5))
    assert grid.zone_at((2, 1)) == wade
    assert grid.zone_at((3, 0)) == dataclasses.replace(wade, operators=2)
    assert grid.zone_at((4, 0)) == Zone(None, 2)
    assert grid.zone_at((0, 0)) is None


# --- routed robots ---


def test_routed_robot_takes_its_zones_needs_and_checks():
    grid = with_rectangles(empty_grid(10, 1), dangerous=[[3, 0, 4, 0], [7, 0, 7, 0]], zones=[Zone("weld", 2, CHECK), None])
    request = RouteRequest("r", (0, 0), (9, 0), speed=0.5, acceleration=1.0, deceleration=2.0, type="agv")
    robot = routed_robot(grid, request, [(x, 0) for x in range(10)])
    assert robot.critical == ((2.5, 4.5), (6.5, 7.5))
    assert robot.needs == (Need("weld", 2), Need())
    assert robot.checks == (Check(4.5, CHECK),)  # where the robot leaves the weld zone
    assert (robot.speed, robot.acceleration, robot.deceleration, robot.type) == (0.5, 1.0, 2.0, "agv")
    assert robot.skills_for(0) == {"agv", "weld"} and robot.skills_for(1) == {"agv"}
    assert robot.check_time(robot.critical[0]) == 2.0


def test_a_run_through_two_zones_is_one_segment_with_the_stricter_need():
    # Plain cells 2..3, then a checked crane zone 4..5 and plain cell 6 again: one run.
    grid = with_rectangles(empty_grid(9, 1), dangerous=[[2, 0, 6, 0], [4, 0, 5, 0]], zones=[None, Zone("crane", 2, CHECK)])
    robot = routed_robot(grid, RouteRequest("r", (0, 0), (8, 0)), [(x, 0) for x in range(9)])
    assert robot.critical == ((1.5, 6.5),)
    assert robot.needs == (Need("crane", 2),)
    assert robot.checks == (Check(5.5, CHECK),)  # inside the segment, at the crane zone's exit


def test_a_goal_inside_a_checked_zone_needs_no_check_and_a_start_inside_does():
    grid = with_rectangles(empty_grid(6, 1), dangerous=[[0, 0, 1, 0], [4, 0, 5, 0]], zones=[Zone(supervision=CHECK)] * 2)
    robot = routed_robot(grid, RouteRequest("r", (0, 0), (5, 0)), [(x, 0) for x in range(6)])
    assert robot.critical == ((0.0, 1.5), (3.5, 5.0))
    assert robot.checks == (Check(1.5, CHECK),)  # leaving the start's zone; the goal's is never left
    assert robot.needs == ()  # one operator of any skill: the lane default


def test_diagonal_routes_leave_a_zone_at_the_shared_corner():
    grid = with_rectangles(empty_grid(4, 4), dangerous=[[1, 1, 1, 1]], zones=[Zone(supervision=CHECK)])
    cells = [(0, 0), (1, 1), (2, 2), (3, 3)]
    robot = routed_robot(grid, RouteRequest("r", (0, 0), (3, 3)), cells)
    half = np.sqrt(2) / 2
    assert robot.critical[0] == pytest.approx((half, 3 * half))
    assert robot.checks[0].position == robot.critical[0][1]


def test_route_gives_every_robot_its_zones():
    scenario = problem_from_data(scenario_data([WELD, [7, 0, 7, 2]]), "p.yaml")
    problem = shortest_routes(scenario)
    for robot in problem.robots:
        assert robot.critical == ((2.5, 4.5), (6.5, 7.5))
        assert robot.needs == (Need("weld", 2), Need()) and robot.checks == (Check(4.5, CHECK),)


def test_a_typed_robot_keeps_its_type_on_a_map():
    data = scenario_data([[4, 0, 4, 2]], robots=[{"name": "r1", "start": [0, 1], "goal": [9, 1], "type": "agv"}])
    scenario = problem_from_data(data, "p.yaml")
    assert route(scenario, scenario.robots[0]).type == "agv"
    plan = replan(scenario, "none")
    assert check_plan(scenario, plan) == []
    watchers = {plan.team[a.operator].name for a in plan.attention}
    assert watchers and watchers <= {"bob", "cy"}  # only operators with the skill agv


def test_a_typed_robot_through_a_zone_no_operator_of_its_type_can_watch_is_infeasible():
    # Two welders, but only bob also watches agv robots.
    data = scenario_data([WELD], robots=[{"name": "r1", "start": [0, 1], "goal": [9, 1], "type": "agv"}])
    scenario = problem_from_data(data, "p.yaml")
    with pytest.raises(InfeasibleError, match=r"robot r1 \(type agv\) crosses a dangerous zone .* needs 2 operator\(s\) with the skill\(s\) agv, weld; only 1 can \(bob\)"):
        route(scenario, scenario.robots[0])


# --- plans ---


def test_plans_give_the_zones_skill_count_and_check_time():
    scenario = problem_from_data(scenario_data([WELD, [7, 0, 7, 2]]), "p.yaml")
    plan = replan(scenario, "none")
    assert check_plan(scenario, plan) == []
    problem = shortest_routes(scenario)
    assert check_plan(problem, plan) == []
    names = [o.name for o in plan.team]
    for robot, policy in zip(plan.robots, plan.policies):
        assert robot.needs == (Need("weld", 2), Need()) and robot.checks == (Check(4.5, CHECK),)
        # Each robot crosses the weld zone in 2 s and stands 2 s for the check: two welders
        # watch it for those 4 s.
        entry = policy.departure(2.5)  # it may wait at the zone, outside
        assert policy.departure(4.5) - entry == pytest.approx(4.0)
        weld = [a for a in plan.attention if a.robot == robot.name and a.start <= entry + 1e-9 and a.end >= entry + 4.0 - 1e-9]
        assert sorted(names[a.operator] for a in weld) == ["ann", "bob"]
    # The two robots take turns in the weld zone: 2.5 .. 6.5 and 6.5 .. 10.5, then 4.5 s more.
    assert plan.makespan == pytest.approx(15.0)


def test_the_checker_refuses_plans_that_skimp_on_a_zone():
    scenario = problem_from_data(scenario_data([WELD, [7, 0, 7, 2]]), "p.yaml")
    problem = shortest_routes(scenario)
    plan = replan(scenario, "none")
    # One welder instead of two.
    first = next(k for k, a in enumerate(plan.attention) if plan.team[a.operator].name == "bob")
    one = dataclasses.replace(plan, attention=plan.attention[:first] + plan.attention[first + 1 :])
    assert any("needs 2 operators at once" in v.message for v in check_plan(problem, one))
    # cy, who cannot weld, instead of bob.
    cy = [o.name for o in plan.team].index("cy")
    swapped = list(plan.attention)
    swapped[first] = dataclasses.replace(swapped[first], operator=cy)
    violations = check_plan(problem, dataclasses.replace(plan, attention=tuple(swapped)))
    assert any(v.kind == "skill" for v in violations)
    # No stand at the check: the robot drives on through 4.5.
    robot, policy = plan.robots[0], plan.policies[0]
    at = policy.arrival(4.5)
    rushed = tuple((t - 2.0, x) if t > at + 1e-9 else (t, x) for t, x in policy.breakpoints if not (at + 1e-9 < t <= at + 2.0 + 1e-9 and x == 4.5))
    short = dataclasses.replace(plan, policies=(dataclasses.replace(policy, breakpoints=rushed),) + plan.policies[1:])
    assert any(v.kind == "check" for v in check_plan(problem, short))
    # A plan that drops the zone's needs does not fit the routed problem.
    bare = dataclasses.replace(plan, robots=(dataclasses.replace(robot, needs=(), checks=()),) + plan.robots[1:])
    assert any("differ from the problem" in v.message for v in check_plan(problem, bare))


def test_identical_operators_and_a_zone_of_two():
    data = scenario_data([{"rect": [4, 0, 4, 2], "operators": 2}], operators=2)
    scenario = problem_from_data(data, "p.yaml")
    plan = replan(scenario, "none")
    assert check_plan(scenario, plan) == []
    # 1 s each, both operators at once: one robot after the other.
    assert plan.makespan == pytest.approx(10.0)
    assert sorted(a.robot for a in plan.attention) == ["r1", "r1", "r2", "r2"]


def test_solve_and_check_from_the_command_line(tmp_path):
    import yaml

    problem = tmp_path / "zones.yaml"
    problem.write_text(yaml.safe_dump(scenario_data([WELD, [7, 0, 7, 2]])))
    out = tmp_path / "plan.json"
    assert main(["solve", str(problem), "-o", str(out), "-q"]) == 0
    assert main(["check", str(problem), str(out)]) == 0


# --- errors ---


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d["workspace"]["dangerous"][0].update(skil="weld"), r"workspace: dangerous\[0\]: unknown key 'skil' \(did you mean 'skill'\?\)"),
        (lambda d: d["workspace"]["dangerous"][0].pop("rect"), r"workspace: dangerous\[0\]: missing key 'rect'"),
        (lambda d: d["workspace"]["dangerous"][0].update(rect=[3, 0, 4]), r"workspace: dangerous\[0\]: rect: must be \[x0, y0, x1, y1\]"),
        (lambda d: d["workspace"]["dangerous"][0].update(rect=[3, 0, 40, 2]), r"workspace: dangerous\[0\]: rect: rectangle \[3, 0, 40, 2\] must satisfy"),
        (lambda d: d["workspace"]["dangerous"][0].update(operators=0), r"workspace: dangerous\[0\]: operators: must be >= 1, not 0"),
        (lambda d: d["workspace"]["dangerous"][0].update(operators=3), r"workspace: dangerous\[0\]: operators: asks for 3 operators with the skill 'weld', but only 2 can watch it \(ann, bob\)"),
        (lambda d: d["workspace"]["dangerous"][0].update(skill="paint"), r"workspace: dangerous\[0\]: skill: asks for the skill 'paint'; no operator has it"),
        (lambda d: d["workspace"]["dangerous"][0].update(supervision={"extra": [3, 1]}), r"workspace: dangerous\[0\]: supervision: extra: lo 3 is above hi 1"),
        (lambda d: d["workspace"]["dangerous"].append({"rect": [4, 0, 5, 2], "skill": "agv"}), r"workspace: dangerous\[1\]: shares cells with dangerous\[0\]: a cell cannot ask for the skills 'weld' and 'agv'"),
        (lambda d: d["workspace"]["dangerous"].append({"rect": [4, 0, 4, 0], "supervision": {"extra": [0, 5]}}), r"workspace: dangerous\[1\]: shares cells with dangerous\[0\]: a cell cannot ask for two different supervision checks"),
        (lambda d: d["workspace"]["dangerous"].append({"rect": [5, 1, 5, 2], "skill": "agv"}), r"workspace: dangerous\[1\]: asks for the skill 'agv' and joins dangerous\[0\], which asks for 'weld', without a safe cell between them"),
        (lambda d: d["workspace"]["dangerous"].append({"obstacle": [5, 1, 5, 2]}), r"workspace: dangerous\[1\]: unknown key 'obstacle'"),
        (lambda d: d["workspace"].update(terrain={"skill": "weld"}), r"workspace: terrain: is what a map's own dangerous cells \(S, W\) ask for: it needs a 'map'"),
        (lambda d: d["workspace"].update(obstacles=[{"rect": [0, 0, 0, 0]}]), r"workspace: obstacles\[0\]: must be \[x0, y0, x1, y1\], not a mapping"),
    ],
)
def test_bad_zones_are_one_line_errors_naming_the_field(change, message):
    data = copy.deepcopy(scenario_data([dict(WELD)]))
    change(data)
    with pytest.raises(InputError, match=message) as error:
        problem_from_data(data, "p.yaml")
    assert "\n" not in str(error.value) and str(error.value).startswith("p.yaml: ")


def test_zones_that_identical_operators_cannot_give():
    with pytest.raises(InputError, match=r"dangerous\[0\]: skill: asks for the skill 'weld', but the 2 operators are identical"):
        problem_from_data(scenario_data([{"rect": [3, 0, 4, 2], "skill": "weld"}], operators=2), "p.yaml")
    with pytest.raises(InputError, match=r"dangerous\[0\]: operators: asks for 3 operators, but there are only 2"):
        problem_from_data(scenario_data([{"rect": [3, 0, 4, 2], "operators": 3}], operators=2), "p.yaml")


def test_terrain_errors_name_the_terrain(tmp_path):
    (tmp_path / "dry.map").write_text("type octile\nheight 1\nwidth 3\nmap\n...\n")
    (tmp_path / "wet.map").write_text("type octile\nheight 1\nwidth 4\nmap\n.SS.\n")
    base = {"operators": TEAM, "robots": [{"name": "r1", "start": [0, 0], "goal": [2, 0]}]}
    dry = {**base, "workspace": {"map": "dry.map", "terrain": {"operators": 2}}}
    with pytest.raises(InputError, match=r"workspace: terrain: the map has no dangerous cells \(S or W\)"):
        problem_from_data(dry, tmp_path / "p.yaml")
    wet = {**base, "workspace": {"map": "wet.map", "terrain": {"rect": [0, 0, 1, 0]}}}
    with pytest.raises(InputError, match=r"workspace: terrain: unknown key 'rect'"):
        problem_from_data(wet, tmp_path / "p.yaml")
    joined = {**base, "workspace": {"map": "wet.map", "terrain": {"skill": "weld"}, "dangerous": [{"rect": [3, 0, 3, 0], "skill": "agv"}]}}
    with pytest.raises(InputError, match=r"workspace: dangerous\[0\]: asks for the skill 'agv' and joins terrain, which asks for 'weld'"):
        problem_from_data(joined, tmp_path / "p.yaml")


def test_a_bad_zone_exits_2(tmp_path, capsys):
    import yaml

    problem = tmp_path / "zones.yaml"
    problem.write_text(yaml.safe_dump(scenario_data([{"rect": [3, 0, 4, 2], "operators": 9}])))
    assert main(["solve", str(problem), "-q"]) == 2
    assert "dangerous[0]: operators: asks for 9 operators, but only 3 can watch it" in capsys.readouterr().err


def test_random_scenarios_with_zones_keep_their_grid_and_robots():
    from attnplan.workspace.generate import random_scenario_data

    plain = random_scenario_data(3, 2, rng=np.random.default_rng(5), width=12, height=12, collisions=False)
    zone = {"operators": 2, "supervision": {"extra": [0, 1]}}
    zoned = random_scenario_data(3, 2, rng=np.random.default_rng(5), width=12, height=12, collisions=False, zone=zone)
    assert zoned["robots"] == plain["robots"]
    assert zoned["workspace"]["dangerous"] == [{"rect": box, **zone} for box in plain["workspace"]["dangerous"]]
    scenario = problem_from_data(zoned, "<generated>")
    assert (scenario.grid.dangerous == problem_from_data(plain, "<generated>").grid.dangerous).all()
    assert scenario.grid.zones == (Zone(None, 2, Distribution("uniform", 0.0, 1.0)),)
    plan = replan(scenario, "none")
    assert check_plan(shortest_routes(scenario), plan) == []
    assert all(r.needs == tuple(Need(None, 2) for _ in r.critical) for r in plan.robots)


def test_a_grid_with_zones_stays_an_immutable_key_and_routes_as_before():
    from attnplan.workspace.astar import shortest_path

    plain = with_rectangles(empty_grid(8, 5), obstacles=[[3, 0, 3, 3]], dangerous=[[5, 0, 6, 4]])
    zoned = with_rectangles(empty_grid(8, 5), obstacles=[[3, 0, 3, 3]], dangerous=[[5, 0, 6, 4]], zones=[Zone("weld", 2)])
    assert {zoned: 1}[zoned] == 1 and zoned != plain  # hashed by identity, as plain grids are
    with pytest.raises(ValueError):
        zoned.zone[0, 5] = 0
    assert shortest_path(zoned, (0, 0), (7, 0)) == shortest_path(plain, (0, 0), (7, 0))
    four = dataclasses.replace(zoned, connectivity=4)
    assert four.zone is zoned.zone and four.zone_at((5, 0)) == Zone("weld", 2)


def test_zone_needs_and_checks_survive_the_plan_file(tmp_path):
    from attnplan.io import load_plan, write_plan

    scenario = problem_from_data(scenario_data([WELD, [7, 0, 7, 2]]), "p.yaml")
    plan = replan(scenario, "none")
    write_plan(plan, tmp_path / "plan.json")
    again = load_plan(tmp_path / "plan.json")
    assert [(r.critical, r.needs, r.checks) for r in again.robots] == [(r.critical, r.needs, r.checks) for r in plan.robots]
    assert check_plan(scenario, again) == [] and check_plan(shortest_routes(scenario), again) == []


@pytest.mark.parametrize(
    "connectivity, obstacles, joined",
    [(8, [], True), (4, [], False), (8, [[4, 1, 4, 1]], False)],  # a blocked cell beside the diagonal: no move
)
def test_zones_of_two_skills_meeting_at_a_corner(connectivity, obstacles, joined):
    # weld at (3, 0)..(4, 0), agv at (5, 1)..(5, 2): they meet only across the corner of (4, 0) and (5, 1).
    data = scenario_data(
        [{"rect": [3, 0, 4, 0], "skill": "weld"}, {"rect": [5, 1, 5, 2], "skill": "agv"}],
        connectivity=connectivity, obstacles=obstacles,
    )
    if joined:
        with pytest.raises(InputError, match=r"dangerous\[1\]: asks for the skill 'agv' and joins dangerous\[0\]"):
            problem_from_data(data, "p.yaml")
    else:
        assert problem_from_data(data, "p.yaml").grid.zone_at((5, 1)) == Zone("agv")


def test_a_robot_type_no_operator_can_give_is_refused_on_a_map_as_on_a_lane():
    typed = [{"name": "r1", "start": [0, 1], "goal": [9, 1], "type": "paint"}]
    with pytest.raises(InputError, match=r"robots\[0\] \(r1\): type: no operator has the skill 'paint'"):
        problem_from_data(scenario_data([[4, 0, 4, 2]], robots=typed), "p.yaml")
    with pytest.raises(InputError, match=r"robots\[0\] \(r1\): type: asks for the skill 'paint', but the 2 operators are identical"):
        problem_from_data(scenario_data([[4, 0, 4, 2]], robots=typed, operators=2), "p.yaml")
