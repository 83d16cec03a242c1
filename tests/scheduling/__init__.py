"""Tests of attnplan.scheduling: the planning core, its solvers and bounds."""
