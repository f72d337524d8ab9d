"""The plant: the simulated robot, its thrusters and the disturbance; owner of the clock."""
