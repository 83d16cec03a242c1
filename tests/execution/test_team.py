"""Executing plans with named operators: skills, shifts and counts at run time, confirmations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from attnplan.cli import main
from attnplan.execution.arbiter import AttentionArbiter, AttentionRecord
from attnplan.execution.controller import ControllerOptions
from attnplan.execution.robot import FaultModel
from attnplan.execution.simulate import Confirmations, run_plan, simulate, unconfirmed_entries
from attnplan.io import problem_from_data
from attnplan.model import Distribution, Operator
from attnplan.planning.planner import solve

EXAMPLE = Path(__file__).parents[2] / "examples" / "team12.yaml"


def _team():
    return (Operator("ana", frozenset({"drone"}), ((0.0, 10.0), (20.0, 100.0))), Operator("ben", frozenset({"arm"})), Operator("cleo", frozenset({"arm", "drone"})))


def test_arbiter_grants_only_able_operators_on_shift_and_whole_counts():
    arbiter = AttentionArbiter(3, team=_team())
    # A drone stay of 5 s at t=7 does not fit ana's shift (she leaves at 10): cleo takes it.
    arbiter.request("d", 0, priority=(0, 0), now=7.0, able=(0, 2), count=1, duration=5.0)
    assert [g.operators for g in arbiter.grant_ready(7.0)] == [[2]]
    # Two arm operators at once: only ben is left able (cleo is busy), so it waits whole.
    arbiter.request("a", 0, priority=(1, 1), now=7.0, able=(1, 2), count=2, duration=3.0)
    assert arbiter.grant_ready(7.0) == []
    arbiter.release("d", 12.0)
    (grant,) = arbiter.grant_ready(12.0)
    assert sorted(grant.operators) == [1, 2] and grant.confirmed
    assert arbiter.max_supervised == 2


def test_shift_grace_lets_an_operator_finish_a_stay_just_past_the_shift():
    arbiter = AttentionArbiter(3, team=_team(), shift_grace=2.0)
    arbiter.request("d", 0, priority=(0, 0), now=7.0, able=(0,), count=1, duration=4.0)  # ends at 11, ana leaves at 10
    assert [g.operators for g in arbiter.grant_ready(7.0)] == [[0]]
    arbiter.release("d", 11.0)
    arbiter.request("e", 0, priority=(0, 0), now=9.0, able=(0,), count=1, duration=4.0)  # would end at 13: beyond the grace
    assert arbiter.grant_ready(9.0) == []


def test_arbiter_confirmation_lapse_reoffer_and_log():
    arbiter = AttentionArbiter(3, team=_team(), confirm_timeout=4.0)
    arbiter.request("a", 0, priority=(0, 0), now=0.0, able=(1, 2), count=1, duration=3.0)
    (grant,) = arbiter.grant_ready(0.0)
    first = grant.operators[0]
    assert not grant.confirmed
    assert arbiter.confirm(0, "a", 0, 1.0) is not None  # ana was not offered it: refused, with a reason
    assert arbiter.next_offer_deadline() == pytest.approx(4.0)
    assert arbiter.expire_offers(3.9) == []
    assert arbiter.expire_offers(4.0) == [grant]
    (second,) = grant.operators
    assert second != first and not grant.confirmed  # offered to the other able operator
    assert arbiter.confirm(second, "a", 0, 5.5) is None and grant.confirmed
    arbiter.entered("a", 5.5)
    arbiter.release("a", 9.0)
    lapsed, taken = arbiter.log
    assert (lapsed.operator, lapsed.dropped, lapsed.confirmed) == (first, True, None)
    assert (taken.operator, taken.offered, taken.confirmed, taken.entered, taken.exited) == (second, 4.0, 5.5, 5.5, 9.0)
    # Only the confirmed operator supervised, from its confirmation.
    assert [(a.operator, a.start, a.end) for a in arbiter.attention] == [(second, 5.5, 9.0)]


def test_all_offers_lapse_and_the_robot_waits_outside_for_its_turn():
    team = (Operator("ben", frozenset({"arm"})),)
    arbiter = AttentionArbiter(1, team=team, confirm_timeout=2.0)
    arbiter.request("a", 0, priority=(0, 0), now=0.0, able=(0,), count=1, duration=1.0)
    arbiter.grant_ready(0.0)
    arbiter.expire_offers(2.0)  # ben lapsed, and is the only one: offered to him again
    assert arbiter.grants["a"].operators == [0] and arbiter.grants["a"].offered_at[0] == 2.0


@pytest.fixture(scope="module")
def team_plan():
    problem = problem_from_data(yaml.safe_load(EXAMPLE.read_text()))
    return solve(problem, "greedy", time_limit=1)


@pytest.mark.slow
def test_runs_with_confirmations_never_enter_unconfirmed(team_plan):
    confirmations = Confirmations(Distribution.lognormal(2.0, 0.5), miss=0.1)
    report = simulate(
        team_plan, 6, FaultModel(speed_noise=0.1), seed=3, options=ControllerOptions(confirm_timeout=5.0), confirmations=confirmations,
    )
    summary = report.summary()
    assert summary["completed"] == 6
    assert summary["violations"] == 0 and summary["unconfirmed_entries"] == 0
    assert summary["lapsed_offers"] > 0  # missed offers happened and were re-offered
    assert 1.0 < summary["median_confirm_delay"] < 3.0
    for run in report.runs:
        for record in run.execution.log:
            if record.entered is not None:
                assert record.confirmed is not None and record.confirmed <= record.entered + 1e-9
        # Skills held at run time: every attention entry's operator can watch its robot.
        for a in run.attention:
            robot = next(r for r in team_plan.robots if r.name == a.robot)
            assert any(team_plan.team[a.operator].can_watch(robot.skills_for(k)) for k in range(len(robot.critical)))


def test_unconfirmed_entries_are_found_from_the_log_independently(team_plan):
    run = run_plan(team_plan, rng=np.random.default_rng(0), options=ControllerOptions(confirm_timeout=5.0), confirmations=Confirmations(Distribution("constant", 1.0, 1.0)))
    assert unconfirmed_entries(team_plan, run.policies, run.execution.log) == ()
    # The same motion with every confirmation moved after the robot's entry is caught.
    late = tuple(
        AttentionRecord(r.robot, r.segment, r.operator, r.requested, r.offered, None if r.confirmed is None else r.confirmed + 50.0, r.entered, r.exited, r.dropped)
        for r in run.execution.log
    )
    found = unconfirmed_entries(team_plan, run.policies, late)
    assert found and "confirmed" in found[0]


def test_replan_keeps_the_team_and_reserves_observed_delays(team_plan):
    run = run_plan(
        team_plan, FaultModel(speed_noise=0.3), rng=np.random.default_rng(2),
        options=ControllerOptions(confirm_timeout=5.0, replan_threshold=1.0), confirmations=Confirmations(Distribution("constant", 3.0, 3.0)),
    )
    assert run.completed and run.execution.replans > 0


def test_cli_simulate_confirm_delay(tmp_path, capsys, team_plan):
    from attnplan.io import write_plan

    path = tmp_path / "plan.json"
    write_plan(team_plan, path)
    assert main(["simulate", str(path), "--runs", "3", "--confirm-delay", "uniform:0.5,1.5", "--confirm-miss", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "robots inside a segment without confirmed operators 0" in out
    assert main(["simulate", str(path), "--confirm-delay", "lognormal:0,1"]) == 2
    err = capsys.readouterr().err
    assert "--confirm-delay" in err and "median > 0" in err and "Traceback" not in err
