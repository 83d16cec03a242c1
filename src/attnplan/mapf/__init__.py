"""Many robots on one map: discrete MAPF (``discrete``: LaCAM over PIBT, LNS, the operators'
repair), fixed routes (``fixed``), the temporal plan graph (``tpg``) and its timing (``schedule``)."""
