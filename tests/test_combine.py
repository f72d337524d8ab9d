"""The combined rounds (``agents.combine``, ``agents.loop.combined_rounds``): in process,
iterations only, the same figures on any machine."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from e2e import ROOT

from agents.combine import Combination
from agents.core import (
    SUBSYSTEMS,
    CentralisedMPC,
    PeerPlan,
    RefWindow,
    SubsystemAgent,
    shift_plan,
    wrap_heading_reference,
)
from agents.loop import combined_rounds, exchange_rounds, run_loop
from common.control.settings import MPCSettings
from common.model.params import DT, INITIAL_STATE, RobotParams
from common.model.plant_params import load_plant_params
from common.model.sensors import load_sensors
from common.reference.path import load_path
from common.reference.run import build_run_reference, default_cache_dir

P = RobotParams()
SETTINGS = MPCSettings(combine="subspace")


@pytest.fixture(scope="module")
def hard_state():
    """The hard case's state at t = 8 s (robot 20 % heavier, the paper's force, exact
    sensors, estimator on), with the agents' newest plans there: k, x, window, d, plans."""
    ref = build_run_reference(
        P, load_path("helix"), INITIAL_STATE, DT, 9.0, SETTINGS.horizon, "feasible",
        str(default_cache_dir()),
    )  # fmt: skip
    kept = []

    def observe(k, x, window, disturbance, latest):
        if k == 80:
            kept.append((k, x, window, disturbance, latest))

    plant = load_plant_params(str(ROOT / "docs/examples/heavier20.toml"))
    run_loop("dmpc", P, SETTINGS, ref, plant, "paper", load_sensors("ideal", 0), True,
             observe=observe)  # fmt: skip
    return kept[0]


def rounds_costs(state, combine: str, rounds: int) -> tuple[list, float]:
    """J after each of ``rounds`` rounds (no early stop) from the state's plans, shifted,
    and the CMPC's J there (solved to 200 iterations)."""
    k, x, window, d, latest = state
    s = replace(SETTINGS, combine=combine)
    agents = {n: SubsystemAgent(n, P, s) for n in SUBSYSTEMS}
    mine = {n: PeerPlan(v.seq, v.round, v.u.copy()) for n, v in latest.items()}
    for a in agents.values():
        a.own = PeerPlan(mine[a.name].seq, 0, mine[a.name].u.copy())
    wrapped = RefWindow(wrap_heading_reference(window.x_ref, x[5]), window.u_ref)
    U0 = np.zeros((s.horizon, 5))
    for n, sub in SUBSYSTEMS.items():
        U0[:, sub.input_index] = shift_plan(latest[n].u, k - latest[n].seq)
    comb = Combination(agents["surge"].b)
    p = agents["surge"].b.pack(x, U0, wrapped, d)
    Uc, _ = CentralisedMPC(P, replace(s, max_iter=200)).solve(x, wrapped, U0, d)
    run = combined_rounds if combine == "subspace" else exchange_rounds
    costs = [comb.cost(U0, p)]
    for plans in run(agents, k, x, window, rounds, mine, d, 0.0):
        U = np.zeros_like(U0)
        for n, sub in SUBSYSTEMS.items():
            U[:, sub.input_index] = plans[n].u
        costs.append(comb.cost(U, p))
        if combine == "subspace":  # what the plans carry is that cost
            assert all(pl.cost == pytest.approx(costs[-1], rel=1e-12) for pl in plans.values())
    return costs, comb.cost(Uc, p)


def test_combined_rounds_never_raise_the_cost_and_reach_the_centralised_optimum(hard_state):
    """From the same plans, up to 10 rounds: the combined rounds' plant-wide cost never
    rises; after 5 rounds it is within 2.5e-6 of the CMPC's optimum (measured 8.7e-7) and
    it ends at it (7.4e-10, after 8 rounds: no combination lowered it further). The agents
    mixing their own plans (alpha 0.5) end 1.1e-4 above it after 10 rounds."""
    costs, j_cmpc = rounds_costs(hard_state, "subspace", 10)
    assert all(b <= a for a, b in zip(costs, costs[1:], strict=False)), costs
    gaps = [c / j_cmpc - 1 for c in costs]
    assert gaps[5] <= 2.5e-6, gaps
    assert -1e-9 <= gaps[-1] <= 2.5e-9, gaps
    mixed, _ = rounds_costs(hard_state, "mixing", 10)
    assert mixed[-1] / j_cmpc - 1 >= 3e-5, mixed


def test_a_move_that_raises_the_cost_is_not_taken(hard_state):
    """Responses that are all worse than the plans they answer (a push to the input
    limits) leave the plans as they were, at their cost."""
    k, x, window, d, latest = hard_state
    agent = SubsystemAgent("surge", P, SETTINGS)
    comb = Combination(agent.b)
    wrapped = RefWindow(wrap_heading_reference(window.x_ref, x[5]), window.u_ref)
    U = np.zeros((SETTINGS.horizon, 5))
    for n, sub in SUBSYSTEMS.items():
        U[:, sub.input_index] = shift_plan(latest[n].u, k - latest[n].seq)
    p = agent.b.pack(x, U, wrapped, d)
    j = comb.cost(U, p)
    bad = []
    for i in range(5):
        V = U.copy()
        V[:, i] = P.tau_max[i]
        bad.append(V)
    assert all(comb.cost(V, p) > j for V in bad)
    new, j_new, _ = comb.step(U, bad, [], p, j)
    assert j_new <= j and comb.cost(new, p) == pytest.approx(j_new, rel=1e-12)


def test_combine_is_checked():
    with pytest.raises(ValueError, match="combine must be 'mixing' or 'subspace'"):
        MPCSettings(combine="average").validate()


def test_the_smoothed_attitude_penalty_rounds_the_hinge_and_keeps_its_slope():
    """``attitude_smooth`` eps: the penalty's residual is eps log(1 + exp(h / eps)) of the
    roll h beyond 1.25 rad: within 1e-4 eps of the hinge 0.1 rad either side of the kink
    (4.5e-5 eps), never below it, and at the kink eps log 2 (times the weight)."""
    import casadi as ca

    from agents.core import ATTITUDE_SOFT_MAX, ATTITUDE_WEIGHT, ProblemBuilder

    eps = 0.01
    b = ProblemBuilder(P, replace(SETTINGS, attitude_smooth=eps))
    x = ca.MX.sym("x", 12)
    f = ca.Function("pen", [x], [b._attitude_residual([x, x])[0]])
    for roll in (0.0, 1.0, ATTITUDE_SOFT_MAX - 0.1, ATTITUDE_SOFT_MAX + 0.1, 1.4, -1.4):
        v = np.zeros(12)
        v[3] = roll
        hinge = ATTITUDE_WEIGHT * max(0.0, abs(roll) - ATTITUDE_SOFT_MAX)
        smooth = float(f(v))
        assert hinge <= smooth <= hinge + 1e-4 * ATTITUDE_WEIGHT * eps, (roll, smooth)
    v = np.zeros(12)
    v[3] = ATTITUDE_SOFT_MAX
    assert float(f(v)) == pytest.approx(ATTITUDE_WEIGHT * eps * np.log(2), rel=1e-3)
    with pytest.raises(ValueError, match="attitude_smooth must be in 0..0.1 rad"):
        MPCSettings(attitude_smooth=0.5).validate()


def test_a_plans_cost_and_response_are_checked_like_its_inputs():
    """``cost`` is a finite number not below 0; ``response`` maps subsystems to N inputs
    within their limits: anything else is a one-line MessageError with its reason."""
    from common.bus import messages as M

    n = SETTINGS.horizon
    base = {
        "seq": 3, "t": 3 * DT, "controller": "heave", "round": 0, "final": False,
        "u": [0.5] * n, "x_pred": [[0.0] * 12] * (n + 1), "solve_ms": 0.2, "status": "ok",
        "iterations": 2, "peer_seq": {}, "stale": False, "cost": 2.0, "stamp_ns": 1,
        "response": {"heave": [0.5] * n, "roll": [0.1] * n},
    }  # fmt: skip
    assert M.PLAN.decode(M.PLAN.encode(base))["response"]["roll"] == [0.1] * n
    for change, reason in (
        ({"cost": -1.0}, M.LIMIT),
        ({"cost": "1"}, M.TYPE),
        ({"response": {"cmpc": [0.5] * n}}, M.UNKNOWN_CONTROLLER),
        ({"response": {"roll": [0.1] * (n - 1)}}, M.SHAPE),
        ({"response": {"roll": [1e6] * n}}, M.LIMIT),
        ({"response": {"roll": [True] * n}}, M.TYPE),
        ({"response": [[0.1] * n]}, M.TYPE),
        ({"response": {}}, M.SHAPE),
    ):
        payload = M.codec.encode({**base, **change})
        with pytest.raises(M.MessageError) as err:
            M.PLAN.decode(payload)
        assert err.value.reason == reason, (change, err.value)
        assert "\n" not in str(err.value)


def test_agent_processes_agree_on_every_combination_and_the_cost_never_rises(tmp_path):
    """launch.py --combine subspace under the paper's force (lockstep, 5 s): every round
    the five agents report the same plant-wide cost of the same common plans; it never
    rises from round to round, nor to the final plans; each step starts from the final
    plans of the step before, shifted; each round message carries its agent's best
    response (its own input and its partner's); all stop at the same round. The summary
    counts no rise in 50 steps."""
    from e2e import load_summary, run_launch

    from common.control import registry
    from common.recording.mcap_io import read_recording

    out = tmp_path / "run"
    proc, _ = run_launch(out, "--combine", "subspace", "--disturbance", "paper",
                         "--duration", "5")  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    by = read_recording(str(out / "run.mcap")).by_topic()
    names = list(SUBSYSTEMS)
    rounds = {n: {(e.data["seq"], e.data["round"]): e.data for e in by[f"dmpc/rov0/round/{n}"]}
              for n in names}  # fmt: skip
    finals = {n: {e.data["seq"]: e.data for e in by[f"dmpc/rov0/plan/{n}"]} for n in names}
    for k in range(50):
        last = {finals[n][k]["round"] for n in names}
        assert len(last) == 1, (k, last)
        costs = []
        for r in range(last.pop() + 1):
            here = [rounds[n][(k, r)]["cost"] for n in names]
            assert max(here) - min(here) <= 1e-12 * max(here), (k, r, here)
            costs.append(here[0])
            for n in names:
                rows = {n, *registry.controller(n).partners[: SETTINGS.neighbours]}
                assert set(rounds[n][(k, r)]["response"]) == rows, (n, k, r)
        costs.append(finals[names[0]][k]["cost"])
        assert all(b <= a for a, b in zip(costs, costs[1:], strict=False)), (k, costs)
        for n in names:
            assert "response" not in finals[n][k]
            if k > 0:  # U_0 is the step before's final plans, shifted by a sample
                u0, before = rounds[n][(k, 0)]["u"], finals[n][k - 1]["u"]
                assert u0[:-1] == before[1:] and u0[-1] == before[-1], (n, k)
    s = load_summary(out)
    assert (s["cost_rises"], s["cost_steps"]) == (0, 50)
    assert "plant-wide cost   rose in 0 of 50 steps" in proc.stdout
