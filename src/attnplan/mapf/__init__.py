"""Many robots on one map: discrete MAPF (PIBT, LaCAM), the temporal plan graph, improvement."""
