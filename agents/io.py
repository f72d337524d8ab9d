"""What a controller process takes from the bus: validated messages, filed in its inbox.

Hostile input: a message that does not decode (``common.bus.messages.decode_on_key``), a
reference window of the wrong length, a plan that is not from a peer or whose inputs are
not N finite numbers within the peer's limits, a state, reference or plan older than the
step before the newest state (``stale_seq``), a plan further ahead than two steps past it
(``future_seq``), or a second message for a slot already filled (``duplicate``: the first
one wins; the plant's flagged re-sends are not counted) is counted in the inbox by reason
and key and never filed (``common.bus.intake``). The newest state is what the agent knows
of the plant's step: a restarted agent starts from none and takes any, a realtime agent
that skips steps still sees every state. With a node, the counts are published as
``rejected`` events, the final ones on the final state or the plant's end, before the main
loop can see it and exit.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from common.bus import messages as M
from common.bus.admission import receiver_max_bytes
from common.bus.intake import Intake, check_seq, ends_run, file_step_input, first_copy
from common.bus.keys import parse_key
from common.bus.messages import EVENT, PLAN, REFERENCE, STATE, MessageError, number_array
from common.bus.transport import Inbox
from common.control import registry
from common.model.params import DT

from .core import PeerPlan, RefWindow


class AgentIO:
    """The callbacks of controller ``name``'s subscriptions (Zenoh's threads)."""

    def __init__(self, name: str, inbox: Inbox, horizon: int, node=None):
        self.name = name
        self.inbox = inbox
        self.N = horizon
        self.peers = registry.peers_of(name)
        self.newest = -1  #: the newest state seq filed (-1: none yet)
        self._lock = threading.Lock()  # check-then-file of one message at a time
        self.intake = Intake(inbox, receiver_max_bytes(horizon), node, self._step)

    def _step(self) -> tuple[int, float]:
        step = max(self.newest, 0)
        return step, step * DT

    def subscribe(self, node) -> None:
        """Subscribe the node to what this controller needs (its peers' plans if any)."""
        keys = node.keys
        node.subscribe(keys.state, self.on_state)
        node.subscribe(keys.reference, self.on_reference)
        if self.peers:  # every round's plans (the final ones are the last round's)
            node.subscribe(keys.round_any, self.on_plan, remote_only=True)
        node.subscribe(keys.event_any, self.on_event)

    def final_report(self) -> None:
        """Publish the final rejection counts now (in the callback: the main loop may exit
        as soon as it sees the end)."""
        self.intake.close()

    def on_state(self, sample) -> None:
        recv = time.time_ns()
        self.intake.receive(sample, STATE, lambda msg: self._file_state(msg, recv))

    def _file_state(self, msg: dict, recv: int) -> None:
        seq = msg["seq"]
        msg["_recv_ns"] = recv
        with self._lock:
            # a re-sent state: the plant still waits for step seq, our plan may be lost
            if not file_step_input(self.inbox, "state", msg, self.newest):
                return
            self.newest = max(self.newest, seq)
            if msg["final"]:
                self.final_report()  # before the main loop can see it and exit
            self.inbox.put(("state", seq), msg)

    def on_reference(self, sample) -> None:
        self.intake.receive(sample, REFERENCE, self._file_reference)

    def _file_reference(self, msg: dict) -> None:
        if len(msg["x_ref"]) != self.N + 1 or len(msg["u_ref"]) != self.N:
            raise MessageError("reference: window length does not match the horizon", M.SHAPE)
        seq = msg["seq"]
        with self._lock:
            check_seq("reference", seq, self.newest)
            if first_copy(self.inbox.get(("ref", seq)) is not None, msg, "reference"):
                self.inbox.put(("ref", seq), msg)

    def on_plan(self, sample) -> None:
        self.intake.receive(sample, PLAN, self._file_plan, key_check=self._peer_key)

    def _peer_key(self, key: str) -> None:
        """The key alone rules out a plan that is not a peer's, before it is decoded."""
        on_key = parse_key(key)[1] or ""
        if on_key not in self.peers:
            raise MessageError(
                f"plan: on the key of {on_key[:64]!r}, not a peer of {self.name}",
                M.UNKNOWN_CONTROLLER,
            )

    def _file_plan(self, msg: dict) -> None:
        peer = registry.controller(msg["controller"])  # the key's (decode_on_key)
        bound = tuple(M.TAU_MAX[i] for i in peer.inputs)
        u = number_array("plan.u", msg["u"], peer.plan_shape(self.N), bound)
        seq, rnd = msg["seq"], msg["round"]
        slot = ("plan", seq, rnd, peer.name)
        with self._lock:
            check_seq("plan", seq, self.newest, ahead=2)
            what = f"plan of {peer.name} round {rnd}"
            if first_copy(self.inbox.get(slot) is not None, msg, what):
                response = msg.get("response")
                if response is not None:  # (decode checked its names, lengths and limits)
                    response = {n: np.asarray(v, dtype=float) for n, v in response.items()}
                self.inbox.put(slot, PeerPlan(seq, rnd, u, response), latest_key=peer.name)

    def on_event(self, sample) -> None:
        self.intake.receive(sample, EVENT, self._on_event)

    def _on_event(self, msg: dict) -> None:
        if ends_run(msg):
            self.final_report()
            self.inbox.close()


def step_inputs(inbox: Inbox, k: int):
    """(state, reference) of step k once both are in (the final state alone), else None."""
    s, r = inbox.get(("state", k)), inbox.get(("ref", k))
    if s is not None and s.get("final"):
        return s, r
    return (s, r) if s is not None and r is not None else None


def window_of(ref: dict) -> RefWindow:
    return RefWindow(np.asarray(ref["x_ref"]), np.asarray(ref["u_ref"]))
