"""Smooth test paths written as CSV files (t,x,y,z; s, m, NED), all starting at the
robot's initial position (0.5, 0, 0), at most 0.3 m/s, turning on radii >= 0.3 m."""

import numpy as np


def circle(t):
    """Descending circle, radius 0.4 m about (0.1, 0), 0.2 m/s, 0.05 m/s down."""
    w = 0.5
    return np.stack([0.1 + 0.4 * np.cos(w * t), 0.4 * np.sin(w * t), 0.05 * t], axis=1)


def weave(t):
    """Forward at 0.2 m/s weaving +-0.3 m sideways, rising and sinking 0.3 m."""
    return np.stack([0.5 + 0.2 * t, 0.3 * np.sin(0.4 * t), 0.15 * (1 - np.cos(0.2 * t))], axis=1)


def fast_circle(t):
    """Level circle of radius 0.5 m about (0, 0) at 0.3 m/s: the fastest case of the spec
    (the robot must bank steeply to turn it; see bench/envelope.py)."""
    w = 0.3 / 0.5
    return np.stack([0.5 * np.cos(w * t), 0.5 * np.sin(w * t), 0.0 * t], axis=1)


PATHS = {"circle": circle, "weave": weave, "fast_circle": fast_circle}


def write_csv(path, fn, duration, rate_hz=20.0):
    t = np.arange(0, duration + 1e-9, 1.0 / rate_hz)
    xyz = fn(t)
    with open(path, "w") as fh:
        fh.write("t,x,y,z\n")
        for ti, (x, y, z) in zip(t, xyz, strict=True):
            fh.write(f"{ti:.6f},{x:.9f},{y:.9f},{z:.9f}\n")
    return path
