"""The heartbeats of a host's processes, as their supervisor hears them.

A ready process's main loop is hung when no beat of it has come for ``heartbeat.MISSED_S``
(``common.process.heartbeat``), on its pipe or on the bus, counted from the later of its
last beat and the moment it was seen ready, unless the process is stopped by a signal
(SIGSTOP, a debugger): a paused process is the liveliness lease's to judge.
"""

from __future__ import annotations

import threading
import time

from common.bus.messages import HEARTBEAT, MessageError, decode_on_key
from common.process import heartbeat


def stopped_by_signal(pid: int) -> bool:
    """Whether the process is stopped (state T) or traced-stopped (t), from /proc."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except OSError:
        return False
    state = stat[stat.rfind(b")") + 2 : stat.rfind(b")") + 3]
    return state in (b"T", b"t")


class Heartbeats:
    """The newest heartbeat of each role (monotonic receipt time), fed by a subscriber."""

    def __init__(self, node, local: dict | None = None):
        """``local``: role -> the time of its last beat on its pipe (``Supervisor.beats``)."""
        self._lock = threading.Lock()
        self._last: dict[str, float] = {}
        self._local = local if local is not None else {}
        self._paused: dict[str, float] = {}
        self.rejected = 0
        node.subscribe(node.keys.heartbeat_any, self._on_sample)

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        try:
            msg = decode_on_key(key, sample.payload, HEARTBEAT)  # its role is its key's
        except MessageError:
            self.rejected += 1
            return
        with self._lock:
            self._last[msg["role"]] = time.monotonic()

    def silent_s(self, role: str, pid: int, since: float) -> float:
        """Seconds without a heartbeat of ``role`` (process ``pid``), counted from no
        earlier than ``since`` (when it was seen ready) nor than a pause by a signal."""
        now = time.monotonic()
        with self._lock:
            if stopped_by_signal(pid):
                self._paused[role] = now
            last = max(
                self._last.get(role, since),
                self._local.get(role, since),
                since,
                self._paused.get(role, since),
            )
        return now - last

    def hung(self, role: str, pid: int, since: float) -> float | None:
        """The silence in seconds if ``role`` is hung, else None."""
        silent = self.silent_s(role, pid, since)
        return silent if silent > heartbeat.MISSED_S else None
