"""The 6-DOF model of the robot in oil, written once in CasADi.

``M nu_dot + C(nu) nu + D(nu) nu + g(eta) = tau`` and ``eta_dot = J(eta) nu`` in Fossen's
notation (NED inertial frame, body frame x forward / y starboard / z down), centre of
gravity at the body origin, diagonal added mass. The controllers use these functions
symbolically, the plant evaluates the same functions numerically; the only second copy
of the equations is the independent NumPy oracle in ``tests/test_model.py``.
"""

from __future__ import annotations

import math
from functools import cache

import casadi as ca
import numpy as np

from common.model.params import ACTUATED_INDEX, RobotParams

NX = 12  #: state dimension
NTAU = 6  #: generalised-force dimension
NU = 5  #: actuated generalised forces [X, Z, K, M, N]


def rotation_J1(phi, theta, psi):
    """Body-to-NED rotation Rzyx(phi, theta, psi) as a CasADi 3x3 expression."""
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, st = ca.cos(theta), ca.sin(theta)
    cp, sp = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(
        ca.horzcat(cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st),
        ca.horzcat(sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf),
        ca.horzcat(-st, ct * sf, ct * cf),
    )


def rotation_matrix(phi: float, theta: float, psi: float) -> np.ndarray:
    """``rotation_J1`` in NumPy (body to NED, Rzyx), for numeric code outside CasADi."""
    cph, sph, cth, sth = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    cps, sps = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cps * cth, -sps * cph + cps * sth * sph, sps * sph + cps * cph * sth],
            [sps * cth, cps * cph + sph * sth * sps, -cps * sph + sth * sps * cph],
            [-sth, cth * sph, cth * cph],
        ]
    )


def attitude_J2(phi, theta):
    """Body angular rates [p, q, r] to Euler-angle rates (singular at |theta| = pi/2)."""
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, tt = ca.cos(theta), ca.tan(theta)
    return ca.vertcat(
        ca.horzcat(1, sf * tt, cf * tt),
        ca.horzcat(0, cf, -sf),
        ca.horzcat(0, sf / ct, cf / ct),
    )


def kinematics(eta, nu):
    """eta_dot = J(eta) nu (NED position rates in m/s, Euler rates in rad/s)."""
    phi, theta, psi = eta[3], eta[4], eta[5]
    return ca.vertcat(rotation_J1(phi, theta, psi) @ nu[0:3], attitude_J2(phi, theta) @ nu[3:6])


def coriolis(p: RobotParams, nu):
    """C(nu) nu for rigid body plus added mass (diagonal M, CG at origin), N and N m."""
    m11, m22, m33, m44, m55, m66 = (float(v) for v in p.mass_diag)
    u, v, w, pp, q, r = (nu[i] for i in range(6))
    return ca.vertcat(
        m33 * w * q - m22 * v * r,
        m11 * u * r - m33 * w * pp,
        m22 * v * pp - m11 * u * q,
        (m33 - m22) * v * w + (m66 - m55) * q * r,
        (m11 - m33) * u * w + (m44 - m66) * pp * r,
        (m22 - m11) * u * v + (m55 - m44) * pp * q,
    )


def damping(p: RobotParams, nu):
    """D(nu) nu, linear plus quadratic, N and N m."""
    lin = np.asarray(p.linear_damping)
    quad = np.asarray(p.quadratic_damping)
    return ca.vertcat(*[(lin[i] + quad[i] * ca.fabs(nu[i])) * nu[i] for i in range(6)])


def restoring(p: RobotParams, eta):
    """g(eta): weight and buoyancy (CB at [0, 0, z_B]), N and N m."""
    phi, theta = eta[3], eta[4]
    W, B = p.W, p.B
    return ca.vertcat(
        (W - B) * ca.sin(theta),
        -(W - B) * ca.cos(theta) * ca.sin(phi),
        -(W - B) * ca.cos(theta) * ca.cos(phi),
        -p.z_B * B * ca.cos(theta) * ca.sin(phi),
        -p.z_B * B * ca.sin(theta),
        0,
    )


def state_derivative(p: RobotParams, x, tau):
    """x_dot = f(x, tau) for the 12-state x and the 6-vector generalised force tau."""
    eta, nu = x[0:6], x[6:12]
    nu_dot = (tau - coriolis(p, nu) - damping(p, nu) - restoring(p, eta)) / p.mass_diag
    return ca.vertcat(kinematics(eta, nu), nu_dot)


def expand_actuated(u5):
    """Map the actuated forces [X, Z, K, M, N] to tau = [X, 0, Z, K, M, N]."""
    return ca.vertcat(u5[0], 0, u5[1], u5[2], u5[3], u5[4])


def rk4(f, x, u, dt: float, substeps: int):
    """Explicit RK4 with ``substeps`` equal steps of a zero-order-held input over dt."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@cache
def dynamics_function(p: RobotParams) -> ca.Function:
    """CasADi Function ``f(x[12], tau[6]) -> x_dot[12]``."""
    x = ca.SX.sym("x", NX)
    tau = ca.SX.sym("tau", NTAU)
    return ca.Function("f", [x, tau], [state_derivative(p, x, tau)], ["x", "tau"], ["x_dot"])


@cache
def discrete_dynamics(p: RobotParams, dt: float, substeps: int) -> ca.Function:
    """CasADi Function ``F(x[12], u[5]) -> x_next`` : RK4 over dt with actuated forces u."""
    f = dynamics_function(p)
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    tau = expand_actuated(u)
    xn = rk4(lambda xx, tt: f(xx, tt), x, tau, dt, substeps)
    return ca.Function("F", [x, u], [xn], ["x", "u"], ["x_next"])


@cache
def disturbed_dynamics(p: RobotParams, dt: float, substeps: int) -> ca.Function:
    """``Fd(x[12], u[5], d[6]) -> x_next``: ``discrete_dynamics`` with a generalised
    disturbance force d (body frame, held over dt) added to the actuated forces: the
    prediction model of offset-free control, d the estimator's."""
    f = dynamics_function(p)
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    d = ca.SX.sym("d", NTAU)
    xn = rk4(lambda xx, tt: f(xx, tt), x, expand_actuated(u) + d, dt, substeps)
    return ca.Function("Fd", [x, u, d], [xn], ["x", "u", "d"], ["x_next"])


@cache
def plant_step_function(p: RobotParams, dt: float, substeps: int) -> ca.Function:
    """CasADi Function ``Fp(x[12], tau[6]) -> x_next``: RK4 over dt with the full tau
    (thrusters plus disturbance), used by the plant."""
    f = dynamics_function(p)
    x = ca.SX.sym("x", NX)
    tau = ca.SX.sym("tau", NTAU)
    return ca.Function("Fp", [x, tau], [rk4(f, x, tau, dt, substeps)], ["x", "tau"], ["x_next"])


def actuated(tau6) -> np.ndarray:
    """The actuated components [X, Z, K, M, N] of a 6-vector tau."""
    return np.asarray(tau6, dtype=float)[list(ACTUATED_INDEX)]


def inverse_dynamics(p: RobotParams, eta, nu, nu_dot) -> np.ndarray:
    """tau = M nu_dot + C(nu) nu + D(nu) nu + g(eta), numerically (N, N m)."""
    e, n = ca.DM(eta), ca.DM(nu)
    tau = (
        p.mass_diag * np.asarray(nu_dot, dtype=float)
        + np.asarray(coriolis(p, n) + damping(p, n) + restoring(p, e)).ravel()
    )
    return np.asarray(tau, dtype=float).ravel()


@cache
def current_step_function(p: RobotParams, dt: float, substeps: int) -> ca.Function:
    """``Fc(x_r[12], tau[6], v_c[3]) -> x_r_next``: RK4 over dt in a uniform, irrotational
    world-frame current v_c (Fossen, 2011, Section 10.3): the state holds the velocity
    relative to the oil, nu_r = nu - [R^T v_c; 0], which obeys the model's dynamics, and
    the position moves with it and the current, eta_dot = J(eta) nu_r + [v_c; 0]."""
    f = dynamics_function(p)

    def f_current(x, inputs):
        tau, vc = inputs
        xd = f(x, tau)
        return ca.vertcat(xd[0:3] + vc, xd[3:NX])

    x = ca.SX.sym("x", NX)
    tau = ca.SX.sym("tau", NTAU)
    vc = ca.SX.sym("vc", 3)
    xn = rk4(f_current, x, (tau, vc), dt, substeps)
    return ca.Function("Fc", [x, tau, vc], [xn], ["x", "tau", "vc"], ["x_next"])
