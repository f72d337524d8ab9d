"""The robot: its parameters, its 6-DOF dynamics in oil, thrust allocation, disturbances."""
