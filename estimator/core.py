"""The state and disturbance estimator: an extended Kalman filter on the nominal model.

The filter's state is ``s = [x (12), d (6), d_rate (6)]``: the robot's pose and body
velocity, a generalised disturbance force d (body frame, N and N m) added to the
thrusters' force in the model, ``M nu_dot + C nu + D nu + g = tau + d``, and its rate of
change.

d absorbs what the model lacks, a force from the oil and the model's own error alike (a
heavier robot, other damping, a lagging thruster), which is what offset-free MPC needs to
know. d moves with its rate and by a random walk of its own; the rate is a random walk: a
local linear trend, which follows a force that changes (a periodic push) with less lag
than a constant's estimate, and which the controllers extrapolate over their horizon.

A uniform current is taken as part of d (a force that turns with the robot as it turns).
Two models of it apart from d were tried and dropped: the current as a velocity (the drag
and Coriolis forces of the velocity relative to the oil), and a force constant in the
world frame. Each tracked a current better, but each shares with d a direction that only
the robot's turning tells apart, and on the paper's periodic force at other phases the
filter traded one against the other and rolled the robot over (docs/conditions.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

from common.model.disturbance import DisturbanceEstimate
from common.model.dynamics import NTAU, NX, dynamics_function, rk4
from common.model.params import RobotParams
from common.model.sensors import HEADING, Sensor, wrap_angle

NS = NX + 2 * NTAU  #: the filter's state dimension
D, RATE = slice(NX, NX + NTAU), slice(NX + NTAU, NS)  #: where d and d_rate are in s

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
#: how fast d_hat follows a changing force, and its trend, rad/s. Each is a random walk:
#: of d with standard deviation ``bandwidth * FORCE_NOISE * DT`` per step (with exact
#: velocities d_hat then follows at about this bandwidth), of d_rate with
#: ``trend**2 * FORCE_NOISE * DT`` (the second-order filter of a trend tracks at about
#: this bandwidth; 0: no trend, d_rate stays 0). The forces' pair is the fastest of
#: ``AGILITY`` whose noise fits ``NOISE_BUDGET`` (``choose_agility``): the sensors decide
#: how fast d_hat can follow before it passes their noise on to the controllers. The
#: moments are followed slowly and without a trend: the roll, pitch and yaw loops are fast
#: and their inertias uncertain, and a moment estimate as fast as them turns an inertia
#: error (a force proportional to the acceleration) into a destabilising feedback; a slow
#: one takes the steady part.
AGILITY = ((4.0, 4.0), (2.0, 2.0), (2.0, 1.0), (2.0, 0.0))
MOMENT_BANDWIDTH = 1.0
#: the most sensor noise d_hat may carry, N (standard deviation of each force component,
#: at rest in steady state): half the force floor the model itself is uncertain by
NOISE_BUDGET = 0.25
#: the initial uncertainty of what no sensor gives at the first step (pose, m and rad;
#: velocity, m/s and rad/s), and of d (N, N m)
P0_UNMEASURED = (0.1,) * 3 + (0.05,) * 3 + (0.05,) * 6
P0_D = (1.0,) * 3 + (0.02,) * 3
P0_RATE = (0.5,) * 3 + (0.01,) * 3
#: the smallest measurement noise the filter assumes, per unit (m, rad, m/s, rad/s): an
#: ideal (noise-free) sensor still gets a positive variance. A filter that believed exact
#: sensors exactly (1e-5) took the linearisation's error in the violent first steps for a
#: force of about 15 N
SIGMA_FLOOR = 1e-3


@dataclass
class Estimate:
    x: np.ndarray  #: (12,) pose and body velocity
    d: np.ndarray  #: (6,) generalised disturbance force, body frame
    sigma: np.ndarray  #: (24,) standard deviations of x, d and d_rate
    d_rate: np.ndarray  #: (6,) the disturbance force's rate of change, N/s and N m/s

    @property
    def disturbance(self) -> DisturbanceEstimate:
        """What the controllers predict with."""
        return DisturbanceEstimate(self.d, self.d_rate)


class DisturbanceEKF:
    """EKF over [x, d, d_rate] with the nominal model ``params`` (module docstring);
    ``agility`` the forces' (bandwidth, trend), rad/s (None: ``choose_agility``)."""

    def __init__(
        self,
        params: RobotParams,
        dt: float,
        substeps: int,
        sensors: tuple[Sensor, ...],
        agility: tuple[float, float] | None = None,
    ):
        self.sensors = {s.name: s for s in sensors}
        if agility is None:
            agility = choose_agility(params, dt, substeps, sensors)
        self.agility = tuple(float(a) for a in agility)
        q = process_std(*self.agility, dt)
        self.Q = np.diag(np.square(q))
        # the components with a trend: those whose rate has noise to move it
        self._trend = (q[RATE] > 0).astype(float)
        f = dynamics_function(params)
        s = ca.SX.sym("s", NS)
        tau = ca.SX.sym("tau", NTAU)
        # over the step the force at its middle, as the controllers predict it
        d_mid = s[D] + 0.5 * dt * s[RATE]
        xn = rk4(lambda xx, tt: f(xx, tt), s[:NX], tau + d_mid, dt, substeps)
        rate = s[RATE] * ca.DM(self._trend)
        sn = ca.vertcat(xn, s[D] + dt * rate, rate)
        jac = [ca.jacobian(sn, s), ca.jacobian(xn, tau)]
        self._f = ca.Function("ekf_predict", [s, tau], [sn, *jac])
        self.mass = np.asarray(params.mass_diag, dtype=float)
        self.dt = dt
        self.s: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self.loglik = 0.0  #: log-likelihood of the last step's readings under this filter

    @property
    def started(self) -> bool:
        return self.s is not None

    def start(self, readings: dict, prior_x) -> None:
        """Start from the first readings; what they do not give from ``prior_x``."""
        self.s = np.concatenate([np.asarray(prior_x, dtype=float), np.zeros(NS - NX)])
        # every state starts uncertain; the measured ones at their sensor's noise
        p0_rate = np.asarray(P0_RATE) * self._trend
        p0 = [P0_UNMEASURED, P0_D, p0_rate]
        var = np.square(np.concatenate(p0))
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
        self.loglik = 0.0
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
        _, logdet = np.linalg.slogdet(S)
        self.loglik -= 0.5 * (innov @ np.linalg.solve(S, innov) + logdet)
        self.s = self.s + K @ innov
        # Joseph form: P stays symmetric and positive definite
        IKH = np.eye(NS)
        IKH[:, idx] -= K
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T
        self.P = 0.5 * (self.P + self.P.T)

    def estimate(self) -> Estimate:
        sigma = np.sqrt(np.maximum(np.diag(self.P), 0.0))
        s = self.s
        return Estimate(s[:NX].copy(), s[D].copy(), sigma, s[RATE].copy())

    def steady_noise(self) -> np.ndarray:
        """The standard deviation of the sensors' noise in d_hat's forces (3, N) at rest in
        steady state: the stationary filter's error driven by the measurement noise alone
        (a sensor slower than the filter counted as every step with its variance scaled
        up by its period)."""
        s0 = np.zeros(NS)
        _, A, G = self._f(s0, np.zeros(NTAU))
        A, G = np.asarray(A, dtype=float), np.asarray(G, dtype=float)
        Q = self.Q.copy()
        Q[:NX, :NX] += (G * np.square(FORCE_NOISE)) @ G.T
        rows, var = [], []
        for sensor in self.sensors.values():
            rows += list(sensor.indices)
            var += list(np.square(np.maximum(sensor.sigma, SIGMA_FLOOR)) * sensor.every)
        C = np.zeros((len(rows), NS))
        C[np.arange(len(rows)), rows] = 1.0
        keep = [i for i in range(NS) if Q[i, i] > 0]  # states with no noise stay put
        A, C, Q = A[np.ix_(keep, keep)], C[:, keep], Q[np.ix_(keep, keep)]
        R = np.diag(var)
        P = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R)
        K = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
        F = (np.eye(len(keep)) - K @ C) @ A
        S = scipy.linalg.solve_discrete_lyapunov(F, K @ R @ K.T)
        where = [keep.index(i) for i in range(NX, NX + 3)]
        return np.sqrt(np.diag(S)[where])


def process_std(bandwidth: float, trend: float, dt: float) -> np.ndarray:
    """The process noise's standard deviation per step of every state but the model's
    force (which ``DisturbanceEKF.step`` adds through the Jacobian): the pose and velocity
    floor, d's random walk, d_rate's."""
    force = np.asarray(FORCE_NOISE, dtype=float)
    bw = np.array([bandwidth] * 3 + [MOMENT_BANDWIDTH] * 3)
    tr = np.array([trend] * 3 + [0.0] * 3)
    return np.concatenate([Q_STD_X, bw * force * dt, tr**2 * force * dt])


def choose_agility(params, dt: float, substeps: int, sensors) -> tuple[float, float]:
    """The fastest (bandwidth, trend) of ``AGILITY`` whose steady sensor noise in d_hat
    fits ``NOISE_BUDGET``; the slowest if none does (or if the sensors leave d
    unobservable, so that no steady state exists)."""
    for agility in AGILITY:
        ekf = DisturbanceEKF(params, dt, substeps, sensors, agility)
        try:
            if np.all(ekf.steady_noise() <= NOISE_BUDGET):
                return agility
        except (np.linalg.LinAlgError, ValueError):
            continue
    return AGILITY[-1]


#: the chance per step that the force's agility changes from one model to the other (the
#: interacting multiple-model filter's switching: at 10 Hz a regime lasts ~50 s; 0.05,
#: 0.01 and 0.005 let the agile model's noise in at rest more often)
SWITCH_PER_STEP = 0.002


class AdaptiveEKF:
    """Two ``DisturbanceEKF`` of different agility, run as an interacting multiple-model
    filter: a calm one (the agility ``choose_agility`` gives the sensors) and an agile one
    (the fastest of ``AGILITY``). Each step the two are mixed by their chances of being
    the right model, each predicts and updates, and its chance is weighed by how well it
    explained the readings; the estimate is the chance-weighted mixture. A force that
    changes makes the calm filter lag and its innovations grow, so the mixture follows
    the agile one; at rest the calm one's lower noise wins. With sensors whose noise lets
    the agile filter through ``choose_agility`` the two are one, and this is that filter.
    ``agilities``: the models' (bandwidth, trend), calm first (None: as above).
    """

    def __init__(self, params, dt: float, substeps: int, sensors, agilities=None):
        if agilities is None:
            calm = choose_agility(params, dt, substeps, sensors)
            agilities = dict.fromkeys([tuple(calm), tuple(AGILITY[0])])
        self.models = [DisturbanceEKF(params, dt, substeps, sensors, a) for a in agilities]
        self.chance = np.full(len(self.models), 1.0 / len(self.models))
        n = len(self.models)
        stay = 1.0 - SWITCH_PER_STEP * (n > 1)
        self._switch = np.full((n, n), (1.0 - stay) / max(n - 1, 1))
        np.fill_diagonal(self._switch, stay)

    @property
    def agilities(self) -> list[tuple[float, float]]:
        return [m.agility for m in self.models]

    @property
    def agile_chance(self) -> float | None:
        """The agile model's chance (None when there is one model)."""
        return float(self.chance[-1]) if len(self.models) > 1 else None

    @property
    def started(self) -> bool:
        return self.models[0].started

    def start(self, readings: dict, prior_x) -> None:
        for m in self.models:
            m.start(readings, prior_x)

    def step(self, tau, readings: dict) -> Estimate:
        if len(self.models) > 1:
            self._mix()
        for m in self.models:
            m.step(tau, readings)
        if len(self.models) > 1:
            ll = np.array([m.loglik for m in self.models])
            prior = self._switch.T @ self.chance
            w = prior * np.exp(ll - ll.max())
            total = w.sum()
            if np.isfinite(total) and total > 0:
                # a floor: neither model's chance vanishes, so either can take over
                self.chance = np.maximum(w / total, 1e-6)
                self.chance /= self.chance.sum()
        return self.estimate()

    def _mix(self) -> None:
        """The interaction: each model starts its step from the mixture of all, weighed by
        the chance that the robot was in each before and switched to it."""
        prior = self._switch.T @ self.chance  # the chance of each model after switching
        given = self._switch * self.chance[:, None] / prior[None, :]  # [from, to]
        states = [m.s.copy() for m in self.models]
        covs = [m.P.copy() for m in self.models]
        for j, m in enumerate(self.models):
            s0 = sum(given[i, j] * states[i] for i in range(len(states)))
            P0 = sum(
                given[i, j] * (covs[i] + np.outer(states[i] - s0, states[i] - s0))
                for i in range(len(states))
            )
            # a model without a trend keeps none
            s0[RATE] *= m._trend
            m.s, m.P = s0, 0.5 * (P0 + P0.T)
            m.P[RATE, :] *= m._trend[:, None]
            m.P[:, RATE] *= m._trend[None, :]

    def _mixture(self) -> tuple[np.ndarray, np.ndarray]:
        s = sum(c * m.s for c, m in zip(self.chance, self.models, strict=True))
        P = sum(
            c * (m.P + np.outer(m.s - s, m.s - s))
            for c, m in zip(self.chance, self.models, strict=True)
        )
        return s, P

    def estimate(self) -> Estimate:
        s, P = self._mixture()
        sigma = np.sqrt(np.maximum(np.diag(P), 0.0))
        return Estimate(s[:NX].copy(), s[D].copy(), sigma, s[RATE].copy())


def make_estimator(params, dt: float, substeps: int, sensors) -> AdaptiveEKF:
    """The estimator of a run: the multiple-model filter over the sensors' agilities."""
    return AdaptiveEKF(params, dt, substeps, sensors)
