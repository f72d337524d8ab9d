"""The recorder process: every message of a run, and the Foxglove view of it, into one MCAP.

    python -m recorder recorder --robot rov0 --out run.mcap --connect tcp/127.0.0.1:7447

It subscribes to ``dmpc/<robot>/**``. The Zenoh callback only enqueues (key, payload bytes,
receive time); one writer thread writes each message with ``log_time`` = the run's
simulated time when it came (the newest ``t`` of the plant's ``truth``, ``measurement`` or
``state``, in ns from 0: a recording plays on simulated time, a lockstep run's 40 s as 40
s) and ``publish_time`` = its receive time (the sender's own stamp is the message's
``stamp_ns``), derives the Foxglove topics from ``state`` and ``path`` messages (stamped
with simulated time, written at it), and flushes the chunk once its
oldest message has waited ``--flush-interval`` (default ``FLUSH_INTERVAL_S`` = 0.5 s) and
after each of the plant's events, so a SIGKILL loses at most the messages of its last
flush interval (and any it had received but not yet written). Once ready it declares
the liveliness token ``dmpc/<robot>/alive/recorder``. It finishes the file and exits 0 on
the plant's ``finished`` event (which arrives after everything the plant published before
it: same route, FIFO), on SIGINT and on SIGTERM.

Invalid and oversized payloads (hostile input): a payload that is not a valid message of
its key's type is written as it came, on its topic (so a recording shows what was on the
bus), and counted by reason (``common.bus.messages.REASONS``) and key. A payload larger than
its type's cap (``common.bus.messages.max_bytes_for_key``: 256 KiB, 2 MiB for ``path``) is
not kept whole: its size is checked in the Zenoh callback, before it is copied into the
queue, and only its first ``RECORD_HEAD_BYTES`` go in, as one JSON record on
``dmpc/<robot>/recorder/truncated`` (``{"key", "size", "reason": "oversize", "head"}``),
counted as ``oversize``. So a flood of large messages costs neither memory nor disk. As a
backstop, while more than ``MAX_QUEUED_BYTES`` wait in the queue (the disk is slower than
the bus), any payload larger than ``RECORD_HEAD_BYTES`` is recorded the same way with
reason ``backlog`` (counted apart, in ``backlog``: it may have been valid): memory stays
bounded and nothing is dropped silently. A publisher beyond its budget
(``common.bus.admission``: a flood) has the rest of its payloads recorded the same way, reason
``rate_limited``, counted like a rejection. The recorder rejects nothing, so it publishes
nothing; it writes its counts into the recording itself, as ``event`` messages of source
``recorder``, kind ``rejected`` (``common.bus.rejections``: cumulative, at most one a second
while they change, and a last one when it stops), which summary.json reads with the
others'.
"""

from __future__ import annotations

import queue
import threading
import time

from common.bus.admission import Gate
from common.bus.keys import Keys
from common.bus.messages import (
    EVENT,
    MEASUREMENT,
    OVERSIZE,
    RATE_LIMITED,
    STATE,
    TRUTH,
    EventMessage,
    MessageError,
    decode_on_key,
    max_bytes_for_key,
    type_for_key,
)
from common.bus.rejections import EVENT_KIND as REJECTED_KIND
from common.bus.rejections import INTERVAL_S as REJECTED_INTERVAL_S
from common.bus.rejections import RejectionCounts
from common.config import RunConfig
from common.process import heartbeat
from common.recording.foxglove import FoxgloveDeriver, sim_ns, stamp_of
from common.recording.mcap_io import McapRecorderWriter, dmpc_schema_name

ROLE = "recorder"
#: the plant's messages, whose ``t`` is the run's simulated clock
CLOCK_TYPES = (TRUTH, MEASUREMENT, STATE)
#: no written message stays unflushed longer than this by default, s (what a SIGKILL loses)
FLUSH_INTERVAL_S = RunConfig.flush_interval
#: bytes kept of a payload over its type's cap (and of a large one while the queue is full)
RECORD_HEAD_BYTES = 1024
#: bytes of payloads waiting in the queue past which large payloads are truncated too
MAX_QUEUED_BYTES = 64 * 1024 * 1024
BACKLOG = "backlog"  #: reason of a payload truncated because the queue was full


class Recorder:
    """Writes received samples to the MCAP; no Zenoh import, so it is testable alone.

    ``enqueue`` is what the Zenoh callback calls (any thread); ``run`` is the writer
    thread's loop; ``handle`` writes one sample (called by ``run``, or directly in tests).
    """

    _STOP = object()

    def __init__(
        self,
        keys: Keys,
        writer: McapRecorderWriter,
        flush_interval_s: float = FLUSH_INTERVAL_S,
        geometry=None,
    ):
        """``geometry``: the simulated thrusters' (their limits in the plots; default the
        model's)."""
        self.keys = keys
        self.writer = writer
        self.flush_interval_s = flush_interval_s
        self.deriver = FoxgloveDeriver(keys.root, geometry=geometry)
        self.finished = (
            threading.Event()
        )  #: set once the plant's "finished" event is written (or writing failed)
        self.received = 0  #: samples from the bus written
        self.invalid = 0  #: ... of which not valid for their type (kept as they came)
        self.truncated = 0  #: ... of which over the cap or in a backlog: only the head kept
        self.counts = RejectionCounts()  #: the invalid ones, by reason and key
        self.backlog = 0  #: large payloads cut in a backlog (may have been valid)
        self._rejected_written = (0, 0)  # (total, backlog) of the last counts written
        self._rejected_at = 0.0  # monotonic time they were written
        self._queued_bytes = 0  # payload bytes in the queue
        self._queued_lock = threading.Lock()
        self.derived = 0  #: Foxglove messages written
        self.plant_events = 0  #: events from the plant written (each is flushed at once)
        self.flushes = 0  #: flushes done by the writer thread
        self.max_flush_lag_s = (
            0.0  #: longest receive -> flushed of any message (what a SIGKILL would have lost)
        )
        self._oldest_unflushed_ns = 0  #: receive time of the oldest unflushed message
        self.error: BaseException | None = None
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self.gate = Gate(lambda reason, key: None)  # counted by the writer thread (handle)
        #: the newest simulated time of the plant's (its ``truth``, ``measurement``, the
        #: ``state``), ns: every message's ``log_time``
        self.sim_ns = 0

    # -- the Zenoh side -------------------------------------------------------------------
    def enqueue(
        self,
        key: str,
        payload: bytes,
        receive_ns: int,
        size: int | None = None,
        reason: str | None = None,
    ) -> None:
        """Queue one sample for the writer thread (cheap: called in the Zenoh callback).

        ``size`` (the payload's real size) marks ``payload`` as its head only, cut for
        ``reason`` (default: oversize or backlog, whichever applies)."""
        if reason is not None:
            self._queue.put((key, payload, receive_ns, size, reason))
        elif size is None:
            size = len(payload)
            with self._queued_lock:
                backlog = size > RECORD_HEAD_BYTES and self._queued_bytes + size > MAX_QUEUED_BYTES
            if backlog or size > max_bytes_for_key(key):
                return self.enqueue(key, payload[:RECORD_HEAD_BYTES], receive_ns, size)
            with self._queued_lock:
                self._queued_bytes += size
            self._queue.put((key, payload, receive_ns))
        else:
            self._queue.put((key, payload, receive_ns, size))

    def on_sample(self, sample) -> None:
        """Zenoh subscriber callback: receive time first, then enqueue (an oversized payload
        is cut to its head before it is queued)."""
        receive_ns = time.time_ns()
        key = str(sample.key_expr)
        size = len(sample.payload)
        if size > max_bytes_for_key(key):  # over its type's cap: the head only, no budget spent
            self.enqueue(key, sample.payload.to_bytes()[:RECORD_HEAD_BYTES], receive_ns, size)
        elif not self.gate.admit(sample, key):  # beyond its publisher's budget: the head only
            self.enqueue(
                key, sample.payload.to_bytes()[:RECORD_HEAD_BYTES], receive_ns, size, RATE_LIMITED
            )
        else:
            self.enqueue(key, sample.payload.to_bytes(), receive_ns)

    # -- the writer thread ----------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="mcap-writer", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 30.0) -> None:
        """Write everything queued so far, then end the writer thread (and write the last
        counts of invalid payloads)."""
        if self._thread is None:
            return
        self._queue.put(self._STOP)
        self._thread.join(timeout)
        if not self._thread.is_alive() and self.error is None:
            try:
                self.write_rejections(force=True)
            except Exception as exc:  # noqa: BLE001 - reported by main like a writer error
                self.error = exc

    def run(self) -> None:
        """Write queued samples until ``stop``.

        The flush rule (what a SIGKILL can lose): the chunk in progress is flushed to the
        file once the oldest message in it has waited ``flush_interval_s`` since it was
        written, and at once after each of the plant's events (``started``, ``stopped``,
        ``error``, ``deadline_miss``, ...). A killed recorder therefore loses the messages
        written in its last ``flush_interval_s`` at most, plus what it had received but not
        yet written (its queue; ``max_flush_lag_s`` measures both)."""
        first_unflushed = None  # monotonic time the oldest unflushed message was written
        try:
            while True:
                heartbeat.beat()  # the writer is the recorder's loop
                wait = (
                    heartbeat.PERIOD_S
                    if first_unflushed is None
                    else min(
                        heartbeat.PERIOD_S,
                        max(0.0, first_unflushed + self.flush_interval_s - time.monotonic()),
                    )
                )
                try:
                    item = self._queue.get(timeout=wait)
                except queue.Empty:
                    item = None
                if item is self._STOP:
                    break
                if item is not None:
                    plant_events = self.plant_events
                    self.handle(*item)
                    if first_unflushed is None:
                        first_unflushed, self._oldest_unflushed_ns = time.monotonic(), item[2]
                    if self.plant_events != plant_events:
                        self._flush()
                        first_unflushed = None
                if (
                    first_unflushed is not None
                    and time.monotonic() - first_unflushed >= self.flush_interval_s
                ):
                    self._flush()
                    first_unflushed = None
            self.write_derived(self.deriver.on_finish(), time.time_ns())  # the rest: finish()
        except BaseException as exc:  # noqa: BLE001 - reported by main, the file is finished there
            self.error = exc
            self.finished.set()

    def _flush(self) -> None:
        """Flush the chunk in progress to the file (and count how late that was)."""
        self.writer.flush()
        self.flushes += 1
        self.max_flush_lag_s = max(
            self.max_flush_lag_s, (time.time_ns() - self._oldest_unflushed_ns) / 1e9
        )

    def handle(
        self,
        key: str,
        payload: bytes,
        receive_ns: int,
        size: int | None = None,
        reason: str | None = None,
    ) -> None:
        """Write one sample and what derives from it.

        ``receive_ns``: recorder's wall clock at reception, ns since the Unix epoch;
        ``size``: the payload was cut to its head (``enqueue``), this was its size."""
        if size is not None:
            return self._handle_truncated(key, payload, receive_ns, size, reason)
        with self._queued_lock:
            self._queued_bytes -= len(payload)
        mtype = type_for_key(key)
        msg = None
        if mtype is not None:
            try:
                msg = decode_on_key(key, payload, mtype)
            except MessageError as exc:
                self.invalid += 1
                self._count(exc.reason, key)
        self.write_rejections()
        if msg is not None and mtype in CLOCK_TYPES:
            self.sim_ns = max(self.sim_ns, sim_ns(msg["t"]))
        self.writer.write(
            key, payload, self.sim_ns, receive_ns, dmpc_schema_name(mtype.name) if mtype else None
        )
        self.received += 1
        if msg is None:
            return
        self.write_derived(self.deriver.derive(mtype.name, msg), receive_ns)
        if mtype is EVENT:
            if msg["source"] == "plant":
                self.plant_events += 1  # run() flushes after it
                if msg["kind"] == "finished":
                    self.finished.set()

    def _handle_truncated(
        self, key: str, head: bytes, receive_ns: int, size: int, reason: str | None = None
    ) -> None:
        """Record the head of a payload that was not kept whole, clearly marked: over its
        cap (oversize), in a backlog, or beyond its publisher's budget (rate_limited,
        counted like a rejection, as the control processes count it)."""
        reason = reason or (OVERSIZE if size > max_bytes_for_key(key) else BACKLOG)
        record = {
            "key": key,
            "size": size,
            "reason": reason,
            "head": bytes(head[:RECORD_HEAD_BYTES]).decode("utf-8", "backslashreplace"),
        }
        self.writer.write_json(
            f"{self.keys.root}/recorder/truncated", record, self.sim_ns, receive_ns, None
        )
        self.received += 1
        self.truncated += 1
        if reason == BACKLOG:
            self.backlog += 1
        else:
            self.invalid += 1
            self._count(reason, key)
        self.write_rejections()

    def _count(self, reason: str, key: str) -> None:
        self.counts.count(reason, key)

    @property
    def rejected(self) -> dict:
        """The counts of invalid payloads ({"total", "by_reason", "by_key"}) and ``backlog``."""
        return {**self.counts.snapshot(), "backlog": self.backlog}

    def write_rejections(self, force: bool = False) -> None:
        """Write the cumulative counts of invalid payloads into the recording as an event of
        source recorder, kind rejected: when they changed, at most once a second (``force``:
        now, at the end)."""
        counts = self.rejected
        state = (counts["total"], counts["backlog"])
        if state == self._rejected_written or (
            not force and time.monotonic() - self._rejected_at < REJECTED_INTERVAL_S
        ):
            return
        self._rejected_written, self._rejected_at = state, time.monotonic()
        now = time.time_ns()
        data = counts
        text = f"{state[0]} invalid messages recorded as they came" + (
            f", {state[1]} large ones cut in a backlog" if state[1] else ""
        )
        msg = EventMessage(
            seq=0,
            t=0.0,
            stamp_ns=now,
            source=ROLE,
            level="warning",
            kind=REJECTED_KIND,
            text=text,
            data=data,
        )
        payload = EVENT.encode(msg.to_dict())
        self.writer.write(
            self.keys.event(ROLE), payload, self.sim_ns, now, dmpc_schema_name(EVENT.name)
        )

    def write_derived(self, derived, receive_ns: int) -> None:
        """Write Foxglove messages ``(topic, schema_name, message)`` at the simulated time
        they are stamped with, received when their source was."""
        for topic, schema_name, fox in derived:
            self.writer.write_json(topic, fox, stamp_of(fox), receive_ns, schema_name)
            self.derived += 1
