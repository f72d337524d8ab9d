"""Admission of incoming samples: the cheap checks that come before a payload is decoded.

A flood of hostile messages must cost the flooder, not the controllers. Every message a
process decodes costs it CPU (an agent: ~10 us for a small one, ~1 ms for a 250 KB one),
so each Zenoh callback first asks a ``Gate``, cheapest check first:

* by its size: a payload larger than its key's cap (state and thrust 8 KiB, event 64 KiB,
  plans and references ``horizon_max_bytes(N)``: 15 KiB at N = 6) is ``oversize``, never
  parsed, and spends no budget;
* by its publisher: each publisher (the Zenoh id in the sample's timestamp; every process of
  a run timestamps what it sends, and a publisher that does not is stamped by the router,
  so all unstamped publishers share the router's budget) has a token bucket of
  ``MSGS_PER_S`` messages and ``BYTES_PER_S`` bytes a second, with a burst of one second's
  worth. A sample beyond its publisher's budget is dropped before its payload is touched
  and counted as ``rate_limited`` (the recorder keeps its first KiB, marked). A flooder gets
  through at most its budget; the other publishers' budgets are untouched.

  The byte budget is the one that saves CPU: parsing is what costs, ~2.5 us per KB. It is
  ten times what the busiest legitimate publisher sends to one process (the plant: state,
  reference and thrust, ~2.7 KB a step, at most ~500 KB/s in a lockstep run at its fastest;
  a controller's plans at horizon 100, ~26 KB each, under 1 MB/s). The message budget is a
  backstop: a lockstep run's rate has no bound but the machine's speed (a plant at ~175
  steps a second sends ~500 messages a second here), and a small message costs Zenoh
  ~80 us to deliver but only ~6 us to reject, so little is saved below it anyway.

Then, in the caller, by its key where the key alone says no (a plan on the key of a
controller that is not a peer; ``common.bus.messages.decode_on_key`` for keys of no message).

What Zenoh itself spends delivering a message to the callback (~80 us of CPU per message
and subscriber on these machines) is spent before any of this; only the router could drop
a flood earlier, and Zenoh's router filters (downsampling, low-pass) cannot tell one
publisher from another nor count what they drop (docs/realtime.md).
"""

from __future__ import annotations

import os
import threading
import time

from common.bus.messages import (
    OVERSIZE,
    PLAN,
    RATE_LIMITED,
    REFERENCE,
    horizon_max_bytes,
    max_bytes_for_key,
    type_for_key,
)

#: a publisher's sustained budget at one receiving process, messages a second
MSGS_PER_S = 5000.0
#: and payload bytes a second
BYTES_PER_S = 8.0 * 1024 * 1024
#: publishers tracked by name; beyond them (a flood from ever new session ids) all further
#: publishers share one bucket, so the table stays bounded
MAX_PUBLISHERS = 256
UNSTAMPED = "unstamped"  #: the publisher name of a sample without a timestamp


#: the environment variable that turns every gate of a run off ("off": no caps by key, no
#: budgets; each type's own cap still holds in decoding); a benchmarking aid (bench.load)
ADMISSION_ENV = "DMPC_ADMISSION"


def receiver_max_bytes(horizon: int):
    """``max_bytes`` of a receiver that knows the run's horizon: plans and references held
    to ``horizon_max_bytes``, the rest to their type's cap."""
    cap = horizon_max_bytes(horizon)

    def max_bytes(key: str) -> int:
        return cap if type_for_key(key) in (PLAN, REFERENCE) else max_bytes_for_key(key)

    return max_bytes


def publisher_of(sample) -> str:
    """Who published a Zenoh sample: the Zenoh id in its timestamp (``UNSTAMPED`` when it
    has none)."""
    ts = getattr(sample, "timestamp", None)
    if ts is None:
        return UNSTAMPED
    try:
        return str(ts.get_id())
    except Exception:  # noqa: BLE001 - a timestamp without an id is no one in particular
        return UNSTAMPED


class Gate:
    """A cap by key and token buckets per publisher (``MSGS_PER_S``, ``BYTES_PER_S``, one
    second's burst); ``admit(sample)`` says whether a sample may be decoded, and counts a
    refusal with ``count(OVERSIZE or RATE_LIMITED, key)`` (an ``Inbox.reject``)."""

    def __init__(
        self,
        count,
        msgs_per_s: float = MSGS_PER_S,
        bytes_per_s: float = BYTES_PER_S,
        clock=time.monotonic,
        max_bytes=None,
    ):
        """``max_bytes(key)``: the largest payload taken on a key (e.g.
        ``receiver_max_bytes``), checked first (``oversize``)."""
        self.count = count
        self.max_bytes = max_bytes
        self.rates = (float(msgs_per_s), float(bytes_per_s))
        self.enabled = os.environ.get(ADMISSION_ENV) != "off"
        self.clock = clock
        self._buckets: dict[str, list] = {}  # publisher -> [messages left, bytes left, when]
        self._lock = threading.Lock()
        self.dropped = 0  #: samples refused so far

    def admit(self, sample, key: str | None = None) -> bool:
        if not self.enabled:
            return True
        key = str(sample.key_expr) if key is None else key
        try:
            size = len(sample.payload)
        except TypeError:
            size = 0
        if self.max_bytes is not None and size > self.max_bytes(key):
            self.count(OVERSIZE, key)
            return False
        who = publisher_of(sample)
        now = self.clock()
        m_rate, b_rate = self.rates
        with self._lock:
            b = self._buckets.get(who)
            if b is None:
                if len(self._buckets) >= MAX_PUBLISHERS:
                    who = "other"
                    b = self._buckets.get(who)
                if b is None:
                    b = self._buckets[who] = [m_rate, b_rate, now]
            dt = now - b[2]
            b[0] = min(m_rate, b[0] + dt * m_rate)
            b[1] = min(b_rate, b[1] + dt * b_rate)
            b[2] = now
            if b[0] >= 1.0 and b[1] >= size:
                b[0] -= 1.0
                b[1] -= size
                return True
            self.dropped += 1
        self.count(RATE_LIMITED, key)
        return False
