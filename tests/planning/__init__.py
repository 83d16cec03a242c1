"""Tests of attnplan.planning: the application layer, re-planning, robust plans, shared maps."""
