"""Tests of attnplan.mapf: discrete MAPF, fixed routes, the temporal plan graph."""
