"""Grid workspaces (the paper's Problem 2): maps, shortest paths, critical segments of paths."""
