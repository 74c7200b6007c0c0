"""A robot of a run: the planner (pure) and the agent process that drives it over Zenoh."""
