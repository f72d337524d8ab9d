"""A PD baseline: the target's inputs plus proportional-derivative feedback on its error.

The simplest controller worth comparing with: no prediction, no exchange. At each step it
applies the feasible target's input u_ref(k) (feed-forward) plus, on each actuated axis, a
PD term on the error to the target state x_ref(k): the position error resolved in the body
frame for surge and heave, the angle errors for roll, pitch and yaw, and the matching
velocity errors. The gains place each axis's natural frequency (critically damped) on its
mass including added mass. The sway error has no actuator and is left to the target's
inputs. It is also the worked example of adding a controller: this module plus one line in
``common.control.registry``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from common.model.dynamics import rotation_matrix
from common.model.params import ACTUATED_INDEX, RobotParams

from .core import Plan

#: natural frequencies of the surge, heave, roll, pitch and yaw loops, rad/s. Measured on
#: the helix's feasible target (ideal model, perfect state, 40 s): 0.02 cm RMS from 10 s on;
#: a yaw loop at 1.5 rad/s lets the uncontrolled sway drift (0.2 m RMS)
OMEGA = (2.0, 2.0, 4.0, 4.0, 3.0)


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


class PDController:
    """``plan(seq, x0, window)`` -> a one-sample Plan of [X, Z, K, M, N]."""

    def __init__(self, params: RobotParams, name: str = "pd", omega=OMEGA):
        self.name = name
        m = np.asarray(params.mass_diag)[[0, 2, 3, 4, 5]]  # X, Z, K, M, N axes
        w = np.asarray(omega, dtype=float)
        self.kp, self.kd = m * w**2, 2.0 * m * w
        self.umax = np.asarray(params.tau_max, dtype=float)

    def control(self, x, x_target, u_target, d_hat=None) -> np.ndarray:
        """The inputs [X, Z, K, M, N] for state x (12) and the target's state and input;
        the estimated disturbance ``d_hat`` (6) is cancelled on the actuated axes."""
        x, xt = np.asarray(x, dtype=float), np.asarray(x_target, dtype=float)
        phi, theta, psi = x[3:6]
        R = rotation_matrix(phi, theta, psi)  # body -> NED; its transpose: NED -> body
        e_body = R.T @ (xt[:3] - x[:3])
        err = np.array([e_body[0], e_body[2], _wrap(xt[3] - phi), _wrap(xt[4] - theta)])
        err = np.append(err, _wrap(xt[5] - psi))
        vel_err = xt[[6, 8, 9, 10, 11]] - x[[6, 8, 9, 10, 11]]
        u = np.asarray(u_target, dtype=float) + self.kp * err + self.kd * vel_err
        if d_hat is not None:
            u = u - np.asarray(d_hat, dtype=float)[list(ACTUATED_INDEX)]
        return np.clip(np.nan_to_num(u), -self.umax, self.umax)

    def plan(self, seq: int, x0, window, disturbance=None) -> Plan:
        t0 = time.perf_counter()
        x0 = np.asarray(x0, dtype=float)
        d_hat = None if disturbance is None else disturbance.force
        u = self.control(x0, window.x_ref[0], window.u_ref[0], d_hat)
        ms = (time.perf_counter() - t0) * 1e3
        return Plan(self.name, seq, 0, u, x0[None, :], ms, "ok", 0)


def pd_controller(name: str, params: RobotParams, settings) -> PDController:
    """The registry's factory of the PD baseline."""
    return PDController(params, name)
