"""Tests of attnplan.experiments: sweeps, the results store, engines, Table I."""
