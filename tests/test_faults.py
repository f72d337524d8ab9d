"""Faults: the plant's safe hold, supervision and restarts, message faults on the bus.
In-process checks of the cores first, then real processes over Zenoh."""
from __future__ import annotations

import numpy as np

from common.params import DT, INITIAL_STATE, RobotParams
from plant.core import PlantSimulator, SafeHold

P = RobotParams()


def test_safe_hold_levels_the_robot_and_holds_depth_and_heading():
    """From a moving, tilted, turning robot the safe hold alone brings it to rest level at
    the depth and heading it was engaged at, never beyond the limits."""
    x = np.array(INITIAL_STATE, dtype=float)
    x[2], x[3], x[4], x[5] = 0.4, 0.25, -0.15, 0.5  # depth, roll, pitch, heading
    x[6], x[8], x[11] = 0.3, 0.1, 0.3  # surge, heave and yaw rates
    sim = PlantSimulator(P, x, DT)
    hold = SafeHold(P)
    hold.engage(x)
    umax = np.asarray(P.tau_max)
    for k in range(300):
        u = hold.inputs(sim.x)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= umax + 1e-12)
        sim.step(u, k * DT)
    eta, nu = sim.x[:6], sim.x[6:]
    assert abs(eta[2] - 0.4) < 0.01  # depth held
    assert abs(eta[3]) < 0.01 and abs(eta[4]) < 0.01  # level
    assert abs(eta[5] - 0.5) < 0.02  # heading held
    assert np.all(np.abs(nu) < 0.01)  # at rest


def test_safe_hold_inputs_are_finite_for_any_state():
    hold = SafeHold(P)
    rng = np.random.default_rng(3)
    hold.engage(np.zeros(12))
    for _ in range(200):
        x = rng.normal(scale=[5] * 3 + [1.4] * 3 + [3] * 6)
        u = hold.inputs(x)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= np.asarray(P.tau_max))
