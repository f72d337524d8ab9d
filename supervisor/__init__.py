"""launch.py's side of a run: start, watch, restart and stop its processes; summarise it."""
