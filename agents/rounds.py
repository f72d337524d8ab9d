"""The exchange-round schedule of the distributed MPC, shared by the processes and the
in-process loop (``agents.loop``).

In round 0 of step k an agent plans on its peers' final plans of step k - 1 (the paper's
assumed controls, shifted by one sample: the plant's ``reference`` of step k names the
round of each plan it applied, so every agent takes the same ones, also after a
restart); in round r > 0 on their plans of round r - 1 of step k. ``--rounds`` K is the
most rounds a step takes: after each round every agent holds the same plans (its own and
its peers' of that round, and those they were made from), so each applies the same test
(``converged``: no plan changed by ``--round-tol`` or more) and all stop at the same
round, without a message more; the round they stop at is the step's final one, and its
plans are the final plans. Round K - 1 is final in any case.

A peer that was late at a wait is not waited for again until its readmission is
due (``readmission_due``): a slow peer is back a step later, a hung or dead one costs a
timeout every few seconds, not one a step (which, on a busy machine, carried all the
others past the realtime deadline).
"""

from __future__ import annotations

import math

import numpy as np

#: readmission waits of a late peer come at most this many steps apart
READMIT_EVERY = 32


def wanted(k: int, r: int, final_rounds: dict, peers) -> list[tuple[int, int, str]]:
    """The (seq, round, peer) plans round r of step k is built on; ``final_rounds``: the
    round of each controller's final plan of step k - 1, as the plant applied them (its
    ``reference`` of step k says; a peer not in it had no plan applied)."""
    if r == 0:
        return [(k - 1, final_rounds[p], p) for p in peers if p in final_rounds] if k > 0 else []
    return [(k, r - 1, p) for p in peers]


def largest_change(plans: dict, before: dict) -> float:
    """The largest change of any input sample between two sets of plans (name -> inputs,
    the same names and shapes); inf if a plan is missing from either."""
    if not plans or set(plans) != set(before):
        return math.inf
    return max(float(np.max(np.abs(np.asarray(plans[n]) - np.asarray(before[n])))) for n in plans)


def converged(plans: dict, before: dict, tol: float) -> bool:
    """Whether the exchange stops after the round of ``plans``: every plan of the run (the
    agent's own and its peers') changed by less than ``tol`` from what it was made from
    (``before``: the same agents' plans of the round before; in round 0 their final plans
    of the step before, shifted by one sample). Never with ``tol`` 0."""
    return tol > 0 and largest_change(plans, before) < tol


def readmission_due(steps_absent: int) -> bool:
    """Whether a peer late at a wait ``steps_absent`` steps ago, and not heard from since, is
    waited for again this step: 1, 2, 4, ... steps after, then every ``READMIT_EVERY``."""
    d = steps_absent
    return d > 0 and ((d & (d - 1) == 0 and d <= READMIT_EVERY) or d % READMIT_EVERY == 0)


class LatePeers:
    """Which peers were late at a wait and have not delivered since (peer -> that step)."""

    def __init__(self):
        self.absent: dict[str, int] = {}

    def to_wait_for(self, k: int, r: int, want: list) -> list:
        """The wanted plans worth waiting for: not those of an absent peer, except in
        round 0 of a step at which its readmission is due."""
        due = {p for p, since in self.absent.items() if readmission_due(k - since)}
        return [w for w in want if w[2] not in self.absent or (r == 0 and w[2] in due)]

    def update(self, k: int, late, came) -> None:
        for p in late:
            self.absent.setdefault(p, k)
        for p in came:
            self.absent.pop(p, None)
