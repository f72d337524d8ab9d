"""The five subsystem controllers (surge, heave, roll, pitch, yaw) and their process wrapper."""
