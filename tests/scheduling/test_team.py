"""Named operators: skills, shifts, segments needing several operators (the planning core, scheduling/mission.py and lanes.py)."""

from __future__ import annotations

import json
import random
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from attnplan.scheduling.bounds import team_lower_bound
from attnplan.check import check_plan
from attnplan.cli import main
from attnplan.errors import InfeasibleError, InputError
from attnplan.io import load_plan, plan_from_data, plan_to_data, problem_from_data
from attnplan.model import Attention
from attnplan.planning.planner import solve
from reference import brute_force_team_makespan

EXAMPLE = Path(__file__).parents[2] / "examples" / "team12.yaml"


def _random_instance(rng: random.Random) -> dict:
    """Integer data: 2-3 robots of 1-2 segments, 2-3 operators with skills, maybe a break."""
    skills = ["arm", "drone"]
    team = []
    for k in range(rng.randint(2, 3)):
        op = {"name": f"o{k}", "skills": rng.sample(skills, rng.randint(0, 2))}
        if rng.random() < 0.5:
            cut = rng.randint(2, 8)
            op["available"] = [[0, cut], [cut + rng.randint(1, 6), 200]]
        team.append(op)
    team[0]["skills"] = skills  # someone can watch everything
    team[0].pop("available", None)
    robots = []
    for i in range(rng.randint(2, 3)):
        length, position, critical = rng.randint(8, 14), rng.randint(0, 2), []
        for _ in range(rng.randint(1, 2)):
            width = rng.randint(1, 3)
            if position + width > length:
                break
            entry = [position, position + width]
            if rng.random() < 0.4:
                entry = {"span": entry, "skill": rng.choice(skills)}
                if rng.random() < 0.4 and sum(1 for o in team if entry["skill"] in o["skills"]) >= 2:
                    entry["operators"] = 2
            critical.append(entry)
            position += width + rng.randint(1, 3)
        robot = {"name": f"r{i}", "length": length, "critical": critical}
        if rng.random() < 0.3:
            robot["type"] = rng.choice(skills)
        robots.append(robot)
    return {"operators": team, "switch_time": rng.choice([0, 0, 1]), "robots": robots}


def _reference(problem) -> float:
    robots = [
        (r.length, r.speed, list(r.critical), [(r.skills_for(k), r.need(k).operators) for k in range(len(r.critical))])
        for r in problem.robots
    ]
    team = [(o.skills, o.available) for o in problem.team]
    return brute_force_team_makespan(robots, team, problem.switch_time)


@pytest.mark.slow
def test_exact_matches_brute_force_and_greedy_is_valid():
    rng = random.Random(5)
    solved = 0
    while solved < 12:
        data = _random_instance(rng)
        try:
            problem = problem_from_data(data)
        except InputError:
            continue  # e.g. a skill only the busy operators have: refused up front
        try:
            optimum = _reference(problem)
        except Exception:  # pragma: no cover - the reference handles every instance
            raise
        if optimum == float("inf"):
            with pytest.raises(InfeasibleError):
                solve(problem, "exact", time_limit=5, workers=1)
            continue
        exact = solve(problem, "exact", time_limit=10, workers=1)
        greedy = solve(problem, "greedy", time_limit=1)
        assert check_plan(problem, exact) == [], data
        assert check_plan(problem, greedy) == [], data
        assert exact.makespan == pytest.approx(optimum, abs=1e-6), data
        assert exact.status == "optimal", data
        assert greedy.makespan >= optimum - 1e-9
        assert team_lower_bound(problem).value <= optimum + 1e-9, data
        solved += 1


@pytest.mark.slow
def test_example_mission_is_optimal_and_beside_identical_operators():
    """The example's optimum is 80 s (bench/results/team.md: exact proves it in about 2 s).
    The plan's makespan is asserted, not how soon the solver proves it: exact starts from the
    greedy schedule, so it holds 80 s at once, and the time limit only bounds the proof."""
    problem = problem_from_data(yaml.safe_load(EXAMPLE.read_text()))
    assert len(problem.team) == 3 and len(problem.robots) == 12
    named = solve(problem, "exact", time_limit=60, workers=2)
    assert check_plan(problem, named) == []
    assert named.makespan == pytest.approx(80.0)
    assert team_lower_bound(problem).value <= named.lower_bound <= named.makespan + 1e-9
    identical = replace(problem, team=(), robots=tuple(replace(r, type=None, needs=tuple(replace(n, skill=None) for n in r.needs)) for r in problem.robots))
    plain = solve(identical, "exact", time_limit=60, workers=2)
    assert check_plan(identical, plain) == []
    # Skills and shifts only take options away: never shorter than identical operators.
    assert named.makespan >= plain.makespan - 1e-9


def _small():
    return problem_from_data({
        "operators": [{"name": "ana", "skills": ["drone", "arm"], "available": [[0, 30], [40, 200]]}, {"name": "ben", "skills": ["arm"]}],
        "robots": [
            {"name": "d1", "type": "drone", "length": 30, "critical": [[5, 10]]},
            {"name": "a1", "length": 30, "critical": [[2, 6], {"span": [10, 15], "skill": "arm", "operators": 2}]},
        ],
    })


def test_checker_refutes_wrong_skill_count_shift_and_team():
    problem = _small()
    plan = solve(problem, "greedy")
    assert check_plan(problem, plan) == []
    ana, ben = 0, 1
    # The drone robot watched by ben, who has no drone skill.
    swapped = replace(plan, attention=tuple(replace(a, operator=ben) if a.robot == "d1" else a for a in plan.attention))
    assert any(v.kind == "skill" and "ben" in v.message and "drone" in v.message for v in check_plan(problem, swapped))
    # One of the two operators of a1's second segment dropped.
    dropped = replace(plan, attention=tuple(a for a in plan.attention if not (a.robot == "a1" and a.start >= 9 and a.operator == ben)))
    assert any("needs 2 operators at once" in v.message for v in check_plan(problem, dropped))
    # The same operator twice does not count as two.
    doubled = replace(dropped, attention=dropped.attention + tuple(a for a in dropped.attention if a.robot == "a1" and a.start >= 9))
    assert any("needs 2 operators at once" in v.message for v in check_plan(problem, doubled))
    # ana during her break: the same plan for operators whose ana is off from t=7.
    ana_off = replace(problem.team[ana], available=((0.0, 7.0), (40.0, 200.0)))
    late = replace(problem, team=(ana_off, problem.team[ben]))
    found = check_plan(late, replace(plan, team=late.team))
    assert any(v.kind == "shift" and "ana" in v.message for v in found)
    # A plan for other operators.
    assert any("operators" in v.message for v in check_plan(late, plan))
    # Entries naming an operator that is not there.
    ghost = replace(plan, attention=plan.attention + (Attention(7, "d1", 5, 10),))
    assert any("not in 0..1" in v.message for v in check_plan(problem, ghost))


def test_plan_file_names_operators_and_round_trips(tmp_path):
    problem = _small()
    plan = solve(problem, "exact", time_limit=5)
    data = json.loads(json.dumps(plan_to_data(plan)))
    assert {a["operator"] for a in data["attention"]} <= {"ana", "ben"}
    assert data["operators"][0] == {"name": "ana", "skills": ["arm", "drone"], "available": [[0.0, 30.0], [40.0, 200.0]]}
    again = plan_from_data(data)
    assert again.team == plan.team and again.attention == plan.attention
    assert check_plan(problem, again) == []
    data["attention"][0]["operator"] = "zed"
    with pytest.raises(InputError, match="attention\\[0\\]: operator: 'zed' is not one of the plan's operators"):
        plan_from_data(data)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d["robots"][0].update(type="boat"), "robots[0] (d1): critical segment [5, 10]: asks for skill(s) boat; no operator has them all"),
        (lambda d: d["robots"][1]["critical"][1].update(operators=3), "asks for 3 operators with skill(s) arm, but only 2 can watch it (ana, ben)"),
        (lambda d: d["operators"][0].update(available=[[0, 3]]), "robots[0] (d1): critical segment [5, 10]: needs 1 operator(s) with skill(s) drone on shift together for 5 s after t=5, and their shifts never allow it"),
        (lambda d: d["operators"].append({"name": "ana"}), "operators[2]: name: 'ana' is also the name of operators[0]"),
        (lambda d: d["operators"][1].update(available=[[5, 2]]), "operators[1] (ben): available[0]: [5, 2] must end after it starts"),
        (lambda d: d["operators"][1].update(available=[]), "operators[1] (ben): available: must list at least one shift"),
        (lambda d: d["operators"][1].update(skills="arm"), "operators[1] (ben): skills: must be a list"),
        (lambda d: d["robots"][1]["critical"][1].update(operators=0), "operators: must be >= 1, not 0"),
        (lambda d: d["robots"][1]["critical"].append({"span": [15, 17], "skill": "drone"}), "segments with different skills or counts must not touch"),
    ],
)
def test_bad_team_input_is_refused_naming_robot_segment_and_skill(tmp_path, capsys, change, message):
    data = {
        "operators": [{"name": "ana", "skills": ["drone", "arm"]}, {"name": "ben", "skills": ["arm"]}],
        "robots": [
            {"name": "d1", "type": "drone", "length": 30, "critical": [[5, 10]]},
            {"name": "a1", "length": 30, "critical": [[2, 6], {"span": [10, 15], "skill": "arm", "operators": 2}]},
        ],
    }
    change(data)
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["solve", str(path), "-o", str(tmp_path / "plan.json"), "-q"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "plan.json").exists()


def test_identical_operators_refuse_skills(tmp_path, capsys):
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump({"operators": 2, "robots": [{"name": "a", "length": 9, "critical": [{"span": [1, 2], "skill": "arm"}]}]}))
    assert main(["solve", str(path), "-q"]) == 2
    assert "asks for skill(s) arm, but the 2 operators are identical" in capsys.readouterr().err


def test_shifts_too_short_in_all_is_infeasible_exit_3(tmp_path, capsys):
    # Each stay fits a shift alone, but together they need 8 s of ana's 5.
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump({
        "operators": [{"name": "ana", "skills": ["arm"], "available": [[0, 5]]}],
        "robots": [{"name": f"r{i}", "type": "arm", "length": 10, "critical": [[0, 4]]} for i in range(2)],
    }))
    assert main(["solve", str(path), "-q"]) == 3
    err = capsys.readouterr().err
    assert "infeasible" in err and "ana" in err and "Traceback" not in err


def test_count_two_with_identical_operators():
    problem = problem_from_data({"operators": 2, "robots": [
        {"name": "a", "length": 10, "critical": [{"span": [2, 6], "operators": 2}]},
        {"name": "b", "length": 10, "critical": [[2, 6]]},
    ]})
    plan = solve(problem, "exact", time_limit=5)
    assert check_plan(problem, plan) == []
    # a's stay takes both operators: b waits for it (or a for b).
    assert plan.makespan == pytest.approx(14.0)
    assert plan.status == "optimal"


@pytest.mark.slow
def test_cli_solve_check_show_example(tmp_path):
    out = tmp_path / "plan.json"
    assert main(["solve", str(EXAMPLE), "-o", str(out), "--solver", "greedy", "-q"]) == 0
    assert main(["check", str(EXAMPLE), str(out)]) == 0
    plan = load_plan(out)
    assert {plan.team[a.operator].name for a in plan.attention} <= {"ana", "ben", "cleo"}
    assert main(["show", str(out), "--what", "timeline", "-o", str(tmp_path / "t.png")]) == 0


@pytest.mark.slow
def test_workspace_modes_schedule_with_the_team(tmp_path, capsys):
    data = {
        "operators": [{"name": "ana", "skills": ["drone"], "available": [[0, 12], [20, 500]]}, {"name": "ben", "skills": ["arm"]}],
        "workspace": {"width": 12, "height": 8, "collisions": False, "dangerous": [[4, 0, 7, 7]]},
        "robots": [
            {"name": "d1", "type": "drone", "start": [0, 1], "goal": [11, 1]},
            {"name": "d2", "type": "drone", "start": [0, 4], "goal": [11, 4]},
            {"name": "a1", "type": "arm", "start": [0, 6], "goal": [11, 6]},
        ],
    }
    path = tmp_path / "ws.yaml"
    path.write_text(yaml.safe_dump(data))
    for mode in ("none", "joint"):
        out = tmp_path / f"{mode}.json"
        assert main(["solve", str(path), "--replan", mode, "-o", str(out), "-q", "--time-limit", "2"]) == 0
        assert main(["check", str(path), str(out)]) == 0
        plan = load_plan(out)
        # The two drones share ana alone, around her break: never both inside at once.
        drones = [a for a in plan.attention if a.robot.startswith("d")]
        assert {plan.team[a.operator].name for a in drones} == {"ana"}
    data["robots"][2]["type"] = "boat"
    path.write_text(yaml.safe_dump(data))
    assert main(["solve", str(path), "-q"]) == 2
    assert "robots[2] (a1): type: no operator has the skill 'boat'" in capsys.readouterr().err
    data["robots"][2]["type"] = "arm"
    data["workspace"]["collisions"] = True
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "bodies.json"
    assert main(["solve", str(path), "-o", str(out), "-q", "--time-limit", "5"]) == 0
    assert main(["check", str(path), str(out)]) == 0
