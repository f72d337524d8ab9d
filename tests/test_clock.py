"""The plant's clocks alone: when a step is due and how long its plans are awaited."""

from __future__ import annotations

import threading
import time

from common.bus.transport import Inbox
from common.model.params import DT
from common.process.lifecycle import Stop
from plant.clock import RESEND_S, LockstepClock, RealtimeClock


class Node:
    def __init__(self):
        self.events = []

    def event(self, kind, text, *args, **kw):
        self.events.append(kind)


def test_lockstep_waits_for_the_plans_resending_and_gives_up_after_the_timeout():
    inbox, stop = Inbox(), Stop()
    clock = LockstepClock(inbox, stop, plan_timeout=2.5 * RESEND_S)
    sent = []
    t0 = time.monotonic()
    clock.wait_plans(0, lambda k: False, lambda: sent.append(time.monotonic() - t0))
    took = time.monotonic() - t0
    assert 2.5 * RESEND_S <= took < 2.5 * RESEND_S + 0.5
    assert len(sent) == 2 and abs(sent[0] - RESEND_S) < 0.3  # every RESEND_S, not after the end
    assert not clock.timed(5)  # a missing plan fails a lockstep run


def test_lockstep_returns_as_soon_as_the_plans_are_in_or_on_a_stop():
    inbox, stop = Inbox(), Stop()
    clock = LockstepClock(inbox, stop, plan_timeout=30.0)
    threading.Timer(0.2, lambda: inbox.put(("plan", 0, "x"), {})).start()
    t0 = time.monotonic()
    clock.wait_plans(0, lambda k: inbox.get(("plan", k, "x")) is not None, lambda: None)
    assert time.monotonic() - t0 < 1.0
    threading.Timer(0.2, stop.set).start()
    t0 = time.monotonic()
    clock.wait_plans(1, lambda k: False, lambda: None)
    assert time.monotonic() - t0 < 1.5  # the wait sees the stop within its poll


def test_a_supervisors_restarting_event_extends_the_lockstep_wait_and_nobody_elses_does():
    """A controller being restarted gets its start (ready_timeout) on top of the plan
    timeout, even when the event comes in while the plant already waits."""
    from plant.process import Restarting

    inbox, stop = Inbox(), Stop()
    clock = LockstepClock(inbox, stop, plan_timeout=1.0)
    restarting = Restarting()
    restarting.clock = clock
    event = {"source": "surge", "kind": "restarting", "data": {"role": "yaw", "ready_timeout": 5}}
    restarting.on_event(["yaw"], event)  # not a supervisor's
    restarting.on_event(["yaw"], {**event, "source": "launch", "data": {"role": "plant"}})
    assert clock.extended_until == 0.0
    threading.Timer(
        0.5, lambda: restarting.on_event(["yaw"], {**event, "source": "supervisor"})
    ).start()
    t0 = time.monotonic()
    clock.wait_plans(0, lambda k: False, lambda: None)
    took = time.monotonic() - t0
    assert 0.5 + 5 + 1.0 - 0.1 <= took < 0.5 + 5 + 1.0 + 1.0


def test_realtime_ticks_every_period_and_awaits_plans_until_the_deadline():
    inbox, stop, node = Inbox(), Stop(), Node()
    clock = RealtimeClock(inbox, stop, plan_timeout=5.0, deadline=0.5)
    clock.tick(0, node)
    clock.wait_plans(0, lambda k: True, lambda: None)  # step 0: as in lockstep
    clock.applied(0)
    assert clock.timed(1) and not clock.timed(0)
    ticks = []
    for k in range(1, 6):
        clock.tick(k, node)
        ticks.append(time.monotonic())
        clock.wait_plans(k, lambda k: False, lambda: None)  # no plan: until the deadline
        # (from the tick's due time: this thread may run late after the tick on a busy machine)
        assert time.monotonic() >= clock.due + 0.5 * DT - 0.001
    periods = [b - a for a, b in zip(ticks, ticks[1:], strict=False)]
    assert all(abs(p - DT) < 0.03 for p in periods), periods
    assert node.events == []


def test_a_starved_realtime_plant_lets_its_clock_slip():
    inbox, stop, node = Inbox(), Stop(), Node()
    clock = RealtimeClock(inbox, stop, plan_timeout=5.0, deadline=0.8)
    clock.applied(0)
    clock.tick(1, node)
    time.sleep(3 * DT)  # starved: step 2 is two periods late
    t0 = time.monotonic()
    clock.tick(2, node)
    assert node.events == ["clock_slip"]
    # the step still gets its deadline after the slip, not zero
    assert clock.due >= t0 - 0.01
    clock.tick(3, node)  # back on the (slipped) clock: on time
    assert node.events == ["clock_slip"]
