"""Disturbances on the robot: generalised forces (6, body frame) as functions of time."""

from __future__ import annotations

import math

import numpy as np


def no_disturbance(t: float) -> np.ndarray:
    return np.zeros(6)


def paper_disturbance(t: float) -> np.ndarray:
    """Section 5.3: w(t) = [5 sin t, 5 cos t, 5 sin t] N, taken as body-frame forces on
    surge, sway and heave (the paper does not say which frame)."""
    return np.array([5 * math.sin(t), 5 * math.cos(t), 5 * math.sin(t), 0.0, 0.0, 0.0])


DISTURBANCES = {"none": no_disturbance, "paper": paper_disturbance}
