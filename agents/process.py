"""A controller process: its messages in, its core's plans out (``python -m agents NAME``).

The process only moves messages around the controller core (``agents.core`` and the
registry's other factories): it waits for ``state`` and ``reference`` of step k and, if
it exchanges plans, for the peers' plans it needs (bounded waits, ``agents.rounds``),
calls the core once per exchange round and publishes each plan.
"""

from __future__ import annotations

import math
import time
from contextlib import nullcontext

import numpy as np

from common.bus.messages import PLAN, PlanMessage
from common.bus.transport import Inbox, faults_from_args
from common.control import registry
from common.model.disturbance import DisturbanceEstimate
from common.model.params import RobotParams
from common.process import heartbeat
from common.process.lifecycle import ProcessConfig, log, node_process, process_parser

from .combine import Cooperation
from .core import (
    Plan,
    RefWindow,
    finite_prediction,
    shift_plan,
    wrap_heading_reference,
)
from .io import AgentIO, step_inputs, window_of
from .rounds import LatePeers, converged, wanted


def build_parser():
    """The command line: the controller's name, the run's settings, the Zenoh flags."""
    description = (
        "One controller of a run: a subsystem NMPC of the distributed MPC, or a baseline "
        "deciding all five inputs. It takes the run's settings as launch.py passes them."
    )
    return process_parser("agents", description, registry.NAMES)


#: how long the first step may keep an agent's loop from beating, s
FIRST_STEP_BUSY_S = 30.0


def run(config: ProcessConfig) -> int:
    """Build the core, join the run, plan every step until the run ends or a signal."""
    cfg, name = config.run, config.role
    ctrl = registry.controller(name)
    if name not in cfg.controllers:  # the plant would not take its plans
        raise ValueError(
            f"{name} is not a controller of --controller {cfg.controller} "
            f"({', '.join(cfg.controllers)}); pass the run's --controller"
        )
    settings = cfg.mpc_settings()
    t0 = time.perf_counter()
    core = ctrl.build(RobotParams(), settings)
    combined = ctrl.exchanges and settings.combined
    # the combination's weight problems are built with the core, before the agent says it
    # is ready: building them on the loop kept it from beating (a hung agent, restarted)
    coop = Cooperation(core) if combined else None
    log(name, f"{ctrl.doc}: N={settings.horizon}, built in {time.perf_counter() - t0:.1f} s")
    inbox = Inbox(latest_order=lambda p: (p.seq, p.round))
    faults = faults_from_args(config.args, name)
    with node_process(name, cfg.robot, config.zenoh, faults, cfg.clock) as (node, stop):
        stop.on_stop(inbox.close)
        io = AgentIO(name, inbox, settings.horizon, node)
        io.subscribe(node)
        node.publisher(node.keys.plan(name))
        if ctrl.exchanges:
            node.publisher(node.keys.round(name))
        node.declare_ready()
        try:
            loop = None
            if combined:
                loop = CombinedExchange(node, inbox, stop, core, cfg, coop)
            elif ctrl.exchanges:
                loop = Exchange(node, inbox, stop, core, cfg)
            for k, state, ref in steps(inbox, stop, node, loop and loop.resend):
                window = window_of(ref)
                # the first step may initialise (the paper's scheme solves the centralised
                # problem at t = 0): the loop says it is busy for that long
                with heartbeat.busy(FIRST_STEP_BUSY_S) if k == 0 else nullcontext():
                    if loop is not None:
                        loop.step(k, state, window, ref.get("final_rounds") or {})
                    else:
                        ready_ns = time.time_ns()
                        x0 = state["eta"] + state["nu"]
                        d = DisturbanceEstimate.from_state(state)
                        plan = core.plan(k, x0, window, disturbance=d)
                        node.send(node.keys.plan(name), plan_message(plan, state, ready_ns))
            return 130 if stop else 0  # stopped by a signal, not by the run's end
        finally:
            io.final_report()
            inbox.close()


class Exchange:
    """One subsystem's rounds of a step: wait (bounded) for the peers' plans it needs,
    plan, publish; ``--slow`` holds back its final plan when it names this controller."""

    def __init__(self, node, inbox: Inbox, stop, core, cfg):
        self.node, self.inbox, self.stop, self.core = node, inbox, stop, core
        self.name = core.name
        self.key = node.keys.plan(self.name)
        self.round_key = node.keys.round(self.name)
        self.peers = registry.peers_of(self.name)
        self.rounds = cfg.exchange_rounds
        self.tol = cfg.round_tol
        self.own: dict = {}  #: (seq, round) -> this agent's plan inputs, this and last step
        self.timeout = cfg.peer_wait_s
        self.lockstep = cfg.clock != "realtime"
        slow = cfg.slow_plan()
        self.slow = slow[1:] if slow and slow[0] == self.name else None
        self.late = LatePeers()
        self.was_late = False
        self.answered: dict = {}  # the final plan message of the last step answered

    def resend(self, seq: int) -> None:
        """Publish the final plan of step ``seq`` again (the plant re-sent that state)."""
        if self.answered.get("seq") == seq:
            self.node.publish(self.key, PLAN, {**self.answered, "resent": True})

    def step(self, k: int, state: dict, window, final_rounds: dict) -> None:
        """Rounds until the plans agree (``agents.rounds.converged``) or ``--rounds`` are
        done: each round's plan on ``round/<name>`` to the peers, the final one on
        ``plan/<name>`` to the plant."""
        x0 = np.asarray(state["eta"] + state["nu"], dtype=float)
        d = DisturbanceEstimate.from_state(state)
        before = {}
        for r in range(self.rounds):
            want = wanted(k, r, final_rounds, self.peers)
            wait_on = self._to_wait_for(k, r, want)
            if wait_on:
                self.inbox.wait_for(lambda w=wait_on: self._all_in(w), self.timeout)
            if self.stop:
                return
            if r == 0:  # what round 0's plans are made from (after the wait: all of them)
                before = self._finals_shifted(k, final_rounds)
            peer_plans, late = self._collect(k, r, want, state)
            ready_ns = time.time_ns()
            plan = self.core.plan(k, r, x0, window, peer_plans, disturbance=d)
            self.own = {key: u for key, u in self.own.items() if key[0] >= k - 1}
            self.own[(k, r)] = plan.u
            stale = plan.stale or bool(late)
            self.node.send(self.round_key, plan_message(plan, state, ready_ns, False, stale))
            if r < self.rounds - 1:
                if self.tol <= 0:
                    continue
                # the peers' plans of this round: every agent tests the same plans
                got = self._await_round(k, r)
                if got is None:
                    return
                now = {p: pp.u for p, pp in got.items()}
                # a peer that missed this wait is late as at any other (not waited for
                # again until its readmission): with the exchange stopping at round 0, no
                # later round would say so, and every step would wait for it in vain
                self.late.update(k, sorted(set(self.peers) - set(now)), set(now))
                now[self.name] = plan.u
                if not converged(now, before, self.tol):
                    before = now
                    continue
            self.final(k, r, plan, state, ready_ns, stale)
            return

    def final(self, k: int, r: int, plan, state: dict, ready_ns: int, stale: bool) -> None:
        """Round r is step k's last: its plan, final, to the plant."""
        if self.slow and k % self.slow[1] == 0:
            time.sleep(self.slow[0] / 1e3)  # testing aid: a deliberately late plan
        self.answered = self.node.send(self.key, plan_message(plan, state, ready_ns, True, stale))

    def _finals_shifted(self, k: int, final_rounds: dict) -> dict:
        """Every agent's final plan of step k - 1 that the plant applied (``final_rounds``)
        shifted to step k (name -> inputs), as far as this agent has them."""
        if k == 0:
            return {}
        out = {}
        mine = self.own.get((k - 1, final_rounds.get(self.name)))
        if mine is not None:
            out[self.name] = shift_plan(mine, 1)
        for p in self.peers:
            pp = self.inbox.get(("plan", k - 1, final_rounds.get(p), p))
            if pp is not None:
                out[p] = shift_plan(pp.u, 1)
        return out

    def _to_wait_for(self, k: int, r: int, want: list) -> list:
        """The plans to wait for: in lockstep every one (so that every agent plans on, and
        tests, the same plans: the run is deterministic and they stop at the same round);
        on the wall clock not those of a peer late before until its readmission is due."""
        return want if self.lockstep else self.late.to_wait_for(k, r, want)

    def _await_round(self, k: int, r: int) -> dict | None:
        """The peers' plans of round r of step k (peer -> PeerPlan) once they are in, or
        the bounded wait for those worth waiting for is over; None if stopped."""
        wait_on = self._to_wait_for(k, r + 1, [(k, r, p) for p in self.peers])
        if wait_on:
            self.inbox.wait_for(lambda w=wait_on: self._all_in(w), self.timeout)
        if self.stop:
            return None
        return {p: pp for p in self.peers if (pp := self.inbox.get(("plan", k, r, p)))}

    def _all_in(self, wait_on) -> bool:
        return all(self.inbox.get(("plan",) + w) is not None for w in wait_on)

    def _collect(self, k: int, r: int, want, state) -> tuple[dict, list]:
        """The peers' plans for this round (a late peer's newest instead), and who was late
        (an event, on stderr once per run of late rounds)."""
        peer_plans, came = {}, set()
        for w in want:
            pp = self.inbox.get(("plan",) + w)
            if pp is not None:
                came.add(w[2])
            pp = pp or self.inbox.latest(w[2])
            if pp is not None:
                peer_plans[w[2]] = pp
        for p in self.peers:  # one with no plan applied last step: its newest, if any
            if p not in peer_plans and (pp := self.inbox.latest(p)) is not None:
                peer_plans[p] = pp
        late = sorted({w[2] for w in want} - came)
        self.late.update(k, late, came)
        if late:
            text = f"step {k} round {r}: {', '.join(late)} late, using their newest plans"
            self.node.event(
                "stale",
                text,
                "warning",
                k,
                state["t"],
                data={"late": late},
                stderr=not self.was_late,
            )
        self.was_late = bool(late)
        return peer_plans, late


class CombinedExchange(Exchange):
    """One subsystem's combined rounds of a step (``agents.combine.Cooperation``): each
    round its best response to the common plans on ``round/<name>`` (with its own column
    of them and their cost), then, with its peers' of the round in (bounded waits), the
    combination every agent computes alike; the last one's own column, final, on
    ``plan/<name>``."""

    def __init__(self, node, inbox: Inbox, stop, core, cfg, coop: Cooperation):
        super().__init__(node, inbox, stop, core, cfg)
        self.coop = coop

    def step(self, k: int, state: dict, window, final_rounds: dict) -> None:
        if self.late.absent:
            # a peer is absent (late at a wait, not back since): the agents no longer
            # hold the same plans, which the combination needs, and each would combine
            # other data. Until every peer is back the step's rounds are mixed, each agent
            # moving its own plan (measured beside a CPU hog with two peers cut off for
            # 2 s and 15 s: combined regardless, 0.080 cm off the path; mixed, 0.021 cm)
            self.coop.last = None  # back, it starts from the peers' newest plans
            return super().step(k, state, window, final_rounds)
        x0 = np.asarray(state["eta"] + state["nu"], dtype=float)
        d = DisturbanceEstimate.from_state(state)
        window = RefWindow(wrap_heading_reference(window.x_ref, x0[5]), window.u_ref)
        newest = {p: pp for p in self.peers if (pp := self.inbox.latest(p)) is not None}
        U = self.coop.start(k, x0, window, d, newest)
        i = self.coop.i
        missing = False  # a peer's column of U was not reported in the round before
        for r in range(self.rounds):
            ready_ns = time.time_ns()
            V, res, p, cost = self.coop.respond(x0, U, window, d)
            mine = self.coop.rows(V)
            status = res.status if res.usable else f"fallback({res.status})"
            x_pred, status = finite_prediction(np.asarray(self.core._rollout(p, U.T)).T, x0, status)
            plan = Plan(self.name, k, r, U[:, i].copy(), x_pred, res.solve_ms, status,
                        res.iterations, cost=cost, response=mine)  # fmt: skip
            self.node.send(self.round_key, plan_message(plan, state, ready_ns, False, missing))
            got = self._await_round(k, r)
            if got is None:
                return
            late = sorted(set(self.peers) - set(got))
            self.late.update(k, late, set(got))
            if late and not self.was_late:
                text = f"step {k} round {r}: {', '.join(late)} late, combined without them"
                self.node.event("stale", text, "warning", k, state["t"], data={"late": late})
            self.was_late, missing = bool(late), bool(late)
            reported = {q: pp.u for q, pp in got.items()}
            responses = {q: pp.response for q, pp in got.items() if pp.response}
            responses[self.name] = mine
            U, cost, stop = self.coop.combine(U, reported, responses, p, self.tol)
            if stop or r == self.rounds - 1:
                x_pred, status = finite_prediction(
                    np.asarray(self.core._rollout(p, U.T)).T, x0, status
                )
                final = Plan(self.name, k, r, U[:, i].copy(), x_pred, res.solve_ms, status,
                             res.iterations, cost=cost)  # fmt: skip
                self.coop.finish(k, U)
                self.final(k, r, final, state, ready_ns, missing)
                return


def steps(inbox: Inbox, stop, node, on_resend=None):
    """Yield (k, state, reference window) for every step to plan, in order; when behind
    (realtime) skip to the newest state. Ends on the final state, a signal or close. While
    waiting, a re-sent state of the step just answered (the plant has not got every plan
    for it) calls ``on_resend(k - 1)``, which publishes that plan again."""
    k = 0
    while not stop:
        newest = max([s for s in inbox.seqs("state") if s >= k], default=k)
        if newest > k:
            node.event("skipped", f"skipped steps {k}..{newest - 1}", "warning", k)
            k = newest

        def ready(k=k):
            resent = on_resend is not None and inbox.get(("resent", k - 1)) is not None
            return step_inputs(inbox, k) or resent

        got = inbox.wait_for(ready, 1.0)
        if got is True:
            inbox.pop(("resent", k - 1))
            on_resend(k - 1)
            continue
        if not got:  # timed out (None), or closed (False)
            if inbox.closed:
                return
            continue
        state, ref = got
        if state["final"]:
            return
        heartbeat.step(state["t"])
        yield k, state, ref
        inbox.discard_before(k - 1)
        k += 1


def plan_message(plan, state: dict, ready_ns: int, final=True, stale=False) -> PlanMessage:
    """The ``plan`` message (contract) of a core's Plan for the state it answers."""
    return PlanMessage(
        seq=plan.seq,
        t=state["t"],
        controller=plan.controller,
        round=plan.round,
        final=final,
        u=plan.u.tolist(),
        x_pred=plan.x_pred.tolist(),
        solve_ms=plan.solve_ms,
        status=plan.status,
        iterations=plan.iterations,
        peer_seq={n: int(v) for n, v in plan.peer_seq.items()},
        stale=bool(stale),
        state_recv_ns=state["_recv_ns"],
        ready_ns=ready_ns,
        # (a cost that overflowed, of plans that leave the model's domain, is not sent)
        cost=plan.cost if plan.cost is not None and math.isfinite(plan.cost) else None,
        response=None
        if plan.response is None
        else {n: v.tolist() for n, v in plan.response.items()},
    )
