"""Rejected messages, announced: each receiving process publishes its cumulative counts.

A process that rejects messages (``Inbox.reject``, reasons from ``common.bus.messages.REASONS``)
publishes an ``event`` of kind ``rejected``, level ``warning``, whose ``data`` is its
CUMULATIVE count so far::

    {"total": 12, "by_reason": {"json": 3, "limit": 9}, "by_key": {"dmpc/rov0/plan/surge": 12}}

at most once per ``interval_s`` (1 s) and only when the counts changed, from a small timer
thread (never from a Zenoh callback: a publication may block under congestion), and once
more on ``publish`` / ``close`` at the end of the run. A reader takes the last such event of
each source (``analysis.summary``). Nothing is published while nothing was rejected.
"""

from __future__ import annotations

import threading

#: the event kind of the counts (contract: summary.json rejected_messages reads it)
EVENT_KIND = "rejected"
#: at most one rejection event per process this often, s
INTERVAL_S = 1.0


class RejectionCounts:
    """Cumulative counts of rejected messages by reason (``common.bus.messages.REASONS``)
    and by the key they came on: at most ``MAX_KEYS`` keys by name, then "other" (a flood on
    ever new keys cannot grow them). Thread-safe. Every receiver counts with one."""

    MAX_KEYS = 64

    def __init__(self):
        self._lock = threading.Lock()
        self.by_reason: dict[str, int] = {}
        self.by_key: dict[str, int] = {}

    def count(self, reason: str, key=None) -> None:
        with self._lock:
            self.by_reason[reason] = self.by_reason.get(reason, 0) + 1
            if key is not None:
                key = str(key)[:200]
                if key not in self.by_key and len(self.by_key) >= self.MAX_KEYS:
                    key = "other"
                self.by_key[key] = self.by_key.get(key, 0) + 1

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.by_reason.values())

    def snapshot(self) -> dict:
        """{"total", "by_reason", "by_key"}: what a ``rejected`` event's data holds."""
        with self._lock:
            by_reason = dict(self.by_reason)
            return {
                "total": sum(by_reason.values()),
                "by_reason": by_reason,
                "by_key": dict(self.by_key),
            }


def describe(counts: dict) -> str:
    """One line: 'rejected 12 messages so far (json 3, limit 9)'."""
    reasons = ", ".join(
        f"{r} {n}" for r, n in sorted(counts["by_reason"].items(), key=lambda kv: (-kv[1], kv[0]))
    )
    n = counts["total"]
    return f"rejected {n} message{'s' if n != 1 else ''} so far ({reasons})"


class RejectionReporter:
    """Publishes ``source``'s rejection counts (``counts()``: ``Inbox.rejections``) through
    ``node.event``, rate-limited. ``step()`` gives the (seq, t) to stamp the event with."""

    def __init__(self, node, counts, step=lambda: (0, 0.0), interval_s: float = INTERVAL_S):
        self.node = node
        self.counts = counts
        self.step = step
        self.interval_s = interval_s
        self.published_total = 0  #: the total of the last event published
        self._logged = False
        self._lock = threading.Lock()  # one publication at a time, in order of the counts
        self._stop = threading.Event()
        node.publisher(
            node.keys.event(node.role)
        )  # declared here (the caller's thread), not by the timer
        self._thread = threading.Thread(target=self._run, name="rejections", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.publish()

    def publish(self) -> bool:
        """Publish the counts now if they changed since the last event; True if it did."""
        with self._lock:
            counts = self.counts()
            if counts["total"] == self.published_total:
                return False
            self.published_total = counts["total"]
            seq, t = self.step()
            # on stderr the first time only: the recording and the summary hold them all
            self.node.event(
                EVENT_KIND,
                describe(counts),
                "warning",
                seq,
                t,
                data=counts,
                stderr=not self._logged,
            )
            self._logged = True
            return True

    def close(self) -> None:
        """Stop the timer and publish the final counts (if they changed)."""
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=2 * self.interval_s)
        try:
            self.publish()
        except Exception:  # noqa: BLE001 - the session may be closing; nothing to do then
            pass
