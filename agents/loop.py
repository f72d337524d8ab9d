"""A whole run in one process: the plant core, the sensors, the estimator core and the
controller cores (the five agents exchanging plans by function call, round for round as
they do over Zenoh). For tests, benchmarks and the robustness study."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.control import registry
from common.control.registry import inputs_of
from common.control.settings import MPCSettings
from common.model.params import INITIAL_STATE, RobotParams
from common.model.plant_params import PlantParams
from common.model.sensors import Sensors, fed_sensors
from common.reference.run import RunReference
from plant.core import Coverage, PlantError, PlantSimulator

from .combine import Cooperation
from .core import (
    SUBSYSTEMS,
    PeerPlan,
    Plan,
    RefWindow,
    SubsystemAgent,
    shift_plan,
    wrap_heading_reference,
)
from .rounds import converged


@dataclass
class LoopResult:
    t: np.ndarray  #: (K+1,)
    x: np.ndarray  #: (K+1, 12) plant states (the truth)
    u: np.ndarray  #: (K, 5) applied actuated forces
    solve_ms: dict  #: subsystem -> list of solve times
    statuses: dict
    held_steps: int = 0  #: steps on which the safe hold gave some input (outage)
    x_est: np.ndarray | None = None  #: (K+1, 12) what the controllers used (an estimator's)
    d_hat: np.ndarray | None = None  #: (K+1, 6) the estimated disturbance force
    d_rate: np.ndarray | None = None  #: (K+1, 6) its estimated rate of change
    sigma: np.ndarray | None = None  #: (K+1, 24) the estimate's standard deviations
    saturated: int = 0  #: steps on which a thruster was at its limit
    #: what else a run measured: "chance", (K+1, models) each estimator model's chance
    extra: dict = field(default_factory=dict)


def run_loop(
    controller: str,
    params: RobotParams,
    settings: MPCSettings,
    ref: RunReference,
    plant: PlantParams | None = None,
    disturbance: str = "none",
    sensors: Sensors | None = None,
    estimator: bool = False,
    x0=INITIAL_STATE,
    plant_substeps: int = 10,
    observe=None,
) -> LoopResult:
    """One run of scheme ``controller`` (``common.control.registry``) on the plant
    ``plant`` (None: the model), with ``sensors`` (None: ideal) and, with ``estimator``,
    the EKF between them and the controllers (``estimator.core``), as the processes do.
    ``observe(k, x, window, disturbance, latest)``, if given, sees every step's inputs
    before the controllers plan (``latest``: the agents' newest plans, a copy).

    A step that leaves the model's domain raises the plant's ``PlantError``, given
    ``t_s`` (that step's time, s) and ``t``, ``x`` (the times and true states flown until
    then, the last one still inside the domain)."""
    from estimator.core import make_estimator

    true = plant or PlantParams(params, 0.0)
    sim = PlantSimulator(
        true.robot, x0, settings.dt, plant_substeps, disturbance, true.time_constant
    )
    ctrls = registry.scheme(controller)
    cores = {c.name: c.build(params, settings) for c in ctrls}
    cover = Coverage(params, inputs_of(cores))
    suite = sensors or fed_sensors("ideal")
    ekf = make_estimator(params, settings.dt, settings.substeps, suite.suite) if estimator else None
    K = ref.steps
    xs, us, est, sg = [sim.x.copy()], [], [], []
    dh, dr, chance = [], [], []
    solve_ms = {n: [] for n in cores}
    statuses = {n: {} for n in cores}
    latest: dict[str, PeerPlan] = {}
    tau_cmd, saturated = np.zeros(6), 0
    for k in range(K + 1):
        x_true = sim.x.copy()
        disturbance = None
        if ekf is None:
            x = x_true
        else:
            readings = suite.sample(k, x_true)
            if not ekf.started:
                ekf.start(readings, x0)
                e = ekf.estimate()
            else:
                e = ekf.step(tau_cmd, readings)
            x, disturbance = e.x, e.disturbance
            dh.append(e.d)
            dr.append(e.d_rate)
            sg.append(e.sigma)
            chance.append(ekf.chance.copy())
        est.append(np.asarray(x, dtype=float).copy())
        if k == K:
            break
        window = RefWindow(*ref.window(k))
        if observe is not None:
            observe(k, np.array(x, dtype=float), window, disturbance, dict(latest))
        if all(c.exchanges for c in ctrls):
            rounds = rounds_of(settings)(
                cores, k, x, window, settings.rounds, latest, disturbance, settings.round_tol
            )
            for plans in rounds:
                for n, p in plans.items():
                    solve_ms[n].append(p.solve_ms)
                    statuses[n][p.status] = statuses[n].get(p.status, 0) + 1
            samples = {n: list(latest[n].u) for n in cores}
        else:
            samples = {}
            for c in ctrls:
                p = cores[c.name].plan(k, x, window, disturbance=disturbance)
                solve_ms[c.name].append(p.solve_ms)
                statuses[c.name][p.status] = statuses[c.name].get(p.status, 0) + 1
                samples[c.name] = c.samples(p.u.tolist())
        u5, _ = cover.command(k, x, samples)
        try:
            res = sim.step(u5, k * settings.dt)
        except PlantError as exc:  # the run ends here: when, and what it flew until then
            exc.t_s = k * settings.dt
            exc.t, exc.x = np.arange(len(xs)) * settings.dt, np.array(xs)
            raise
        tau_cmd = res.tau_cmd
        saturated += bool(res.allocation.saturated)
        xs.append(sim.x.copy())
        us.append(u5)
    return LoopResult(
        np.arange(K + 1) * settings.dt,
        np.array(xs),
        np.array(us),
        solve_ms,
        statuses,
        x_est=np.array(est),
        d_hat=np.array(dh) if dh else None,
        d_rate=np.array(dr) if dr else None,
        sigma=np.array(sg) if sg else None,
        saturated=saturated,
        extra={"chance": np.array(chance)} if chance else {},
    )


def run_dmpc(
    params: RobotParams,
    settings: MPCSettings,
    ref: RunReference,
    disturbance: str = "none",
    x0=INITIAL_STATE,
    plant_substeps: int = 10,
    restart: dict | None = None,
    outage: tuple[int, int] | None = None,
) -> LoopResult:
    """``restart``: {subsystem: step}: that agent is replaced by a fresh one (no memory of
    its plans) at that step, as a restarted process rejoins. ``outage`` (start, steps): no
    agent plans in those steps (all stopped, or starved); the plant covers them as the
    plant process does (``plant.core.Coverage``: shifted plans, then the safe hold)."""
    agents = {n: SubsystemAgent(n, params, settings) for n in SUBSYSTEMS}
    restart = restart or {}
    cover = Coverage(params, inputs_of(SUBSYSTEMS))
    held = 0
    plant = PlantSimulator(params, x0, settings.dt, plant_substeps, disturbance)
    K = ref.steps
    xs, us = [plant.x.copy()], []
    solve_ms = {n: [] for n in agents}
    statuses = {n: {} for n in agents}
    latest: dict[str, PeerPlan] = {}  # each agent's newest plan
    for k in range(K):
        x = plant.x.copy()
        window = RefWindow(*ref.window(k))
        for n, at in restart.items():
            if at == k:
                agents[n] = SubsystemAgent(n, params, settings)
        if outage is not None and outage[0] <= k < outage[0] + outage[1]:
            u5, out = cover.command(k, x, {n: None for n in SUBSYSTEMS})
            held += bool(out)
        else:
            for plans in rounds_of(settings)(
                agents, k, x, window, settings.rounds, latest, tol=settings.round_tol
            ):
                for n, p in plans.items():
                    solve_ms[n].append(p.solve_ms)
                    statuses[n][p.status] = statuses[n].get(p.status, 0) + 1
            u5, _ = cover.command(k, x, {n: list(latest[n].u) for n in SUBSYSTEMS})
        plant.step(u5, k * settings.dt)
        xs.append(plant.x.copy())
        us.append(u5)
    return LoopResult(
        np.arange(K + 1) * settings.dt, np.array(xs), np.array(us), solve_ms, statuses, held
    )


def exchange_rounds(
    agents: dict,
    k: int,
    x,
    window: RefWindow,
    rounds: int,
    latest: dict,
    disturbance=None,
    tol: float = 0.0,
):
    """Yield every agent's plans of each round of step k, each agent given the peer plans
    the processes give it (``agents.rounds``: in round 0 the peers' newest, the final ones
    of the step before; a plan not made, e.g. in an outage, replaced by that peer's
    newest), until the plans agree (``converged`` with ``tol``) or ``rounds`` are done.
    ``latest`` (name -> PeerPlan) is kept up to date: after the last round, the finals."""
    made: dict[tuple, PeerPlan] = {}  # (seq, round, name) -> plan, this step's
    before = {n: shift_plan(p.u, 1) for n, p in latest.items() if p.seq == k - 1}
    for r in range(rounds):
        plans = {}
        for n, agent in agents.items():
            peers = {}
            for m in agents:
                pp = made.get((k, r - 1, m)) if r > 0 else None
                pp = pp or latest.get(m)
                if m != n and pp is not None:
                    peers[m] = pp
            plans[n] = agent.plan(k, r, x, window, peers, disturbance=disturbance)
        for n, p in plans.items():
            made[(k, r, n)] = latest[n] = PeerPlan(p.seq, p.round, p.u)
        yield plans
        now = {n: p.u for n, p in plans.items()}
        if converged(now, before, tol):
            return
        before = now


def rounds_of(settings: MPCSettings):
    """The exchange of the settings (``MPCSettings.combined``): ``combined_rounds``, or
    ``exchange_rounds`` (each agent mixes its own plan; the paper's one exchange)."""
    return combined_rounds if settings.combined else exchange_rounds


def combined_rounds(
    agents: dict,
    k: int,
    x,
    window: RefWindow,
    rounds: int,
    latest: dict,
    disturbance=None,
    tol: float = 0.0,
):
    """Yield every agent's plans after each round of step k, combined (``agents.combine``
    ``Cooperation``, the agent processes' protocol): each round every agent's best
    response to the common plans, then the combination that every agent computes alike
    (here once: in one process every agent has the same numbers), until no input changes
    by ``tol`` or more or ``rounds`` are done. The plans after round r are the agents'
    columns of the combined plans U_{r+1}, each with their cost J (it never rises) and
    the agent's response in round r; the last are the step's final plans. (Over the bus
    an agent's round-r message carries U_r, the plans it responded to: the plans yielded
    here after round r are its round r + 1 message's, or its final plan.)"""
    names = list(agents)
    first = agents[names[0]]
    x = np.asarray(x, dtype=float)
    window = RefWindow(wrap_heading_reference(window.x_ref, x[5]), window.u_ref)
    for a in agents.values():
        if getattr(a, "cooperation", None) is None:
            a.cooperation = Cooperation(a)
    coop = first.cooperation
    U = coop.start(k, x, window, disturbance, latest)
    for r in range(rounds):
        answers = {n: agents[n].cooperation.respond(x, U, window, disturbance) for n in names}
        p = answers[names[0]][2]
        responses = {n: agents[n].cooperation.rows(V) for n, (V, _, _, _) in answers.items()}
        reported = {n: U[:, agents[n].sub.input_index] for n in names}
        U, cost, stop = coop.combine(U, reported, responses, p, tol)
        last = stop or r == rounds - 1
        x_pred = np.asarray(first._rollout(p, U.T)).T
        plans = {}
        for n, (_, res, _, _) in answers.items():
            i = agents[n].sub.input_index
            status = res.status if res.usable else f"fallback({res.status})"
            plans[n] = Plan(n, k, r, U[:, i].copy(), x_pred, res.solve_ms, status,
                            res.iterations, cost=cost, response=responses[n])  # fmt: skip
            latest[n] = PeerPlan(k, r, U[:, i].copy())
        if last:
            coop.finish(k, U)
        yield plans
        if last:
            return
