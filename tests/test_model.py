"""Invariants of the model, the allocation and the references, each against an independent
formulation (python-control style: one formulation checked against another)."""

import math
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from common.model.allocation import ThrustAllocator
from common.model.dynamics import (
    discrete_dynamics,
    dynamics_function,
    inverse_dynamics,
    plant_step_function,
)
from common.model.params import INITIAL_STATE, RobotParams, ThrusterGeometry
from common.reference.path import HelixPath, kinematic_reference

P = RobotParams()


# -- an independent NumPy oracle, written from the paper's equations (signs restored),
#    not from common/model/dynamics.py -------------------------------------------------------------
def numpy_xdot(p: RobotParams, x, tau):
    x = np.asarray(x, float)
    ph, th, ps = x[3:6]
    u, v, w, pp, q, r = x[6:12]
    c, s, t = np.cos, np.sin, np.tan
    Rz = np.array([[c(ps), -s(ps), 0], [s(ps), c(ps), 0], [0, 0, 1]])
    Ry = np.array([[c(th), 0, s(th)], [0, 1, 0], [-s(th), 0, c(th)]])
    Rx = np.array([[1, 0, 0], [0, c(ph), -s(ph)], [0, s(ph), c(ph)]])
    J1 = Rz @ Ry @ Rx
    J2 = np.array(
        [[1, s(ph) * t(th), c(ph) * t(th)], [0, c(ph), -s(ph)], [0, s(ph) / c(th), c(ph) / c(th)]]
    )
    Mdiag = np.array([p.m, p.m, p.m, p.Ix, p.Iy, p.Iz]) + np.array(p.added_mass)
    M1, M2 = np.diag(Mdiag[:3]), np.diag(Mdiag[3:])
    nu1, nu2 = np.array([u, v, w]), np.array([pp, q, r])
    Cnu = np.concatenate(
        [np.cross(nu2, M1 @ nu1), np.cross(nu1, M1 @ nu1) + np.cross(nu2, M2 @ nu2)]
    )
    nu = x[6:]
    Dnu = (np.array(p.linear_damping) + np.array(p.quadratic_damping) * np.abs(nu)) * nu
    W, B = p.m * p.g0, p.b * p.g0
    g = np.array(
        [
            (W - B) * s(th),
            -(W - B) * c(th) * s(ph),
            -(W - B) * c(th) * c(ph),
            -p.z_B * B * c(th) * s(ph),
            -p.z_B * B * s(th),
            0.0,
        ]
    )
    nu_dot = (np.asarray(tau, float) - Cnu - Dnu - g) / Mdiag
    return np.concatenate([J1 @ nu1, J2 @ nu2, nu_dot])


def random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 12))
    x[:, 3:5] *= 1.2  # |phi|, |theta| < 1.2 rad, away from the singularity
    x[:, 5] *= 4
    return x


def test_casadi_dynamics_match_independent_numpy_oracle():
    f = dynamics_function(P)
    rng = np.random.default_rng(1)
    for x in random_states(50):
        tau = rng.uniform(-8, 8, 6)
        assert_allclose(
            np.asarray(f(x, tau)).ravel(), numpy_xdot(P, x, tau), rtol=1e-12, atol=1e-12
        )


def test_kinetic_energy_constant_without_forces_damping_or_net_buoyancy():
    """nu^T C(nu) nu = 0: with tau = 0, no damping, W = B and z_B = 0, 1/2 nu^T M nu is
    conserved by the continuous dynamics (checked on a fine RK4 integration)."""
    p = replace(P, linear_damping=(0.0,) * 6, quadratic_damping=(0.0,) * 6, b=P.m, z_B=0.0)
    x0 = np.array([0, 0, 0, 0.1, -0.2, 0.3, 0.3, -0.2, 0.1, 0.8, -0.5, 0.6])
    M = p.mass_diag
    E0 = 0.5 * float(x0[6:] @ (M * x0[6:]))
    step = plant_step_function(p, 0.01, 10)  # RK4, h = 1 ms
    x = x0
    for _ in range(200):  # 2 s
        x = np.asarray(step(x, np.zeros(6))).ravel()
    xe = x
    E1 = 0.5 * float(xe[6:] @ (M * xe[6:]))
    assert abs(E1 - E0) / E0 < 1e-10
    # and pointwise: nu^T (tau - C nu) = 0 exactly for the Coriolis part
    for x in random_states(20, seed=3):
        nu_dot = numpy_xdot(p, x, np.zeros(6))[6:]
        assert abs(float(x[6:] @ (M * nu_dot))) < 1e-12


def test_input_matrix_follows_from_thruster_positions():
    """B_T derived from r x F equals the paper's Table 1 for the default geometry."""
    g = ThrusterGeometry()
    L1, L2, L3, L4 = g.L1, g.L2, g.L3, g.L4
    table = np.array(
        [
            [1, 1, 0, 0, 0],
            [0, 0, 0, 0, 0],
            [0, 0, 1, 1, 1],
            [0, 0, -L4, L4, 0],
            [0, 0, -L2, -L2, L1],
            [L3, -L3, 0, 0, 0],
        ]
    )
    assert_allclose(g.input_matrix(), table, atol=1e-15)
    assert_allclose([L1, L2, L4], [0.2 / math.sqrt(3), 0.2 / (2 * math.sqrt(3)), 0.1])


@pytest.mark.parametrize(
    "geometry", [ThrusterGeometry(), ThrusterGeometry(L1=0.15, L2=0.05, L3=0.12, L4=0.09)]
)
def test_allocation_reproduces_table1_ratios(geometry):
    """Pure surge, heave, roll, pitch and yaw give the thrust ratios of the paper's Table 1,
    also for a non-equilateral layout where 2 L2 / L1 != 1."""
    alloc = ThrustAllocator(geometry)
    L1, L2, L3, L4 = geometry.L1, geometry.L2, geometry.L3, geometry.L4

    def ratios(tau6):
        T = alloc.pinv @ np.asarray(tau6, float)
        assert_allclose(geometry.input_matrix() @ T, tau6, atol=1e-12)  # exact for actuated tau
        return T

    def same_direction(T, pattern):
        pattern = np.asarray(pattern, float)
        k = T @ pattern / (pattern @ pattern)
        assert_allclose(T, k * pattern, atol=1e-12)

    same_direction(ratios([1, 0, 0, 0, 0, 0]), [1, 1, 0, 0, 0])
    same_direction(ratios([0, 0, 1, 0, 0, 0]), [0, 0, 1, 1, 2 * L2 / L1])
    same_direction(ratios([0, 0, 0, 1, 0, 0]), [0, 0, -L4, L4, 0])
    # pitch: Table 1's row (L2, L2, L1) assumes L1 = 2 L2 (equilateral); in general zero
    # heave and zero roll force T3 = T4 = -T5 / 2
    same_direction(ratios([0, 0, 0, 0, 1, 0]), [0, 0, -1, -1, 2])
    if abs(L1 - 2 * L2) < 1e-12:
        same_direction(ratios([0, 0, 0, 0, 1, 0]), [0, 0, -L2, -L2, L1])
    same_direction(ratios([0, 0, 0, 0, 0, 1]), [L3, -L3, 0, 0, 0])
    # sway is not actuated
    assert_allclose(alloc.pinv @ np.array([0, 1.0, 0, 0, 0, 0]), 0, atol=1e-15)


def test_per_thruster_limits_reach_the_generalised_force_box():
    alloc = ThrustAllocator(P.geometry)
    X, Z, K, M, N = P.tau_max
    for sx in (-1, 1):
        for sz in (-1, 1):
            for sk in (-1, 1):
                for sm in (-1, 1):
                    for sn in (-1, 1):
                        res = alloc.allocate([sx * X, 0, sz * Z, sk * K, sm * M, sn * N])
                        assert not res.saturated


def test_saturation_clips_each_thruster_and_is_reported():
    alloc = ThrustAllocator(P.geometry)
    res = alloc.allocate([200.0, 0, 0, 0, 0, 0])
    assert res.saturated
    assert np.all(np.abs(res.thrusts) <= np.array(P.geometry.thrust_max) + 1e-12)
    assert_allclose(res.tau, P.geometry.input_matrix() @ res.thrusts)
    with pytest.raises(ValueError):
        alloc.allocate([np.nan, 0, 0, 0, 0, 0])


def test_helix_kinematic_reference_satisfies_the_kinematics():
    """eta_dot = J(eta) nu along the default reference, to numerical precision (the
    paper's own pitch/heave pair would fail this)."""
    path = HelixPath()
    t = np.linspace(0, 40, 4001)
    eta, nu = kinematic_reference(path, t)
    f = dynamics_function(P)
    pos, vel, acc = path.derivatives(t)
    kin = np.array(
        [
            np.asarray(f(np.concatenate([e, n]), np.zeros(6))).ravel()[:6]
            for e, n in zip(eta[::50], nu[::50], strict=True)
        ]
    )
    assert_allclose(kin[:, :3], vel[::50], atol=1e-12)
    # heading rate: analytic psi_dot = 0.5 rad/s, and psi continuous (no wrap)
    assert_allclose(kin[:, 5], 0.5, atol=1e-12)
    assert_allclose(eta[:, 5], math.pi / 2 + 0.5 * t, atol=1e-9)
    assert_allclose(kin[:, 3:5], 0, atol=1e-15)


def test_inverse_dynamics_consistent_with_forward_dynamics():
    f = dynamics_function(P)
    for x in random_states(10, seed=7):
        nu_dot = np.linspace(-0.3, 0.3, 6)
        tau = inverse_dynamics(P, x[:6], x[6:], nu_dot)
        assert_allclose(np.asarray(f(x, tau)).ravel()[6:], nu_dot, atol=1e-12)


def test_discrete_dynamics_converges_to_fine_integration():
    F = discrete_dynamics(P, 0.1, 2)
    Ffine = discrete_dynamics(P, 0.1, 50)
    x = np.asarray(INITIAL_STATE, float) + 0.1
    u = np.array([4.0, -3.0, 0.5, -0.5, 0.3])
    err = np.abs(np.asarray(F(x, u)) - np.asarray(Ffine(x, u))).max()
    assert err < 1e-5


def test_feasible_reference_obeys_the_model_and_the_limits(tmp_path):
    """The trajectory optimisation's states follow the controllers' RK4 model from sample
    to sample (collocation is 4th order too), within the input and attitude bounds, and
    stay on the helix once the start-up transient is over."""
    from common.reference.feasible import FeasibleSettings, solve_feasible_reference

    fs = FeasibleSettings()
    fr = solve_feasible_reference(P, HelixPath(), INITIAL_STATE, 0.1, 200, fs, cache_dir=tmp_path)
    F = discrete_dynamics(P, 0.1, 2)
    defects = [
        np.abs(np.asarray(F(fr.x[k], fr.u[k])).ravel() - fr.x[k + 1]).max() for k in range(200)
    ]
    # the first samples (bang-bang start from rest) carry the collocation's largest error
    assert max(defects[10:]) < 5e-4 and max(defects) < 1e-2
    assert np.all(np.abs(fr.u) <= fs.margin * np.asarray(P.tau_max) + 1e-6)
    assert np.all(np.abs(fr.x[:, 3:5]) <= fs.attitude_max + 1e-6)
    err = np.linalg.norm(fr.x[:, :3] - HelixPath().position(fr.t), axis=1)
    assert err[fr.t >= 10].max() < 0.01
    again = solve_feasible_reference(
        P, HelixPath(), INITIAL_STATE, 0.1, 200, fs, cache_dir=tmp_path
    )
    assert again.status == "cached"
    assert_allclose(again.x, fr.x)
