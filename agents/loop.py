"""The whole DMPC loop in one process: the plant core and the five agent cores exchanging
plans by function call, round for round as they do over Zenoh. For tests and benchmarks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.control.registry import inputs_of
from common.control.settings import MPCSettings
from common.model.params import INITIAL_STATE, RobotParams
from common.reference.run import RunReference
from plant.core import Coverage, PlantSimulator

from .core import SUBSYSTEMS, PeerPlan, RefWindow, SubsystemAgent
from .rounds import wanted


@dataclass
class LoopResult:
    t: np.ndarray  #: (K+1,)
    x: np.ndarray  #: (K+1, 12) plant states
    u: np.ndarray  #: (K, 5) applied actuated forces
    solve_ms: dict  #: subsystem -> list of solve times
    statuses: dict
    held_steps: int = 0  #: steps on which the safe hold gave some input (outage)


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
            for plans in exchange_rounds(agents, k, x, window, settings.rounds, latest):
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


def exchange_rounds(agents: dict, k: int, x, window: RefWindow, rounds: int, latest: dict):
    """Yield every agent's plans of each round of step k, each agent given the peer plans
    the processes give it (``agents.rounds.wanted``; a plan not made, e.g. in an outage,
    replaced by that peer's newest). ``latest`` (name -> PeerPlan) is kept up to date."""
    made: dict[tuple, PeerPlan] = {}  # (seq, round, name) -> plan, this step's
    for r in range(rounds):
        plans = {}
        for n, agent in agents.items():
            peers = {}
            for w in wanted(k, r, rounds, [m for m in agents if m != n]):
                pp = made.get(w) or latest.get(w[2])
                if pp is not None:
                    peers[w[2]] = pp
            plans[n] = agent.plan(k, r, x, window, peers)
        for n, p in plans.items():
            made[(k, r, n)] = latest[n] = PeerPlan(p.seq, p.round, p.u)
        yield plans
