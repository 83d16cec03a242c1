"""Tests of attnplan.execution: simulation, the controller, links, the console."""
