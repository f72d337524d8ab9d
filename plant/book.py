"""The plant's plan book: the controllers' final plans by step, validated before use.

Hostile input (``on_plan``): a plan that does not decode, comes from a controller not in
the run or on another controller's key, has inputs of the wrong shape, non-finite or
beyond the limits, is older than the step before the plant's (``stale_seq``), further
ahead than the next step (``future_seq``: no agent can be, it plans for a state the plant
has published), or fills a (seq, round, controller) slot, or the final plan of (seq,
controller), that is filled already (``duplicate``: the first one wins) is counted in the
inbox by reason and key, and never filed (``common.bus.intake``). With a node, the counts
are published as ``rejected`` events.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from common.bus import messages as M
from common.bus.admission import receiver_max_bytes
from common.bus.intake import Intake, check_seq, first_copy
from common.bus.keys import parse_key
from common.bus.messages import PLAN, MessageError, number_array
from common.bus.transport import Inbox
from common.control import registry
from common.model.params import DT


class PlanBook:
    """Final plans by (seq, controller) of the run's ``controllers``."""

    def __init__(self, inbox: Inbox, controllers, horizon: int, tau_max, node=None):
        self.controllers = list(controllers)
        self.N = horizon
        self.inbox = inbox
        self.tau_max = np.asarray(tau_max)
        self.step = 0  #: the step the plant waits for (the newest asked of ``complete``)
        self._lock = threading.Lock()  # check-then-file of one plan at a time
        self.intake = Intake(
            inbox, receiver_max_bytes(horizon), node, lambda: (self.step, self.step * DT)
        )

    def on_plan(self, sample) -> None:
        recv = time.time_ns()
        self.intake.receive(
            sample, PLAN, lambda msg: self._file(msg, recv), key_check=self._run_key
        )

    def _run_key(self, key: str) -> None:
        """The key alone rules out a controller not in the run, before decoding."""
        on_key = parse_key(key)[1] or ""
        if on_key not in self.controllers:
            raise MessageError(
                f"plan: on the key of {on_key[:64]!r}, not a controller of this run",
                M.UNKNOWN_CONTROLLER,
            )

    def _file(self, msg: dict, recv: int) -> None:
        name = msg["controller"]  # the key's (decode_on_key)
        self.check_inputs(name, msg["u"])
        seq, rnd = msg["seq"], msg["round"]
        with self._lock:
            check_seq(f"plan of {name}", seq, self.step, ahead=1)
            seen = self.inbox.get(("seen", seq, rnd, name)) is not None
            filled = seen or (msg["final"] and self.inbox.get(("plan", seq, name)) is not None)
            if not first_copy(filled, msg, f"plan of {name} round {rnd}"):
                return
            self.inbox.put(("seen", seq, rnd, name), True)
            self.inbox.put(
                ("round", seq, name), max(rnd, self.inbox.get(("round", seq, name)) or 0)
            )
            if msg["final"]:
                msg["_recv_ns"] = recv
                self.inbox.put(("plan", seq, name), msg)

    def check_inputs(self, name: str, u) -> None:
        """u in the shape of the controller's plans in this run (``common.control.
        registry``): JSON numbers (no bools), finite, within the limits of its inputs."""
        if name not in registry.BY_NAME:
            raise MessageError(f"plan: controller {name!r} not known", M.UNKNOWN_CONTROLLER)
        c = registry.controller(name)
        number_array("plan.u", u, c.plan_shape(self.N), self.tau_max[list(c.inputs)])

    def close(self) -> None:
        """Publish the final rejection counts (if any; before the node closes)."""
        self.intake.close()

    def complete(self, seq: int):
        self.step = max(self.step, seq)  # the plant asks for step seq: it has published it
        plans = [self.inbox.get(("plan", seq, c)) for c in self.controllers]
        return plans if all(p is not None for p in plans) else None

    def step_done(self, seq: int) -> None:
        """Step ``seq`` is applied: forget the plans of steps before ``seq - 1``. Not of
        ``seq - 1``: until the plant asks for step ``seq + 1`` its stale rule still takes
        them, so their slots must still be there for a copy to be a duplicate (forgotten
        a step early, a copy that came while the plant waited for the next tick was filed
        as new, uncounted: more of them the slower the machine)."""
        self.inbox.discard_before(seq - 1)

    def laggards(self, seq: int) -> tuple[list, dict]:
        """The controllers furthest behind in step seq, and every controller's last round
        received for it (-1: nothing)."""
        rounds = {c: self.inbox.get(("round", seq, c)) for c in self.controllers}
        rounds = {c: (-1 if r is None else r) for c, r in rounds.items()}
        low = min(rounds.values())
        return [c for c, r in rounds.items() if r == low], rounds
