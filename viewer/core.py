"""The live view of a run: every valid message of the bus, and the Foxglove topics derived
from them, served to the Foxglove app over its WebSocket protocol (``foxglove-sdk``).

``LiveView`` takes what a Zenoh callback hands it (key, payload, receive time) into a
bounded queue and returns at once; one thread decodes, derives and serves. So a slow
client, or a slow viewer, never holds the bus: when the queue is full the oldest waiting
message is dropped (counted in ``dropped``). It serves what the recorder records, in the
same form:

- every valid message of ``dmpc/<robot>/**`` but the exchange rounds' plans
  (``round/*``: it shows the final ones) on a channel named by its key, schema
  ``dmpc.<type>`` (an invalid or oversized payload is not served: counted in
  ``rejected``; a publisher beyond its budget likewise, ``common.bus.admission``);
- the Foxglove topics (``common.recording.foxglove.FoxgloveDeriver``: the robot, its
  thrusters, the horizons, the paths, ``foxglove.Log``, ``dmpc.metrics``).

Time is the run's simulated time, as in the recording: each message is logged at the
newest simulated time of the plant's (``truth``, ``measurement``, ``state``) and the
server broadcasts that time (the SDK's ``Time`` capability), so the app's clock is the
run's. Messages that are sent once or seldom (the static transform, the robot's body, the
paths) are sent again to a client that subscribes later, so that a client that connects
mid-run, or after the end, sees the whole scene.
"""

from __future__ import annotations

import queue
import threading
import time

import foxglove

from common.bus.admission import Gate
from common.bus.keys import ROLES, SUPERVISORS, FoxgloveTopics, Keys
from common.bus.messages import (
    MEASUREMENT,
    PATH,
    STATE,
    TRUTH,
    MessageError,
    decode_on_key,
    max_bytes_for_key,
    type_for_key,
)
from common.control import registry
from common.process import heartbeat
from common.recording.foxglove import FRAME_TRANSFORM, FoxgloveDeriver, sim_ns, stamp_of
from common.recording.mcap_io import dmpc_schema_name, schema_data
from common.security.access import VIEWED  # the keys it serves, under dmpc/<robot>/

ROLE = "viewer"
#: the plant's messages, whose ``t`` is the run's simulated clock
CLOCK_TYPES = (TRUTH, MEASUREMENT, STATE)
#: messages waiting to be served at most (then the oldest is dropped)
QUEUE_MAX = 4096


class Listener(foxglove.ServerListener):
    """A client's subscription: its channel's latched messages are sent again."""

    def __init__(self, view: LiveView):
        self.view = view

    def on_subscribe(self, client, channel) -> None:
        self.view.resend(channel.topic)


class LiveView:
    """The run served live on ``host:port``; no Zenoh import, so it is testable alone."""

    _STOP = object()
    _DRAIN = object()

    def __init__(self, keys: Keys, host: str, port: int, geometry=None, name: str = ROLE):
        """``geometry``: the simulated thrusters' (their limits in ``dmpc.metrics``)."""
        self.keys = keys
        self.deriver = FoxgloveDeriver(keys.root, geometry=geometry)
        fox = FoxgloveTopics(keys.root)
        #: topics whose newest message a late subscriber gets at once
        self.latched_topics = {
            fox.scene,
            fox.reference_path,
            fox.target_path,
            fox.path,
            keys.path,
        }
        self.context = foxglove.Context()
        self.host = host
        try:
            self.server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                capabilities=[foxglove.Capability.Time],
                server_listener=Listener(self),
                context=self.context,
            )
        except RuntimeError as exc:
            raise ValueError(f"cannot serve on {host}:{port}: {exc}") from None
        self.port = self.server.port
        self.channels: dict = {}  #: topic -> foxglove.Channel
        for topic, schema_name in self.topics().items():  # a client subscribes before they come
            self._channel(topic, schema_name)
        self.latched: dict = {}  #: topic -> [(message, log_ns)] to send a late subscriber
        self.sim_ns = 0  #: the run's newest simulated time, ns
        self.gate = Gate(lambda reason, key: None)
        self.received = self.served = self.derived = 0
        self.rejected = self.dropped = 0
        self._queue: queue.Queue = queue.Queue(QUEUE_MAX)
        self.subscribed = threading.Event()  #: a client has subscribed to a channel
        self.subscribed_topics: set = set()  #: the channels clients have subscribed to
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def subscriptions(self) -> list[str]:
        """What it reads: every key of the run but the exchange rounds' plans (it shows
        the final ones)."""
        k = self.keys
        return [f"{k.root}/{rel}" for rel in VIEWED]

    def topics(self) -> dict:
        """Topic -> schema name of every topic a run of this robot has (its processes'
        messages, the derived ones), advertised from the start."""
        k = self.keys
        bus = [k.state, k.truth, k.measurement, k.reference, k.thrust, k.path, k.target, k.run]
        bus += [k.plan(c) for c in registry.NAMES]
        roles = (*ROLES, *SUPERVISORS)
        bus += [k.event(r) for r in roles] + [k.heartbeat(r) for r in roles]
        typed = {key: dmpc_schema_name(type_for_key(key).name) for key in bus}
        return typed | self.deriver.schemas()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    # -- the Zenoh side -------------------------------------------------------------------
    def on_sample(self, sample) -> None:
        """Zenoh subscriber callback: the cheap checks, then the queue (never blocks)."""
        key = str(sample.key_expr)
        if len(sample.payload) > max_bytes_for_key(key) or not self.gate.admit(sample, key):
            self.rejected += 1
            return
        self.enqueue(key, sample.payload.to_bytes())

    def enqueue(self, key: str, payload: bytes, block: bool = False) -> None:
        """Queue one message (any thread); the oldest waiting one goes if the queue is full
        (``block``: wait for room instead, a replay's)."""
        if block:
            self._queue.put((key, payload))
            return
        while True:
            try:
                self._queue.put_nowait((key, payload))
                return
            except queue.Full:
                try:
                    self._queue.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass

    def wait_for_client(self, timeout: float, settle: float = 1.0) -> bool:
        """Until a client has subscribed and then subscribed to nothing more for ``settle``
        s (it subscribes channel by channel), or ``timeout`` s; whether one did."""
        deadline = time.monotonic() + timeout
        while not self.subscribed.is_set() and time.monotonic() < deadline:
            time.sleep(0.05)
        if not self.subscribed.is_set():
            return False
        seen, quiet_since = -1, time.monotonic()
        while time.monotonic() - quiet_since < settle and time.monotonic() < deadline:
            if len(self.subscribed_topics) != seen:
                seen, quiet_since = len(self.subscribed_topics), time.monotonic()
            time.sleep(0.05)
        return True

    def drain(self, timeout: float = 10.0) -> bool:
        """Wait until everything queued so far is served (False after ``timeout`` s)."""
        done = threading.Event()
        self._queue.put((self._DRAIN, done))
        return done.wait(timeout)

    def resend(self, topic: str) -> None:
        """A client subscribed to ``topic``: its latched messages, by the serving thread."""
        self.subscribed_topics.add(topic)
        self.subscribed.set()
        self.enqueue(None, topic)

    # -- the serving thread ---------------------------------------------------------------
    def start(self) -> LiveView:
        self._thread = threading.Thread(target=self.run, name="live-view", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """Serve what is queued, end the thread and the server."""
        if self._thread is not None:
            self._queue.put(self._STOP)
            self._thread.join(timeout)
        self.server.stop()

    def run(self) -> None:
        try:
            while True:
                heartbeat.beat()  # the serving thread is the viewer's loop
                try:
                    item = self._queue.get(timeout=heartbeat.PERIOD_S)
                except queue.Empty:
                    continue
                if item is self._STOP:
                    return
                key, payload = item
                if key is self._DRAIN:
                    payload.set()
                elif key is None:
                    self._send_latched(payload)
                else:
                    self.handle(key, payload)
        except BaseException as exc:  # noqa: BLE001 - the viewer's loop reports it
            self.error = exc

    def handle(self, key: str, payload: bytes) -> None:
        """Serve one message of the bus and what derives from it."""
        self.received += 1
        mtype = type_for_key(key)
        if mtype is None:
            self.rejected += 1
            return
        try:
            msg = decode_on_key(key, payload, mtype)
        except MessageError:
            self.rejected += 1
            return
        if mtype in CLOCK_TYPES and sim_ns(msg["t"]) > self.sim_ns:
            self.sim_ns = sim_ns(msg["t"])
            self.server.broadcast_time(self.sim_ns)
        self._log(key, dmpc_schema_name(mtype.name), payload, self.sim_ns, latch=mtype is PATH)
        self.served += 1
        for topic, schema_name, fox in self.deriver.derive(mtype.name, msg):
            log_ns = stamp_of(fox)
            static = schema_name == FRAME_TRANSFORM and fox.get("child_frame_id") == "ned"
            self._log(topic, schema_name, fox, log_ns, latch=static)
            self.derived += 1

    def _channel(self, topic: str, schema_name: str):
        ch = self.channels.get(topic)
        if ch is None:
            schema = foxglove.Schema(
                name=schema_name, encoding="jsonschema", data=schema_data(schema_name)
            )
            ch = foxglove.Channel(
                topic, message_encoding="json", schema=schema, context=self.context
            )
            self.channels[topic] = ch
        return ch

    def _log(self, topic: str, schema_name: str, msg, log_ns: int, latch: bool = False) -> None:
        self._channel(topic, schema_name).log(msg, log_time=log_ns)
        if topic in self.latched_topics:
            self.latched[topic] = [(schema_name, msg, log_ns)]
        elif latch:  # a static transform on a channel that carries others
            self.latched.setdefault(topic, []).append((schema_name, msg, log_ns))
            del self.latched[topic][:-1]

    def _send_latched(self, topic: str) -> None:
        for schema_name, msg, log_ns in self.latched.get(topic, []):
            self._channel(topic, schema_name).log(msg, log_time=log_ns)

    def describe(self) -> str:
        """A line on what was served."""
        return (
            f"{self.served} messages served of {self.received} received ({self.derived} "
            f"foxglove; {self.rejected} rejected, {self.dropped} dropped while busy)"
        )
