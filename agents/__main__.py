"""A subsystem agent process: ``python -m agents surge --robot rov0 ...`` (one per input).

The wrapper only moves messages around the controller core (``agents.core``): it waits for
``state`` and ``reference`` of step k, for the peers' plans it needs (bounded waits), calls
``SubsystemAgent.plan`` once per exchange round and publishes each plan.
"""

from __future__ import annotations

import signal
import threading
import time

import numpy as np

from common.bus import messages as M
from common.bus.admission import Gate, receiver_max_bytes
from common.bus.keys import check_robot
from common.bus.messages import (
    EVENT,
    PLAN,
    REFERENCE,
    STATE,
    MessageError,
    decode_on_key,
    number_array,
)
from common.bus.node import Node, die_with_parent, log
from common.bus.rejections import RejectionReporter
from common.bus.transport import (
    Inbox,
    add_zenoh_args,
    config_from_args,
    faults_from_args,
    open_session,
)
from common.control.settings import WEIGHT_SETS, MPCSettings, default_mixing
from common.model.params import DT, RobotParams
from common.process.cli import Parser, fraction, int_in, positive_float, run_entry_point

from .backstepping import BacksteppingAgent
from .core import SUBSYSTEM_NAMES, CentralisedMPC, PeerPlan, RefWindow, SubsystemAgent


def build_parser() -> Parser:
    ap = Parser(
        prog="agents", description="One single-input subsystem NMPC of the distributed MPC."
    )
    ap.add_argument(
        "role",
        choices=SUBSYSTEM_NAMES + ("cmpc", "bsc"),
        help="which subsystem (its input and velocity); cmpc: the centralised MPC of all five inputs; bsc: the backstepping baseline",
    )
    ap.add_argument("--robot", default="rov0", help="robot name, key prefix dmpc/<robot>/")
    ap.add_argument("--dmpc", choices=["paper", "coop"], default="coop", help="formulation")
    ap.add_argument("--rounds", type=int_in(1, 50), default=3, help="exchange rounds per step")
    ap.add_argument(
        "--mixing",
        type=fraction,
        default=None,
        help="alpha in (0, 1] (default: min(0.5, 3/N) coop, 1 paper)",
    )
    ap.add_argument("--horizon", type=int_in(1, 100), default=6)
    ap.add_argument("--weights", choices=sorted(WEIGHT_SETS), default="tuned")
    ap.add_argument("--solver", choices=["sqp", "ipopt"], default="sqp")
    ap.add_argument(
        "--clock",
        choices=["lockstep", "realtime"],
        default="lockstep",
        help="the plant's clock (sets the default peer timeout)",
    )
    ap.add_argument(
        "--peer-timeout",
        type=positive_float,
        default=None,
        help="seconds to wait for a peer's plan before using its newest, marked stale (default 5 lockstep, 0.02 realtime)",
    )
    ap.add_argument(
        "--delay-ms",
        type=positive_float,
        default=None,
        help="testing aid: hold back the final plan of every --delay-every-th step by this long",
    )
    ap.add_argument(
        "--delay-every", type=int_in(1, 10**9), default=10, help="testing aid: see --delay-ms"
    )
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
    """Callbacks that validate incoming messages and file them in the inbox.

    Hostile input: a message that does not decode (``common.bus.messages.decode_on_key``), a
    reference window of the wrong length, a plan that is not from a peer or whose inputs
    are not N finite numbers within the peer's limit, a state, reference or plan older
    than the step before the newest state (``stale_seq``), a plan further ahead than two
    steps past it (``future_seq``), or a second message for a slot already filled
    (``duplicate``: the first one wins; the plant's flagged re-sends are not counted) is
    counted in the inbox by reason and key and never filed. The newest state is what the
    agent knows of the plant's step: a restarted agent starts from none and takes any, a
    realtime agent that skips steps still sees every state. With a ``node``, the counts
    are published as ``rejected`` events (``common.bus.rejections``), the final ones on the
    final state or the plant's end, before the main loop can see it and exit."""

    def __init__(self, name: str, inbox: Inbox, horizon: int, node: Node | None = None):
        self.name = name
        self.inbox = inbox
        self.N = horizon
        self.newest = -1  #: the newest state seq filed (-1: none yet)
        self._lock = threading.Lock()  # check-then-file of one message at a time
        self.gate = Gate(
            inbox.reject, max_bytes=receiver_max_bytes(horizon)
        )  # size, then each publisher's budget
        self.reporter = (
            RejectionReporter(
                node, inbox.rejections, lambda: (max(self.newest, 0), max(self.newest, 0) * DT)
            )
            if node is not None
            else None
        )

    def _check_seq(self, what: str, seq: int, ahead: int | None = None) -> None:
        """Stale (older than the step before the newest state) or too far ahead."""
        if self.newest >= 0 and seq < self.newest - 1:
            raise MessageError(
                f"{what}: seq {seq} is older than step {self.newest - 1}", M.STALE_SEQ
            )
        if ahead is not None and self.newest >= 0 and seq > self.newest + ahead:
            raise MessageError(
                f"{what}: seq {seq} is ahead of step {self.newest + ahead}", M.FUTURE_SEQ
            )

    def _first_copy(self, slot: tuple, msg: dict, what: str) -> bool:
        """Whether msg is the first for its inbox slot (the caller files it); False for the
        sender's own flagged re-send of a filled slot (ignored); a MessageError (duplicate)
        for any other second copy: the first one wins."""
        if self.inbox.get(slot) is None:
            return True
        if msg.get("resent"):
            return False
        raise MessageError(f"{what}: a second copy for step {slot[1]}", M.DUPLICATE)

    def final_report(self) -> None:
        """Publish the final rejection counts now (in the callback: the main loop may exit
        as soon as it sees the end)."""
        if self.reporter is not None:
            self.reporter.close()

    def on_state(self, sample):
        recv = time.time_ns()
        key = str(sample.key_expr)
        if not self.gate.admit(sample, key):
            return
        try:
            msg = decode_on_key(key, sample.payload, STATE)
            seq = msg["seq"]
            with self._lock:
                self._check_seq("state", seq)
                msg["_recv_ns"] = recv
                if msg.get("resent"):  # the plant still waits for step seq: our plan may be lost
                    self.inbox.put(("resent", seq), msg)
                if not self._first_copy(("state", seq), msg, "state"):
                    return
                self.newest = max(self.newest, seq)
                if msg["final"]:
                    self.final_report()  # before the main loop can see it and exit
                self.inbox.put(("state", seq), msg)
        except MessageError as exc:
            self.inbox.reject(exc.reason, key)

    def on_reference(self, sample):
        key = str(sample.key_expr)
        if not self.gate.admit(sample, key):
            return
        try:
            msg = decode_on_key(key, sample.payload, REFERENCE)
            if len(msg["x_ref"]) != self.N + 1 or len(msg["u_ref"]) != self.N:
                raise MessageError("reference: window length does not match the horizon", M.SHAPE)
            seq = msg["seq"]
            with self._lock:
                self._check_seq("reference", seq)
                if not self._first_copy(("ref", seq), msg, "reference"):
                    return
                self.inbox.put(("ref", seq), msg)
        except MessageError as exc:
            self.inbox.reject(exc.reason, key)

    def on_plan(self, sample):
        key = str(sample.key_expr)
        if not self.gate.admit(sample, key):
            return
        try:
            on_key = key.rsplit("/", 1)[-1]  # the key alone rules out a non-peer, undecoded
            if on_key not in SUBSYSTEM_NAMES or on_key == self.name:
                raise MessageError(
                    f"plan: on the key of {on_key[:64]!r}, not a peer of {self.name}",
                    M.UNKNOWN_CONTROLLER,
                )
            msg = decode_on_key(key, sample.payload, PLAN)  # its controller is the key's
            peer = msg["controller"]
            u = number_array("plan.u", msg["u"], (self.N,), M.TAU_MAX[SUBSYSTEM_NAMES.index(peer)])
            seq, rnd = msg["seq"], msg["round"]
            with self._lock:
                self._check_seq("plan", seq, ahead=2)
                if not self._first_copy(
                    ("plan", seq, rnd, peer), msg, f"plan of {peer} round {rnd}"
                ):
                    return
                self.inbox.put(("plan", seq, rnd, peer), PeerPlan(seq, rnd, u), latest_key=peer)
        except MessageError as exc:
            self.inbox.reject(exc.reason, key)

    def on_event(self, sample):
        key = str(sample.key_expr)
        if not self.gate.admit(sample, key):
            return
        try:
            msg = decode_on_key(key, sample.payload, EVENT)
        except MessageError as exc:
            return self.inbox.reject(exc.reason, key)
        if msg["source"] == "plant" and msg["kind"] in ("finished", "error", "stopped"):
            self.final_report()
            self.inbox.close()


#: readmission waits of a late peer come at most this many steps apart
READMIT_EVERY = 32


def readmission_due(steps_absent: int) -> bool:
    """Whether a peer late at a wait ``steps_absent`` steps ago, and not heard from since, is
    waited for again this step: 1, 2, 4, ... steps after, then every ``READMIT_EVERY``."""
    d = steps_absent
    return d > 0 and ((d & (d - 1) == 0 and d <= READMIT_EVERY) or d % READMIT_EVERY == 0)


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


def controller_node(
    session, robot: str, name: str, inbox: Inbox, horizon: int, with_peers: bool, faults=None
) -> Node:
    """A controller's Node: state, reference, events (and its peers' plans) filed in the
    inbox, its plan publisher declared, then its liveliness token: ready."""
    node = Node(session, robot, name, faults)
    io = AgentIO(name, inbox, horizon, node)
    keys = node.keys
    node.subscribe(keys.state, io.on_state)
    node.subscribe(keys.reference, io.on_reference)
    if with_peers:
        node.subscribe(keys.plan_any, io.on_plan, remote_only=True)
    node.subscribe(keys.event, io.on_event)
    node.publisher(keys.plan(name))
    node.declare_ready()
    return node


def steps(inbox: Inbox, stop: dict, node: Node, on_resend=None):
    """Yield (k, state, reference window) for every step to plan, in order; when behind
    (realtime) skip to the newest state. Ends on the final state, a signal or close. While
    waiting, a re-sent state of the step just answered (the plant has not got every plan
    for it) calls ``on_resend(k - 1)``, which publishes that plan again."""
    k = 0
    while not stop["flag"]:
        newest = max([s for s in inbox.seqs("state") if s >= k], default=k)
        if newest > k:
            node.event("skipped", f"skipped steps {k}..{newest - 1}", "warning", k)
            k = newest
        got = inbox.wait_for(
            lambda: (
                _step_inputs(inbox, k)
                or (on_resend is not None and inbox.get(("resent", k - 1)) is not None)
            ),
            1.0,
        )  # noqa: B023 (called here)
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
        yield k, state, RefWindow(np.asarray(ref["x_ref"]), np.asarray(ref["u_ref"]))
        inbox.discard_before(k - 1)
        k += 1


def plan_message(plan, state: dict, ready_ns: int, final: bool, stale: bool) -> dict:
    """The ``plan`` message (contract) of a core's Plan for the state it answers."""
    return {
        "seq": plan.seq,
        "t": state["t"],
        "controller": plan.controller,
        "round": plan.round,
        "final": final,
        "u": plan.u.tolist(),
        "x_pred": plan.x_pred.tolist(),
        "solve_ms": plan.solve_ms,
        "status": plan.status,
        "iterations": plan.iterations,
        "peer_seq": {n: int(v) for n, v in plan.peer_seq.items()},
        "stale": bool(stale),
        "state_recv_ns": state["_recv_ns"],
        "ready_ns": ready_ns,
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
    log(
        name,
        f"{settings.formulation} NMPC, N={settings.horizon}, solver {settings.solver}, built in {time.perf_counter() - t0:.1f} s",
    )
    faults = faults_from_args(cfg, name)
    inbox = Inbox(latest_order=lambda p: (p.seq, p.round))
    stop = stop_on_signals(inbox)
    R = settings.rounds
    peer_timeout = cfg.peer_timeout or (0.02 if cfg.clock == "realtime" else 5.0)
    with open_session(config_from_args(cfg)) as session:
        node = controller_node(
            session, robot, name, inbox, settings.horizon, with_peers=True, faults=faults
        )
        keys = node.keys
        try:
            was_late = False
            absent: dict[
                str, int
            ] = {}  # peer -> the step it was late at a wait, not delivered since
            answered: dict = {}  # the final plan message of the last step answered

            def resend(seq: int) -> None:
                if answered.get("seq") == seq:
                    node.publish(keys.plan(name), PLAN, {**answered, "resent": True})

            for k, state, window in steps(inbox, stop, node, resend):
                x0 = np.asarray(state["eta"] + state["nu"], dtype=float)
                readmit = {p for p, since in absent.items() if readmission_due(k - since)}
                for r in range(R):
                    if r == 0:
                        want = [(k - 1, R - 1, p) for p in peers] if k > 0 else []
                    else:
                        want = [(k, r - 1, p) for p in peers]
                    # wait (bounded) for the peers' plans, but not for a peer that was late
                    # and has not delivered since, but in round 0 of the steps its readmission
                    # is due (readmission_due): a slow peer is back a step later, a hung or
                    # dead one costs a timeout every few seconds, not one a step (which, on a
                    # busy machine, carried all the others past the realtime deadline)
                    wait_on = [
                        w for w in want if w[2] not in absent or (r == 0 and w[2] in readmit)
                    ]
                    if wait_on:
                        inbox.wait_for(
                            lambda: all(inbox.get(("plan",) + w) is not None for w in wait_on),
                            peer_timeout,
                        )  # noqa: B023 (called here)
                    if stop["flag"]:
                        break
                    peer_plans, came = {}, set()
                    for s, rr, p in want:
                        pp = inbox.get(("plan", s, rr, p))
                        if pp is not None:
                            came.add(p)
                        pp = pp or inbox.latest(p)
                        if pp is not None:
                            peer_plans[p] = pp
                    late = sorted({p for _, _, p in want} - came)
                    for p in late:
                        absent.setdefault(p, k)
                    for p in came:
                        absent.pop(p, None)
                    if late:  # on stderr once per run of late rounds
                        node.event(
                            "stale",
                            f"step {k} round {r}: {', '.join(late)} late, using their newest plans",
                            "warning",
                            k,
                            state["t"],
                            data={"late": late},
                            stderr=not was_late,
                        )
                    was_late = bool(late)
                    ready_ns = time.time_ns()
                    plan = agent.plan(k, r, x0, window, peer_plans)
                    if cfg.delay_ms and r == R - 1 and k % cfg.delay_every == 0:
                        time.sleep(cfg.delay_ms / 1e3)  # testing aid: a deliberately late plan
                    sent = node.publish(
                        keys.plan(name),
                        PLAN,
                        plan_message(plan, state, ready_ns, r == R - 1, plan.stale or bool(late)),
                    )
                    if r == R - 1:
                        answered = sent
            return 130 if stop["flag"] else 0  # stopped by a signal, not by the run's end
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
        log(
            name,
            f"centralised NMPC, N={settings.horizon}, solver {settings.solver}, built in {time.perf_counter() - t0:.1f} s",
        )
    else:
        ctrl = BacksteppingAgent(RobotParams(), settings.dt)
        log(name, "backstepping controller (LOS-style heading correction, docs/backstepping.md)")
    faults = faults_from_args(cfg, name)
    inbox = Inbox()
    stop = stop_on_signals(inbox)
    with open_session(config_from_args(cfg)) as session:
        node = controller_node(
            session, robot, name, inbox, settings.horizon, with_peers=False, faults=faults
        )
        keys = node.keys
        try:
            for k, state, window in steps(inbox, stop, node):
                ready_ns = time.time_ns()
                plan = ctrl.plan(k, state["eta"] + state["nu"], window)
                node.publish(
                    keys.plan(name), PLAN, plan_message(plan, state, ready_ns, True, False)
                )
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
