"""What every process of a run shares: its session, its keys, its events, who is alive.

``Node`` is used inside ``with open_session(...) as session`` by each process entry point
(plant, agents, recorder, launch), so the Zenoh session is always closed on the way out.
"""

from __future__ import annotations

import threading
import time

import zenoh

from common.bus.faults import FaultInjector
from common.bus.keys import Keys
from common.bus.messages import (
    EventMessage,
    HeartbeatMessage,
    Message,
    MessageError,
    MessageType,
)
from common.process import heartbeat
from common.process.lifecycle import log
from common.process.priority import become_ready

#: the keys whose messages a step waits for (their first level): sent express, each at once
EXPRESS = frozenset(
    ("state", "measurement", "reference", "plan", "round", "target", "target_check")
)


def congestion_for(clock: str) -> zenoh.CongestionControl:
    """How a process's publications meet a full queue on some link (a slow subscriber, a
    cable pulled): in a lockstep run BLOCK, since the plant waits for every plan and a
    dropped one would stop the run; in a wall-clock run DROP, since a message later than
    its step is worth nothing, and a blocked message would stall its publisher and, at
    the router, the messages to every other link behind it."""
    return zenoh.CongestionControl.DROP if clock == "realtime" else zenoh.CongestionControl.BLOCK


class Node:
    def __init__(
        self,
        session: zenoh.Session,
        robot: str,
        role: str,
        faults: FaultInjector | None = None,
        congestion: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK,
    ):
        self.session = session
        #: the congestion control of publishers declared from now on (``congestion_for``)
        self.congestion = congestion
        self.keys = Keys(robot)
        self.role = role
        self.faults = faults  #: the --faults injector on this process's outgoing messages
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._alive: set[str] = set()
        self._alive_cv = threading.Condition()
        self._token = None
        self._pulse: heartbeat.Pulse | None = None
        self._subs = []
        self._keys: set[str] = set()  #: the key expressions it subscribed to
        self._subs.append(
            session.liveliness().declare_subscriber(
                self.keys.alive_any, self._on_alive, history=True
            )
        )

    # -- liveliness -----------------------------------------------------------------------
    def _on_alive(self, sample: zenoh.Sample) -> None:
        role = self.keys.role_of_alive(sample.key_expr)
        with self._alive_cv:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(role)
            else:
                self._alive.discard(role)
            self._alive_cv.notify_all()

    def alive(self) -> set[str]:
        with self._alive_cv:
            return set(self._alive)

    def wait_alive(self, roles, timeout: float, abort=lambda: False) -> set[str]:
        """Wait until every role in ``roles`` has declared its token; return the missing."""
        roles = set(roles)
        self._wait_alive_set(lambda alive: roles <= alive, timeout, abort)
        return roles - self.alive()

    def wait_left(self, staying, timeout: float, abort=lambda: False) -> set[str]:
        """Wait until no role but those in ``staying`` holds a token; return the rest."""
        staying = set(staying)
        self._wait_alive_set(lambda alive: alive <= staying, timeout, abort)
        return self.alive() - staying

    def _wait_alive_set(self, done, timeout: float, abort) -> None:
        deadline = time.monotonic() + timeout
        with self._alive_cv:
            while not done(self._alive) and time.monotonic() < deadline and not abort():
                self._alive_cv.wait(0.1)

    def declare_ready(self) -> None:
        """Declare this process's liveliness token: it is ready to take part in the run.
        First it takes the control tier that launch.py gave it for then (it warmed up at a
        lower priority: ``common.process.priority``)."""
        said = become_ready()
        if said:
            log(self.role, said)
        # what it listens to, for the record (a test checks that no controller reads truth);
        # before its token, so that whoever sees it ready has this event ahead of its own
        self.event("ready", f"{self.role} ready", data={"subscriptions": sorted(self._keys)})
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.role))
        if self._pulse is None:
            self._pulse = heartbeat.Pulse(self._beat).start()

    def _beat(self, n: int) -> None:
        """Publish heartbeat number ``n`` (from the heartbeat thread)."""
        msg = HeartbeatMessage(
            seq=n, t=0.0, role=self.role, loop_age_s=min(heartbeat.loop_age_s(), 3600.0)
        )
        self.send(self.keys.heartbeat(self.role), msg)

    # -- publishing -----------------------------------------------------------------------
    def publisher(self, key: str) -> zenoh.Publisher:
        pub = self._pubs.get(key)
        if pub is None:
            # congestion: see congestion_for; express (``express_key``): send at once
            # instead of waiting to batch with the next message
            pub = self.session.declare_publisher(
                key, congestion_control=self.congestion, express=self.express_key(key)
            )
            self._pubs[key] = pub
        return pub

    def express_key(self, key: str) -> bool:
        """Whether ``key``'s messages go express: those a step waits for (``EXPRESS``).
        The others (the records: thrust, truth, events, heartbeats) are batched with
        whatever goes next, so that a step's burst of them takes one of a link's
        ``TX_QUEUE_BATCHES`` batches instead of one each: found, a realtime plant late by
        a step sent its state, 5 deadline-miss events and its thrust express, and under
        DROP three of them never reached the recorder."""
        rel = key[len(self.keys.root) + 1 :] if key.startswith(self.keys.root + "/") else key
        return rel.split("/")[0] in EXPRESS

    def publish(self, key: str, mtype: MessageType, msg: dict) -> dict:
        """Stamp, validate and publish msg on key; returns the message as sent."""
        msg = dict(msg)
        msg["stamp_ns"] = time.time_ns()
        data = mtype.encode(msg)
        pub = self.publisher(key)
        if self.faults is None:
            pub.put(data)
        else:
            for d in self.faults.outgoing(
                key[len(self.keys.root) + 1 :], int(msg.get("seq", 0)), data
            ):
                pub.put(d)
        return msg

    def send(self, key: str, msg: Message) -> dict:
        """Publish a typed message on key; returns it as sent (a dict, stamped)."""
        return self.publish(key, msg.TYPE, msg.to_dict())

    def event(
        self,
        kind: str,
        text: str,
        level: str = "info",
        seq: int = 0,
        t: float = 0.0,
        data=None,
        stderr: bool = True,
    ) -> None:
        """Publish an ``event``; warnings and errors also go to stderr unless ``stderr``
        is False."""
        msg = EventMessage(
            seq=seq, t=t, source=self.role, level=level, kind=kind, text=text, data=data
        )
        try:
            self.send(self.keys.event(self.role), msg)
        except (MessageError, zenoh.ZError):
            pass
        if level != "info" and stderr:
            log(self.role, f"{level}: {text}")

    def subscribe(self, key: str, callback, remote_only: bool = False, in_order: bool = False):
        """Declare a callback subscriber; ``remote_only`` skips this session's own
        publications (an agent need not decode its own plans).

        By default Zenoh runs each subscriber's callback in a Python thread of its own, so
        the callbacks of two subscribers are not in the order their messages came in.
        ``in_order`` runs ``callback`` in the network thread instead, in arrival order with
        every other ``in_order`` subscriber of the session: for a callback that only queues
        (it holds up the session's reception while it runs)."""
        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
        handler = zenoh.handlers.Callback(callback, indirect=not in_order)
        sub = self.session.declare_subscriber(key, handler, allowed_origin=origin)
        self._keys.add(key)
        self._subs.append(sub)
        return sub

    def close(self) -> None:
        """Undeclare everything before the session closes (a process that still has a
        callback subscriber declared hangs at exit); first report what the fault injector
        did, if there is one."""
        if self._pulse is not None:
            self._pulse.stop()
        if self.faults is not None:
            for key, payload in self.faults.flush():  # held back, never dropped
                try:
                    self.publisher(f"{self.keys.root}/{key}").put(payload)
                except zenoh.ZError:
                    pass
            if self.faults.counts:
                self.event(
                    "faults_injected",
                    f"injected {sum(self.faults.counts.values())} message faults",
                    data=self.faults.summary(),
                )
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self._subs.clear()
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:
                pass
            self._token = None
        for p in self._pubs.values():
            try:
                p.undeclare()
            except Exception:
                pass
        self._pubs.clear()
