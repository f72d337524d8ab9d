"""The state and disturbance estimator: an extended Kalman filter on the nominal model.

The filter's state is ``s = [x (12), d (6)]``: the robot's pose and body velocity, and a
generalised disturbance force d (body frame, N and N m) added to the thrusters' force in
the model, ``M nu_dot + C nu + D nu + g = tau + d``. d is a random walk: it absorbs what
the model lacks, a force from the oil and the model's own error alike (a heavier robot,
other damping, a lagging thruster), which is what offset-free MPC needs to know.

Each step (``step``): predict over DT with the model (RK4, the controllers' integrator)
and the force commanded over the step, then update with whatever sensors sampled. The
Jacobian of the prediction is CasADi's, exact. With the pose and all body velocities
measured (the default suite), all six components of d are observable; with fewer
sensors, fewer (docs/conditions.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from common.model.dynamics import NTAU, NX, dynamics_function, rk4
from common.model.params import RobotParams
from common.model.sensors import HEADING, Sensor, wrap_angle

NS = NX + NTAU  #: the filter's state dimension

#: the model's process noise is a generalised force acting with the thrusters' (its
#: effect on pose and velocity, and their correlation, through the model's Jacobian
#: with respect to the force). Its standard deviation per component [X, Y, Z, K, M, N]
#: is a floor, N and N m ...
FORCE_NOISE = (0.5, 0.5, 0.5, 0.05, 0.05, 0.05)
#: ... plus this fraction of the inertial force of the step before, |m_jj delta_nu_j / DT|
#: (the estimated velocities' change: how hard the robot really accelerates): a 20 % error
#: in a mass or inertia is a 20 % error of the force that accelerates it, so the error of a
#: hard acceleration goes to the velocity and not into d_hat
MODEL_UNCERTAINTY = 0.3
#: and a small floor of each state's own, pose (m, rad) and velocity (m/s, rad/s), per step
Q_STD_X = (1e-5,) * 6 + (1e-4,) * 6
#: how fast d_hat follows a changing force, rad/s, per component [X, Y, Z, K, M, N]: with
#: exact velocities the disturbance's random walk of standard deviation
#: ``bandwidth * sigma_nu * m_jj`` per step gives d_hat about this bandwidth (less with
#: noisy sensors). Forces are followed fast (the paper's 5 N at 1 rad/s with a small lag);
#: moments slowly: the roll, pitch and yaw loops are fast and their inertias uncertain,
#: and a moment estimate as fast as them turns an inertia error (a force proportional to
#: the acceleration) into a destabilising feedback; a slow one takes the steady part.
D_BANDWIDTH = (2.0, 2.0, 2.0, 1.0, 1.0, 1.0)
#: the initial uncertainty of what no sensor gives at the first step (pose, m and rad;
#: velocity, m/s and rad/s), and of d (N, N m)
P0_UNMEASURED = (0.1,) * 3 + (0.05,) * 3 + (0.05,) * 6
P0_D = (1.0,) * 3 + (0.02,) * 3
#: the smallest measurement noise the filter assumes, per unit: an ideal (noise-free)
#: sensor still gets a positive variance
SIGMA_FLOOR = 1e-5


@dataclass
class Estimate:
    x: np.ndarray  #: (12,) pose and body velocity
    d: np.ndarray  #: (6,) generalised disturbance force, body frame
    sigma: np.ndarray  #: (18,) standard deviations of x and d


class DisturbanceEKF:
    """EKF over [x, d] with the nominal model ``params`` (see the module docstring)."""

    def __init__(self, params: RobotParams, dt: float, substeps: int, sensors: tuple[Sensor, ...]):
        self.sensors = {s.name: s for s in sensors}
        f = dynamics_function(params)
        s = ca.SX.sym("s", NS)
        tau = ca.SX.sym("tau", NTAU)
        xn = rk4(lambda xx, tt: f(xx, tt), s[:NX], tau + s[NX:], dt, substeps)
        sn = ca.vertcat(xn, s[NX:])
        jac = [ca.jacobian(sn, s), ca.jacobian(xn, tau)]
        self._f = ca.Function("ekf_predict", [s, tau], [sn, *jac])
        self.mass = np.asarray(params.mass_diag, dtype=float)
        self.dt = dt
        # the disturbance's random walk: its bandwidth against the velocity noise that
        # the force floor makes (module docstring)
        sigma_nu = np.asarray(FORCE_NOISE) * dt / self.mass
        q_d = np.asarray(D_BANDWIDTH) * sigma_nu * self.mass
        self.Q = np.diag(np.square(np.concatenate([Q_STD_X, q_d])))
        self.s: np.ndarray | None = None
        self.P: np.ndarray | None = None

    @property
    def started(self) -> bool:
        return self.s is not None

    def start(self, readings: dict, prior_x) -> None:
        """Start from the first readings; what they do not give from ``prior_x``."""
        self.s = np.concatenate([np.asarray(prior_x, dtype=float), np.zeros(NTAU)])
        # every state starts uncertain; the measured ones at their sensor's noise
        var = np.square(np.concatenate([P0_UNMEASURED, P0_D]))
        for name, y in readings.items():
            sensor = self.sensors[name]
            for j, i in enumerate(sensor.indices):
                self.s[i] = y[j]
                var[i] = max(sensor.sigma[j], SIGMA_FLOOR) ** 2
        self.P = np.diag(var)
        self._inertial = np.zeros(6)

    def step(self, tau, readings: dict) -> Estimate:
        """Predict over one step with the commanded force ``tau`` (6), then update with
        ``readings`` (sensor name -> values)."""
        nu_before = self.s[6:NX].copy()
        sn, A, G = self._f(self.s, np.asarray(tau, dtype=float))
        s_pred = np.asarray(sn, dtype=float).ravel()
        if np.all(np.isfinite(s_pred)):
            A, G = np.asarray(A, dtype=float), np.asarray(G, dtype=float)
            w = np.asarray(FORCE_NOISE) + MODEL_UNCERTAINTY * np.abs(self._inertial)
            Q = self.Q.copy()
            Q[:NX, :NX] += (G * w**2) @ G.T
            self.s = s_pred
            self.P = A @ self.P @ A.T + Q
        else:  # the model left its domain (a wild estimate): keep the pose, widen it
            self.P = self.P + self.Q * 100
        self.update(readings)
        self._inertial = self.mass * (self.s[6:NX] - nu_before) / self.dt
        return self.estimate()

    def update(self, readings: dict) -> None:
        for name, y in readings.items():
            sensor = self.sensors.get(name)
            if sensor is not None:
                self._update_one(sensor, np.asarray(y, dtype=float))

    def _update_one(self, sensor: Sensor, y: np.ndarray) -> None:
        idx = list(sensor.indices)
        innov = y - self.s[idx]
        if HEADING in sensor.indices:
            j = sensor.indices.index(HEADING)
            innov[j] = wrap_angle(innov[j])
        R = np.diag(np.square(np.maximum(sensor.sigma, SIGMA_FLOOR)))
        S = self.P[np.ix_(idx, idx)] + R
        PHt = self.P[:, idx]
        K = np.linalg.solve(S, PHt.T).T
        self.s = self.s + K @ innov
        # Joseph form: P stays symmetric and positive definite
        IKH = np.eye(NS)
        IKH[:, idx] -= K
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T
        self.P = 0.5 * (self.P + self.P.T)

    def estimate(self) -> Estimate:
        sigma = np.sqrt(np.maximum(np.diag(self.P), 0.0))
        return Estimate(self.s[:NX].copy(), self.s[NX:].copy(), sigma)
