"""Experiments: the paper's Table I protocol."""
