"""Tests of attnplan.plotting: figures, animations and the HTML viewer."""
