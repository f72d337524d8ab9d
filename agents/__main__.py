"""A subsystem agent process: ``python -m agents surge --robot rov0 ...`` (one per input).

The wrapper only moves messages around the controller core (``agents.core``): it waits for
``state`` and ``reference`` of step k, for the peers' plans it needs (bounded waits), calls
``SubsystemAgent.plan`` once per exchange round and publishes each plan.
"""
from __future__ import annotations

import signal
import time

import numpy as np

from common.cli import Parser, fraction, int_in, positive_float, run_entry_point
from common.keys import check_robot
from common.messages import EVENT, PLAN, REFERENCE, STATE, MessageError
from common.node import Node, die_with_parent, log
from common.params import RobotParams
from common.settings import WEIGHT_SETS, MPCSettings, default_mixing
from common.transport import Inbox, add_zenoh_args, config_from_args, open_session

from .backstepping import BacksteppingAgent
from .core import SUBSYSTEM_NAMES, CentralisedMPC, PeerPlan, RefWindow, SubsystemAgent


def build_parser() -> Parser:
    ap = Parser(prog="agents", description="One single-input subsystem NMPC of the distributed MPC.")
    ap.add_argument("role", choices=SUBSYSTEM_NAMES + ("cmpc", "bsc"), help="which subsystem (its input and velocity); cmpc: the centralised MPC of all five inputs; bsc: the backstepping baseline")
    ap.add_argument("--robot", default="rov0", help="robot name, key prefix dmpc/<robot>/")
    ap.add_argument("--dmpc", choices=["paper", "coop"], default="coop", help="formulation")
    ap.add_argument("--rounds", type=int_in(1, 50), default=3, help="exchange rounds per step")
    ap.add_argument("--mixing", type=fraction, default=None, help="alpha in (0, 1] (default: min(0.5, 3/N) coop, 1 paper)")
    ap.add_argument("--horizon", type=int_in(1, 100), default=6)
    ap.add_argument("--weights", choices=sorted(WEIGHT_SETS), default="tuned")
    ap.add_argument("--solver", choices=["sqp", "ipopt"], default="sqp")
    ap.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep", help="the plant's clock (sets the default peer timeout)")
    ap.add_argument("--peer-timeout", type=positive_float, default=None, help="seconds to wait for a peer's plan before using its newest, marked stale (default 5 lockstep, 0.02 realtime)")
    ap.add_argument("--delay-ms", type=positive_float, default=None, help="testing aid: hold back the final plan of every --delay-every-th step by this long")
    ap.add_argument("--delay-every", type=int_in(1, 10**9), default=10, help="testing aid: see --delay-ms")
    add_zenoh_args(ap)
    return ap


def settings_from_args(cfg) -> MPCSettings:
    return MPCSettings(
        horizon=cfg.horizon,
        formulation=cfg.dmpc,
        rounds=cfg.rounds,
        mixing=cfg.mixing or default_mixing(cfg.dmpc, cfg.horizon),
        weights=WEIGHT_SETS[cfg.weights],
        solver=cfg.solver,
    ).validate()


class AgentIO:
    """Callbacks that validate incoming messages and file them in the inbox."""

    def __init__(self, name: str, inbox: Inbox, horizon: int):
        self.name = name
        self.inbox = inbox
        self.N = horizon

    def on_state(self, sample):
        recv = time.time_ns()
        try:
            msg = STATE.decode(bytes(sample.payload))
        except MessageError as exc:
            return self.inbox.reject(str(exc).split(":")[0])
        msg["_recv_ns"] = recv
        self.inbox.put(("state", msg["seq"]), msg)

    def on_reference(self, sample):
        try:
            msg = REFERENCE.decode(bytes(sample.payload))
            if len(msg["x_ref"]) != self.N + 1 or len(msg["u_ref"]) != self.N:
                raise MessageError("reference: window length does not match the horizon")
        except MessageError as exc:
            return self.inbox.reject(str(exc).split(":")[0])
        self.inbox.put(("ref", msg["seq"]), msg)

    def on_plan(self, sample):
        try:
            msg = PLAN.decode(bytes(sample.payload))
            peer = msg["controller"]
            if peer not in SUBSYSTEM_NAMES or peer == self.name:
                return
            u = msg["u"]
            if not (isinstance(u, list) and len(u) == self.N and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in u)):
                raise MessageError(f"plan.u: expected {self.N} numbers")
        except MessageError as exc:
            return self.inbox.reject(str(exc).split(":")[0])
        plan = PeerPlan(msg["seq"], msg["round"], np.asarray(msg["u"], dtype=float))
        self.inbox.put(("plan", msg["seq"], msg["round"], peer), plan, latest_key=peer)

    def on_event(self, sample):
        try:
            msg = EVENT.decode(bytes(sample.payload))
        except MessageError:
            return
        if msg["source"] == "plant" and msg["kind"] in ("finished", "error", "stopped"):
            self.inbox.close()


def stop_on_signals(inbox: Inbox) -> dict:
    """SIGINT/SIGTERM set the returned flag and wake the main loop (it then exits cleanly,
    closing the Zenoh session)."""
    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True
        inbox.close()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    return stop


def controller_node(session, robot: str, name: str, inbox: Inbox, horizon: int, with_peers: bool) -> Node:
    """A controller's Node: state, reference, events (and its peers' plans) filed in the
    inbox, its plan publisher declared, then its liveliness token: ready."""
    node = Node(session, robot, name)
    io = AgentIO(name, inbox, horizon)
    keys = node.keys
    node.subscribe(keys.state, io.on_state)
    node.subscribe(keys.reference, io.on_reference)
    if with_peers:
        node.subscribe(keys.plan_any, io.on_plan, remote_only=True)
    node.subscribe(keys.event, io.on_event)
    node.publisher(keys.plan(name))
    node.declare_ready()
    return node


def steps(inbox: Inbox, stop: dict, node: Node):
    """Yield (k, state, reference window) for every step to plan, in order; when behind
    (realtime) skip to the newest state. Ends on the final state, a signal or close."""
    k = 0
    while not stop["flag"]:
        newest = max([s for s in inbox.seqs("state") if s >= k], default=k)
        if newest > k:
            node.event("skipped", f"skipped steps {k}..{newest - 1}", "warning", k)
            k = newest
        got = inbox.wait_for(lambda: _step_inputs(inbox, k), 1.0)  # noqa: B023 (called here)
        if got is None:
            if inbox.closed:
                return
            continue
        state, ref = got
        if state["final"]:
            return
        yield k, state, RefWindow(np.asarray(ref["x_ref"]), np.asarray(ref["u_ref"]))
        inbox.discard_before(k - 1)
        k += 1


def plan_message(plan, state: dict, ready_ns: int, final: bool, stale: bool) -> dict:
    """The ``plan`` message (contract) of a core's Plan for the state it answers."""
    return {
        "seq": plan.seq, "t": state["t"], "controller": plan.controller, "round": plan.round, "final": final,
        "u": plan.u.tolist(), "x_pred": plan.x_pred.tolist(), "solve_ms": plan.solve_ms,
        "status": plan.status, "iterations": plan.iterations,
        "peer_seq": {n: int(v) for n, v in plan.peer_seq.items()}, "stale": bool(stale),
        "state_recv_ns": state["_recv_ns"], "ready_ns": ready_ns,
    }


def main(cfg) -> int:
    die_with_parent()
    if cfg.role in ("cmpc", "bsc"):
        return run_centralised(cfg)
    robot = check_robot(cfg.robot)
    settings = settings_from_args(cfg)
    name = cfg.role
    peers = [n for n in SUBSYSTEM_NAMES if n != name]
    t0 = time.perf_counter()
    agent = SubsystemAgent(name, RobotParams(), settings)
    log(name, f"{settings.formulation} NMPC, N={settings.horizon}, solver {settings.solver}, built in {time.perf_counter() - t0:.1f} s")
    inbox = Inbox()
    stop = stop_on_signals(inbox)
    R = settings.rounds
    peer_timeout = cfg.peer_timeout or (0.02 if cfg.clock == "realtime" else 5.0)
    with open_session(config_from_args(cfg)) as session:
        node = controller_node(session, robot, name, inbox, settings.horizon, with_peers=True)
        keys = node.keys
        try:
            was_late = False
            for k, state, window in steps(inbox, stop, node):
                x0 = np.asarray(state["eta"] + state["nu"], dtype=float)
                for r in range(R):
                    if r == 0:
                        want = [(k - 1, R - 1, p) for p in peers] if k > 0 else []
                    else:
                        want = [(k, r - 1, p) for p in peers]
                    have = inbox.wait_for(lambda: all(inbox.get(("plan",) + w) is not None for w in want), peer_timeout)
                    if stop["flag"]:
                        break
                    peer_plans = {}
                    for s, rr, p in want:
                        pp = inbox.get(("plan", s, rr, p)) or inbox.latest(p)
                        if pp is not None:
                            peer_plans[p] = pp
                    if not have and want:  # on stderr once per run of late rounds
                        late = sorted({p for _, _, p in want} - {p for s, rr, p in want if inbox.get(("plan", s, rr, p)) is not None})
                        node.event("stale", f"step {k} round {r}: {', '.join(late)} late, using their newest plans", "warning", k, state["t"], data={"late": late}, log=not was_late)
                    was_late = bool(want and not have)
                    ready_ns = time.time_ns()
                    plan = agent.plan(k, r, x0, window, peer_plans)
                    if cfg.delay_ms and r == R - 1 and k % cfg.delay_every == 0:
                        time.sleep(cfg.delay_ms / 1e3)  # testing aid: a deliberately late plan
                    node.publish(keys.plan(name), PLAN, plan_message(plan, state, ready_ns, r == R - 1, plan.stale or bool(want and not have)))
            return 0
        finally:
            inbox.close()
            node.close()


def run_centralised(cfg) -> int:
    """A baseline deciding all five inputs in one process, no exchange: the centralised
    NMPC (cmpc: same cost, model, limits and messages as the agents) or the backstepping
    controller (bsc)."""
    robot = check_robot(cfg.robot)
    settings = settings_from_args(cfg)
    name = cfg.role
    t0 = time.perf_counter()
    if name == "cmpc":
        ctrl = CentralisedMPC(RobotParams(), settings, compiled=True)
        log(name, f"centralised NMPC, N={settings.horizon}, solver {settings.solver}, built in {time.perf_counter() - t0:.1f} s")
    else:
        ctrl = BacksteppingAgent(RobotParams(), settings.dt)
        log(name, "backstepping controller (LOS-style heading correction, docs/backstepping.md)")
    inbox = Inbox()
    stop = stop_on_signals(inbox)
    with open_session(config_from_args(cfg)) as session:
        node = controller_node(session, robot, name, inbox, settings.horizon, with_peers=False)
        keys = node.keys
        try:
            for k, state, window in steps(inbox, stop, node):
                ready_ns = time.time_ns()
                plan = ctrl.plan(k, state["eta"] + state["nu"], window)
                node.publish(keys.plan(name), PLAN, plan_message(plan, state, ready_ns, True, False))
            return 0
        finally:
            inbox.close()
            node.close()


def _step_inputs(inbox: Inbox, k: int):
    s, r = inbox.get(("state", k)), inbox.get(("ref", k))
    if s is not None and s.get("final"):
        return s, r
    return (s, r) if s is not None and r is not None else None


if __name__ == "__main__":
    run_entry_point("agents", build_parser(), main)
