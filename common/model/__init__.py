"""The robot: its parameters, its 6-DOF dynamics in oil, and the thrust allocation."""
