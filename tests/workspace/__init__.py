"""Tests of attnplan.workspace: grids, maps, routes, zones, scenario files."""
