"""A controller process: its messages in, its core's plans out (``python -m agents NAME``).

The process only moves messages around the controller core (``agents.core`` and the
registry's other factories): it waits for ``state`` and ``reference`` of step k and, if
it exchanges plans, for the peers' plans it needs (bounded waits, ``agents.rounds``),
calls the core once per exchange round and publishes each plan.
"""

from __future__ import annotations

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

from .io import AgentIO, step_inputs, window_of
from .rounds import LatePeers, wanted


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
    log(name, f"{ctrl.doc}: N={settings.horizon}, built in {time.perf_counter() - t0:.1f} s")
    inbox = Inbox(latest_order=lambda p: (p.seq, p.round))
    faults = faults_from_args(config.args, name)
    with node_process(name, cfg.robot, config.zenoh, faults, cfg.clock) as (node, stop):
        stop.on_stop(inbox.close)
        io = AgentIO(name, inbox, settings.horizon, node)
        io.subscribe(node)
        node.publisher(node.keys.plan(name))
        node.declare_ready()
        try:
            loop = Exchange(node, inbox, stop, core, cfg) if ctrl.exchanges else None
            for k, state, window in steps(inbox, stop, node, loop and loop.resend):
                # the first step may initialise (the paper's scheme solves the centralised
                # problem at t = 0): the loop says it is busy for that long
                with heartbeat.busy(FIRST_STEP_BUSY_S) if k == 0 else nullcontext():
                    if loop is not None:
                        loop.step(k, state, window)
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
        self.peers = registry.peers_of(self.name)
        self.rounds = cfg.exchange_rounds
        self.timeout = cfg.peer_wait_s
        slow = cfg.slow_plan()
        self.slow = slow[1:] if slow and slow[0] == self.name else None
        self.late = LatePeers()
        self.was_late = False
        self.answered: dict = {}  # the final plan message of the last step answered

    def resend(self, seq: int) -> None:
        """Publish the final plan of step ``seq`` again (the plant re-sent that state)."""
        if self.answered.get("seq") == seq:
            self.node.publish(self.key, PLAN, {**self.answered, "resent": True})

    def step(self, k: int, state: dict, window) -> None:
        x0 = np.asarray(state["eta"] + state["nu"], dtype=float)
        d = DisturbanceEstimate.from_state(state)
        for r in range(self.rounds):
            want = wanted(k, r, self.rounds, self.peers)
            wait_on = self.late.to_wait_for(k, r, want)
            if wait_on:
                self.inbox.wait_for(lambda w=wait_on: self._all_in(w), self.timeout)
            if self.stop:
                return
            peer_plans, late = self._collect(k, r, want, state)
            ready_ns = time.time_ns()
            plan = self.core.plan(k, r, x0, window, peer_plans, disturbance=d)
            final = r == self.rounds - 1
            if final and self.slow and k % self.slow[1] == 0:
                time.sleep(self.slow[0] / 1e3)  # testing aid: a deliberately late plan
            msg = plan_message(plan, state, ready_ns, final, plan.stale or bool(late))
            sent = self.node.send(self.key, msg)
            if final:
                self.answered = sent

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
        yield k, state, window_of(ref)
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
    )
