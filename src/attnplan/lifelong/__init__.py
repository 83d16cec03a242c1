"""Lifelong missions: tasks that keep arriving, planned with a receding horizon under the
operators' attention (problem.py: the inputs; planner.py: the planner; run.py: a run and its
record)."""

RUN_FORMAT = "attnplan.lifelong-run/1"  # a run's record: written by run.py, read by check_lifelong.py
