"""Backstepping tracking controller (the paper's BSC baseline), derived in docs/backstepping.md.

A robot without a sway thruster cannot track a path by position feedback on all axes; the
route taken here: line-of-sight (LOS) guidance turns the horizontal path into a desired
heading (with side-slip compensation) and a desired surge speed (with along-track
correction); backstepping controllers track heading, surge speed and depth; roll and pitch
are held level. Each loop is a Lyapunov design on the model of common/model/dynamics.py
(M nu_dot = tau - C(nu) nu - D(nu) nu - g(eta)); derivatives of the virtual controls are
taken by finite differences over the control period (command-filtered backstepping).
No networking here: ``BacksteppingController.control(seq, x, path sample) -> tau``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from common.model.dynamics import coriolis, damping, restoring
from common.model.params import RobotParams


@dataclass(frozen=True)
class BacksteppingGains:
    """Gains (1/s unless noted) and guidance parameters."""

    k_psi: float = 1.0  #: heading error -> virtual yaw rate
    k_r: float = 4.0  #: yaw-rate error
    k_u: float = 2.0  #: surge-speed error
    k_s: float = 0.5  #: along-track error -> surge speed correction
    k_z: float = 1.0  #: depth error -> virtual heave velocity
    k_w: float = 4.0  #: heave-velocity error
    k_att: float = 2.0  #: roll/pitch angle -> virtual rate
    k_rate: float = 6.0  #: roll/pitch rate error
    lookahead_m: float = 0.3  #: LOS look-ahead distance, m
    u_max: float = 0.5  #: bound on the desired surge speed, m/s


#: the components of d_hat the controller cancels: the surge and heave forces. Not the
#: moments: on the 20 %-heavier robot (perfect state, helix, 40 s) cancelling them takes
#: the RMS error from 7.7 to 36 cm (the loops hold the target's attitude against a moment
#: estimate that lags); the sway force has no thruster.
CANCELLED = np.array([1.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def wrap(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


class BacksteppingController:
    """LOS guidance + backstepping heading, surge and depth loops, level roll and pitch."""

    def __init__(
        self, params: RobotParams, dt: float, gains: BacksteppingGains = BacksteppingGains()
    ):
        self.p = params
        self.dt = dt
        self.g = gains
        self.M = np.asarray(params.mass_diag, dtype=float)
        self.umax = np.asarray(params.tau_max, dtype=float)
        x = ca.SX.sym("x", 12)
        # n(x) = C(nu) nu + D(nu) nu + g(eta): tau_j = m_jj nu_dot_j + n_j
        self._n = ca.Function(
            "n", [x], [coriolis(params, x[6:]) + damping(params, x[6:]) + restoring(params, x[:6])]
        )
        self._prev: dict[str, float] = {}

    def _rate(self, name: str, value: float) -> float:
        """Finite-difference derivative of a virtual control over one period."""
        prev = self._prev.get(name)
        self._prev[name] = value
        return 0.0 if prev is None else (value - prev) / self.dt

    def control(self, x, x_target, d_hat=None) -> np.ndarray:
        """Generalised forces [X, Z, K, M, N] (N, N m) driving state x (12) onto the target
        state x_target (12: the feasible reference at this time), within the limits. The
        estimated disturbance ``d_hat`` (6, body frame) is cancelled in surge and heave
        (``CANCELLED``)."""
        g = self.g
        x = np.asarray(x, dtype=float)
        xt = np.asarray(x_target, dtype=float)
        n = np.asarray(self._n(x)).ravel()
        if d_hat is not None:
            n = n - np.asarray(d_hat, dtype=float) * CANCELLED
        phi, th, psi = x[3:6]
        u, v, w, p, q, r = x[6:]
        # position error in the body frame: surge and heave correct their own axis; the
        # sway error (no thruster) is steered out through the heading, LOS-like
        c, s = math.cos(psi), math.sin(psi)
        e_n, e_e, e_d = x[0] - xt[0], x[1] - xt[1], x[2] - xt[2]
        e_bx = c * e_n + s * e_e
        e_by = -s * e_n + c * e_e
        psi_d = xt[5] - math.atan2(e_by, g.lookahead_m)
        # heading: e1 = psi - psi_d, virtual r_d, e2 = r - r_d (V = e1^2/2 + e2^2/2)
        e1 = wrap(psi - psi_d)
        r_d = xt[11] - g.k_psi * e1
        N = self.M[5] * (self._rate("r_d", r_d) - g.k_r * (r - r_d) - e1) + n[5]
        # surge speed: u_d from the target's surge and the along-track error
        u_d = float(np.clip(xt[6] - g.k_s * e_bx, -g.u_max, g.u_max))
        X = self.M[0] * (self._rate("u_d", u_d) - g.k_u * (u - u_d)) + n[0]
        # heave: w_d from the target's heave and the body-z position error
        e_bz = e_d  # near level; exact enough for a correction term
        w_d = xt[8] - g.k_z * e_bz
        Z = self.M[2] * (self._rate("w_d", w_d) - g.k_w * (w - w_d) - e_bz) + n[2]
        # roll and pitch onto the target's attitude (level if the target is level)
        e_phi, e_th = phi - xt[3], th - xt[4]
        p_d, q_d = xt[9] - g.k_att * e_phi, xt[10] - g.k_att * e_th
        K = self.M[3] * (self._rate("p_d", p_d) - g.k_rate * (p - p_d) - e_phi) + n[3]
        Mq = self.M[4] * (self._rate("q_d", q_d) - g.k_rate * (q - q_d) - e_th) + n[4]
        tau = np.array([X, Z, K, Mq, N])
        return np.clip(np.nan_to_num(tau), -self.umax, self.umax)


class BacksteppingAgent:
    """The BSC as a controller with the same ``plan`` interface as the centralised MPC:
    it tracks the first sample of the reference window (the target at time t)."""

    def __init__(
        self,
        params: RobotParams,
        dt: float,
        gains: BacksteppingGains = BacksteppingGains(),
        name: str = "bsc",
    ):
        self.name = name
        self.ctrl = BacksteppingController(params, dt, gains)

    def plan(self, seq: int, x0, window, disturbance=None):
        import time

        from .core import Plan

        t0 = time.perf_counter()
        x0 = np.asarray(x0, dtype=float)
        d_hat = None if disturbance is None else disturbance.force
        tau = self.ctrl.control(x0, window.x_ref[0], d_hat)
        ms = (time.perf_counter() - t0) * 1e3
        return Plan(self.name, seq, 0, tau, x0[None, :], ms, "ok", 0)


def backstepping(name: str, params: RobotParams, settings) -> BacksteppingAgent:
    """The registry's factory of the backstepping baseline."""
    return BacksteppingAgent(params, settings.dt, name=name)
