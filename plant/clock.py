"""The plant's two clocks: when it publishes step k, and how long it waits for the plans.

- ``LockstepClock``: no ticking; the plant waits for every controller's final plan of
  step k, re-sending the step's inputs every ``RESEND_S`` (for a controller that (re)joins
  late), and gives up after ``--plan-timeout`` (longer while a supervisor restarts a
  controller: ``extend``).
- ``RealtimeClock``: step k is published at ``t_start + k dt`` of wall time and its plans
  are awaited until ``--deadline`` dt after it. Step 0 is Algorithm 1's initialisation
  (every agent solves the centralised problem): it is waited for as in lockstep, and the
  wall clock starts once it is applied. A plant more than a period behind its clock
  (starved) lets the clock slip by that much, so that the step still gets its deadline.
"""

from __future__ import annotations

import time

from common.model.params import DT

#: lockstep: while waiting for plans the plant re-sends the step's state this often, s
RESEND_S = 1.0


class LockstepClock:
    """Wait for every plan (deterministic, as fast as the solvers allow)."""

    def __init__(self, inbox, stop, plan_timeout: float):
        self.inbox, self.stop, self.plan_timeout = inbox, stop, plan_timeout
        self.extended_until = 0.0  #: monotonic time before which the wait does not give up

    def extend(self, seconds: float) -> None:
        """A controller is being restarted: wait for plans at least ``seconds`` from now
        (its start, then the plan timeout), whichever step the plant is at."""
        self.extended_until = max(self.extended_until, time.monotonic() + seconds)

    def timed(self, k: int) -> bool:
        """Whether a plan missing after ``wait_plans`` is covered (True) or fails the run."""
        return False

    def tick(self, k: int, node) -> None:
        """Wait until step k is due (at once in lockstep)."""

    def wait_plans(self, k: int, complete, resend) -> None:
        """Until ``complete(k)``, a stop, or the plan timeout; ``resend()`` every RESEND_S."""
        give_up = time.monotonic() + self.plan_timeout
        while not self.stop:
            give_up = max(give_up, self.extended_until)
            wait = min(RESEND_S, max(0.0, give_up - time.monotonic()))
            if self.inbox.wait_for(lambda: complete(k) or self.stop, wait):
                return
            if time.monotonic() >= max(give_up, self.extended_until):
                return
            resend()

    def applied(self, k: int) -> None:
        """Step k is applied."""


class RealtimeClock(LockstepClock):
    """Tick every dt of wall time; plans are awaited until ``deadline`` dt after it."""

    def __init__(self, inbox, stop, plan_timeout: float, deadline: float):
        super().__init__(inbox, stop, plan_timeout)
        self.deadline = deadline
        self.t_start = time.monotonic() + 0.05
        self.due = self.t_start

    def timed(self, k: int) -> bool:
        return k > 0

    def tick(self, k: int, node) -> None:
        t = k * DT
        self.due = self.t_start + t
        behind = time.monotonic() - self.due
        if behind > DT and k > 1:  # starved: the clock slips, so that this step still
            self.t_start += behind  # gets its deadline (not zero)
            self.due += behind
            text = (
                f"the plant was {behind * 1e3:.0f} ms behind its clock at step {k}; "
                "the clock slips by that much"
            )
            node.event("clock_slip", text, "warning", k, t, data={"behind_s": behind})
        self.inbox.wait_for(lambda: self.stop, max(0.0, self.due - time.monotonic()))

    def wait_plans(self, k: int, complete, resend) -> None:
        if not self.timed(k):
            return super().wait_plans(k, complete, resend)
        until = self.due + self.deadline * DT
        self.inbox.wait_for(lambda: complete(k) or self.stop, max(0.0, until - time.monotonic()))

    def applied(self, k: int) -> None:
        if k == 0:
            self.t_start = time.monotonic() - DT  # tick 1 is now
