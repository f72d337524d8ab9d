"""Controller cores in one process: formulations, solvers and the closed DMPC loop."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from agents.core import (
    SUBSYSTEMS,
    CentralisedMPC,
    ProblemBuilder,
    RefWindow,
    SubsystemAgent,
    shift_plan,
    wrap_heading_reference,
)
from agents.loop import run_dmpc
from agents.solver import GaussNewtonSQP, IpoptSolver
from common.control.settings import MPCSettings, Weights, paper_settings
from common.model.dynamics import discrete_dynamics
from common.model.params import DT, INITIAL_STATE, RobotParams
from common.reference.path import HelixPath
from common.reference.run import build_run_reference

P = RobotParams()


@pytest.fixture(scope="module")
def helix20(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    return build_run_reference(P, HelixPath(), INITIAL_STATE, DT, 20.0, 6, "feasible", cache)


def test_shift_plan_is_the_papers_assumed_control():
    u = np.array([1.0, 2, 3, 4])
    assert_allclose(shift_plan(u, 1), [2, 3, 4, 4])
    assert_allclose(shift_plan(u, 3), [4, 4, 4, 4])
    assert_allclose(shift_plan(u, 9), [4, 4, 4, 4])
    assert_allclose(shift_plan(u, 0), u)


def test_heading_reference_is_moved_by_whole_turns_only():
    xr = np.zeros((7, 12))
    xr[:, 5] = 7.0 + np.arange(7) * 0.05
    out = wrap_heading_reference(xr, 0.2)
    assert abs(out[0, 5] - 0.2) <= np.pi
    assert_allclose(
        (out[:, 5] - xr[:, 5]) / (2 * np.pi),
        np.round((out[:, 5] - xr[:, 5]) / (2 * np.pi)),
        atol=1e-12,
    )
    assert_allclose(np.diff(out[:, 5]), np.diff(xr[:, 5]))


def test_paper_subsystem_prediction_reproduces_the_full_model():
    """With its own input equal to the assumed one, each paper-formulation subsystem
    predicts exactly the full model's pose and own velocity (the fixed coefficients are
    the full rollout's velocities at the same RK4 stages)."""
    s = paper_settings()
    b = ProblemBuilder(P, s)
    rng = np.random.default_rng(0)
    x0 = np.array([0.5, 0.01, 0.02, 0.1, -0.05, 0.3, 0.1, 0.05, 0.02, 0.1, -0.1, 0.2])
    U = rng.uniform(-3, 3, (6, 5))
    xr = rng.normal(size=(7, 12))
    w = RefWindow(xr, np.zeros((6, 5)))
    p = b.pack(x0, U, w)
    X = np.asarray(b.rollout_function()(p, U.T)).T
    for sub in SUBSYSTEMS.values():
        rows = list(range(6)) + [6 + sub.velocity_index]
        res = np.asarray(b.paper_residual(sub)(U[:, sub.input_index], p)).ravel()
        for k in range(1, 7):
            sw = b.sQ if k < 6 else b.sP
            xi = res[(k - 1) * 7 : k * 7] / sw[rows] + xr[k, rows]
            assert_allclose(xi, X[k, rows], atol=1e-12)


def test_rollout_matches_discrete_dynamics():
    s = MPCSettings()
    b = ProblemBuilder(P, s)
    F = discrete_dynamics(P, s.dt, s.substeps)
    U = np.tile([2.0, 1.0, 0.1, -0.1, 0.2], (6, 1))
    x0 = np.asarray(INITIAL_STATE, float)
    p = b.pack(x0, U, RefWindow(np.zeros((7, 12)), np.zeros((6, 5))))
    X = np.asarray(b.rollout_function()(p, U.T)).T
    x = x0
    for k in range(6):
        x = np.asarray(F(x, U[k])).ravel()
        assert_allclose(X[k + 1], x, atol=1e-14)


#: the default weights with the paper's attitude weight: a problem whose minimum is sharp in
#: every input (at the default light attitude weight one input's minimum is flat: the two
#: solvers end 2e-4 N apart on it at the same cost)
SHARP = Weights(
    Q=(1e5,) * 3 + (1e2,) * 3 + (10.0,) * 6,
    R=(1e-2,) * 5,
    P=(1e6,) * 3 + (1e2,) * 3 + (10.0,) * 6,
)


@pytest.mark.parametrize("weights", ["default", "sharp"])
def test_gauss_newton_sqp_matches_ipopt_on_the_bounded_problem(helix20, weights):
    """The fast solver finds IPOPT's solution, bounds active included: the same cost, and
    on a sharp minimum the same inputs."""
    s = MPCSettings() if weights == "default" else MPCSettings(weights=SHARP)
    b = ProblemBuilder(P, s)
    r = b.central_residual()
    lb = np.tile(-b.umax, 6)
    sqp = GaussNewtonSQP(r, lb, -lb, max_iter=50, tol=1e-10)
    ipopt = IpoptSolver(r, lb, -lb)
    xr, ur = helix20.window(100)
    x0 = helix20.x_target[100] + np.r_[0.03, -0.02, 0.01, 0.05, 0.0, 0.1, 0.02, 0, 0, 0, 0, 0]
    p = b.pack(x0, ur, RefWindow(xr, ur))
    a, c = sqp.solve(ur.ravel(), p), ipopt.solve(ur.ravel(), p)
    assert a.status == "ok" and c.status == "ok"
    assert np.any(np.abs(a.z) >= np.abs(lb) - 1e-9)  # some bound is active
    if weights == "sharp":
        assert_allclose(a.z, c.z, atol=1e-4)
    assert abs(a.cost - c.cost) <= 1e-6 * max(1.0, c.cost)


def test_a_failed_line_search_is_no_solution_and_the_agent_falls_back(helix20):
    """When no step along the QP's direction decreases the true cost (here: a residual
    worse at every trial point than at the start), the SQP says
    line_search, not ok, keeps its start point, and the controller applies its previous
    plan shifted, status fallback(line_search). (Before, it took the last trial step and
    said ok.)"""
    c = CentralisedMPC(P, MPCSettings())
    x0 = np.asarray(INITIAL_STATE, float)
    first = c.plan(0, x0, RefWindow(*helix20.window(0)))
    true_r = c.solver._r  # the cost at the start comes from the residual with its Jacobian
    c.solver._r = lambda z, p: np.asarray(true_r(z, p)).ravel() + 1e3  # every trial worse
    xr, ur = helix20.window(1)
    guess = shift_plan(first.u, 1)
    U, res = c.solve(x0, RefWindow(xr, ur), guess)
    assert res.status == "line_search" and not res.usable and res.iterations == 1
    assert_allclose(U, np.clip(guess, -c.b.umax, c.b.umax))  # it did not move
    plan = c.plan(1, x0, RefWindow(xr, ur))
    assert plan.status == "fallback(line_search)"
    assert_allclose(plan.u, shift_plan(first.u, 1))


def position_error(result, path, settle=10.0):
    e = np.linalg.norm(result.x[:, :3] - path.position(result.t), axis=1)
    m = result.t >= settle
    return float(np.sqrt(np.mean(e[m] ** 2))), float(e[m].max())


def test_dmpc_coop_loop_tracks_the_helix(helix20):
    res = run_dmpc(P, MPCSettings(), helix20)
    rms, mx = position_error(res, HelixPath())
    # from 10 s on: measured 0.0193 cm RMS, 0.0194 cm max (2026-12-21)
    assert rms < 0.0004 and mx < 0.0004, (rms, mx)
    u_lim = np.asarray(P.tau_max)
    assert np.all(np.abs(res.u) <= u_lim + 1e-9) and np.all(np.isfinite(res.u))


def test_dmpc_paper_formulation_tracks_the_feasible_reference(helix20):
    res = run_dmpc(P, paper_settings(target="feasible"), helix20)
    rms, _ = position_error(res, HelixPath())
    assert rms < 0.0012, rms  # from 10 s on: measured 0.0624 cm (2026-12-21)


def test_an_agent_restarted_mid_run_rejoins_and_tracking_holds(helix20):
    """A fresh agent at step 80 (a restarted process: no plans of its own) starts from the
    target's inputs and its peers' plans; the loop keeps tracking."""
    res = run_dmpc(P, MPCSettings(), helix20, restart={"heave": 80, "yaw": 120})
    rms, mx = position_error(res, HelixPath())
    # from 10 s on: measured 0.0193 cm RMS, 0.0194 cm max, as without the restarts (2026-12-21)
    assert rms < 0.0004 and mx < 0.0004, (rms, mx)
    assert np.all(np.isfinite(res.u)) and np.all(np.abs(res.u) <= np.asarray(P.tau_max) + 1e-9)


def test_the_loop_recovers_from_an_outage_of_every_agent(helix20):
    """No agent plans for 1.3 s (all stopped or starved): the plant applies their plans
    shifted for 0.6 s, then the safe hold levels the robot, which is then far off the
    banked target. The MPCs' soft attitude bound keeps the recovery in the model's domain
    (without it the robot rolled over within 1 s, in processes and in this loop) and the
    loop gets back onto the path."""
    res = run_dmpc(P, MPCSettings(), helix20, outage=(95, 13))
    assert res.held_steps == 13 - (6 - 1)  # the plan of step 94 covers 95..99
    assert np.abs(res.x[:, 3:5]).max() < 1.3
    path = HelixPath().position(res.t)
    # back on the path at 20 s: measured 0.18 cm off (2026-12-21)
    assert np.linalg.norm(res.x[-1, :3] - path[-1]) < 0.004
    assert np.all(np.isfinite(res.u)) and np.all(np.abs(res.u) <= np.asarray(P.tau_max) + 1e-9)


def test_without_the_attitude_bound_the_outage_rolls_the_robot_over(helix20, monkeypatch):
    import agents.core as core
    from plant.core import PlantError

    monkeypatch.setattr(core, "ATTITUDE_WEIGHT", 0.0)
    with pytest.raises(PlantError, match="attitude"):
        run_dmpc(P, MPCSettings(jit=False), helix20, outage=(95, 13))


def test_a_failed_solve_falls_back_to_the_previous_plan_never_nan(helix20):
    from agents.solver import SolveResult

    agent = SubsystemAgent("surge", P, MPCSettings())
    x0 = np.asarray(INITIAL_STATE, float)
    xr, ur = helix20.window(0)
    first = agent.plan(0, 0, x0, RefWindow(xr, ur), {})
    assert first.status in ("ok", "max_iter")
    # the second failure falls back to the first fallback, which is the same plan
    for bad in (
        SolveResult(np.full(6, np.nan), np.nan, 3, "nan", 0.1),
        SolveResult(np.zeros(6), 1.0, 2, "qp_failed(-1)", 0.1),
    ):
        agent.solver.solve = lambda z0, p, bad=bad: bad
        xr, ur = helix20.window(1)
        plan = agent.plan(1, 0, x0, RefWindow(xr, ur), {})
        assert plan.status == f"fallback({bad.status})"
        assert_allclose(plan.u, shift_plan(first.u, 1))  # the previous plan, shifted
        assert np.all(np.isfinite(plan.x_pred)) and np.all(np.isfinite(plan.u))


def test_a_non_finite_prediction_is_replaced_and_reported():
    from agents.core import finite_prediction

    x0 = np.arange(12.0)
    bad = np.ones((7, 12))
    bad[3, 4] = np.nan
    x_pred, status = finite_prediction(bad, x0, "ok")
    assert np.all(x_pred == x0) and x_pred.shape == (7, 12) and "not finite" in status
    good, st = finite_prediction(np.ones((7, 12)), x0, "ok")
    assert st == "ok" and np.all(good == 1)


def test_centralised_fallback_on_solver_failure(helix20):
    from agents.solver import SolveResult

    c = CentralisedMPC(P, MPCSettings())
    x0 = np.asarray(INITIAL_STATE, float)
    first = c.plan(0, x0, RefWindow(*helix20.window(0)))
    c.solver.solve = lambda z0, p: SolveResult(np.full(30, np.nan), np.nan, 1, "nan", 0.1)
    plan = c.plan(1, x0, RefWindow(*helix20.window(1)))
    assert plan.status == "fallback(nan)"
    assert_allclose(plan.u, shift_plan(first.u, 1))
    assert np.all(np.isfinite(plan.x_pred))


def test_agent_rejects_an_unknown_subsystem():
    with pytest.raises(ValueError, match="unknown subsystem"):
        SubsystemAgent("sway", P, MPCSettings())


def test_centralised_mpc_plan_respects_limits(helix20):
    c = CentralisedMPC(P, MPCSettings())
    xr, ur = helix20.window(0)
    U, res = c.solve(np.asarray(INITIAL_STATE, float), RefWindow(xr, ur))
    assert U.shape == (6, 5) and np.all(np.isfinite(U))
    assert np.all(np.abs(U) <= np.asarray(P.tau_max) + 1e-9)


def test_fast_solver_and_ipopt_track_equally(helix20):
    """The same closed loop with the compiled Gauss-Newton SQP and with IPOPT: the same
    RMS error from 10 s on (measured 0.0624 cm each, 7.4e-9 m apart, 2026-12-21): they
    find the same optimum at every step, so any gap beyond the solvers' tolerances is a
    regression of one of them."""
    settings = paper_settings(target="feasible")
    fast = position_error(run_dmpc(P, settings, helix20), HelixPath())[0]
    ref = position_error(run_dmpc(P, settings.with_(solver="ipopt"), helix20), HelixPath())[0]
    assert abs(fast - ref) <= 2e-8, (fast, ref)


def test_backstepping_loop_tracks_the_feasible_target(helix20):
    """Backstepping in one process (no Zenoh): measured 0.87 cm RMS from 10 s on
    (2026-12-21), worse than MPC."""
    from agents.backstepping import BacksteppingController
    from plant.core import PlantSimulator

    ctrl = BacksteppingController(P, DT)
    sim = PlantSimulator(P, INITIAL_STATE, DT, 10)
    xs = [sim.x.copy()]
    for k in range(helix20.steps):
        tau = ctrl.control(sim.x, helix20.x_target[k])
        assert np.all(np.abs(tau) <= np.asarray(P.tau_max) + 1e-12)
        sim.step(tau, k * DT)
        xs.append(sim.x.copy())
    t = np.arange(len(xs)) * DT
    e = np.linalg.norm(np.array(xs)[:, :3] - HelixPath().position(t), axis=1)[t >= 10]
    assert np.sqrt(np.mean(e**2)) < 0.018  # measured 0.87 cm (2026-12-21)


@pytest.mark.parametrize("horizon", [1, 3])
def test_short_horizons_build_and_solve(horizon, tmp_path_factory):
    """The compiled solver handles N = 1 (a one-column Jacobian) and N = 3."""
    s = MPCSettings(horizon=horizon)
    agent = SubsystemAgent("yaw", P, s)
    ref = build_run_reference(
        P, HelixPath(), INITIAL_STATE, DT, 2.0, horizon, "feasible", tmp_path_factory.mktemp("c")
    )
    xr, ur = ref.window(0)
    plan = agent.plan(0, 0, np.asarray(INITIAL_STATE, float), RefWindow(xr, ur), {})
    assert plan.u.shape == (horizon,) and np.all(np.isfinite(plan.u))
    assert plan.x_pred.shape == (horizon + 1, 12)


def test_default_mixing_keeps_long_horizons_stable(tmp_path_factory):
    """With the rounds mixed as they were by default (``--combine mixing --rounds 3
    --attitude-smooth 0``; five rounds and the kink rounded left the target by 4.6 cm
    at alpha = 0.5), alpha = 0.5 fails at N = 20 for
    agents that optimise their own input alone (the Jacobi iteration of five agents loses
    stability on long horizons); the default, min(0.5, 3/N), tracks. One horizon of
    ``python -m bench.mixing``, which also flies other N and alpha = 0.5 for agents that
    optimise with a partner (it tracks too, 0.0081 cm off the target at 3 s, 2026-12-21)."""
    ref = build_run_reference(
        P, HelixPath(), INITIAL_STATE, DT, 3.0, 20, "feasible", tmp_path_factory.mktemp("c")
    )
    s = MPCSettings(horizon=20, jit=False, combine="mixing", rounds=3, attitude_smooth=0.0)
    assert s.mixing == pytest.approx(0.15)
    res = run_dmpc(P, s, ref)
    assert np.all(np.isfinite(res.u))
    # it follows the target (which itself banks up to 1.2 rad in the start-up): measured
    # 0.068 cm off it at 3 s (2026-12-21)
    assert np.linalg.norm(res.x[-1, :3] - ref.x_target[ref.steps, :3]) < 0.0015
    # alpha = 0.5 used to roll the robot over here; the MPC's soft attitude bound now
    # keeps it in the model's domain (measured 1.26 rad at most), but it still leaves the
    # target: measured 9.0 cm off it at 3 s (2026-12-21)
    bad = run_dmpc(P, s.with_(mixing=0.5, neighbours=0), ref)
    assert np.linalg.norm(bad.x[-1, :3] - ref.x_target[ref.steps, :3]) > 0.05
    assert np.abs(bad.x[:, 3:5]).max() < 1.45


def test_ipopt_with_compiled_functions_is_the_same_solver(tmp_path):
    """IPOPT whose NLP functions are generated C, compiled into the cache once: the same
    iterates as interpreted IPOPT on a bounded nonlinear least-squares problem, and a
    second build takes the cached library."""
    import casadi as ca

    z, p = ca.MX.sym("z", 3), ca.MX.sym("p", 2)
    r = ca.Function(
        "r_test", [z, p], [ca.vertcat(z[0] - p[0], 10 * (z[1] - z[0] ** 2), z[2] * p[1] - 1)]
    )
    lb, ub = np.full(3, -0.8), np.full(3, 0.8)
    plain = IpoptSolver(r, lb, ub)
    compiled = IpoptSolver(r, lb, ub, cache_dir=tmp_path)
    assert not plain.compiled and compiled.compiled
    (so,) = tmp_path.glob("ipopt_r_test-*.so")
    for pv in ([0.5, 2.0], [1.5, -3.0], [-0.2, 0.5]):
        a, b = plain.solve(np.zeros(3), np.array(pv)), compiled.solve(np.zeros(3), np.array(pv))
        assert a.status == b.status == "ok" and a.iterations == b.iterations
        assert_allclose(a.z, b.z, atol=1e-9)
        # within the bounds as IPOPT relaxes them (bound_relax_factor 1e-8)
        assert np.all(b.z >= lb - 2e-8) and np.all(b.z <= ub + 2e-8)
    mtime = so.stat().st_mtime_ns
    assert IpoptSolver(r, lb, ub, cache_dir=tmp_path).compiled
    assert so.stat().st_mtime_ns == mtime and len(list(tmp_path.glob("*.so"))) == 1
