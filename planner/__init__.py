"""The online planner: the controllers' target, a window ahead of the plant at a time."""
