"""The heartbeats of a host's processes, as their supervisor hears them.

A ready process's main loop is hung when no beat of it has come for ``heartbeat.MISSED_S``
(``common.process.heartbeat``), on its pipe or on the bus, counted from the later of its
last beat and the moment it was seen ready, unless the process is stopped by a signal
(SIGSTOP, a debugger): a paused process is the liveliness lease's to judge.

Nor is a starved process hung: on a machine short of CPU, a process below the control tier
(the recorder) can wait on the run queue for seconds while the loop takes the cores (a
nice-19 process pinned beside a nice -10 one was not run at all for 2 s here), and its
beats stop although nothing is stuck. So while a process is silent its supervisor looks,
at each pass, whether any of its threads is ready to run (state ``R`` in
``/proc/<pid>/task/<tid>/stat``): one that was in at least ``STARVED_SHARE`` of the looks
is starved, and is given up to ``STARVED_MAX_S`` of silence before it is taken as hung. A
deadlocked loop sleeps on its lock (state ``S``), and so, mostly, do its other threads.
"""

from __future__ import annotations

import os
import threading
import time

from common.bus.messages import HEARTBEAT, MessageError, decode_on_key
from common.process import heartbeat

#: a silent process found with a thread ready to run at this share of the looks is starved
STARVED_SHARE = 0.5
#: a starved process is hung all the same once silent this long, s
STARVED_MAX_S = 10.0


def _state(stat_path: str) -> bytes | None:
    """The one-letter scheduling state in a /proc ``stat`` file (after "pid (comm) ")."""
    try:
        with open(stat_path, "rb") as f:
            stat = f.read()
    except OSError:
        return None  # gone (a thread that just ended, a process that exited)
    return stat[stat.rfind(b")") + 2 : stat.rfind(b")") + 3]


def runnable(pid: int) -> bool:
    """Whether any thread of process ``pid`` is ready to run or running (state R)."""
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return False
    return any(_state(f"/proc/{pid}/task/{tid}/stat") == b"R" for tid in tids)


def stopped_by_signal(pid: int) -> bool:
    """Whether the process is stopped (state T) or traced-stopped (t), from /proc."""
    return _state(f"/proc/{pid}/stat") in (b"T", b"t")


class Heartbeats:
    """The newest heartbeat of each role (monotonic receipt time), fed by a subscriber."""

    def __init__(self, node, local: dict | None = None):
        """``local``: role -> the time of its last beat on its pipe (``Supervisor.beats``)."""
        self._lock = threading.Lock()
        self._last: dict[str, float] = {}
        self._local = local if local is not None else {}
        self._paused: dict[str, float] = {}
        #: role -> [looks, looks that found a thread ready to run] while it is silent
        self._looks: dict[str, list[int]] = {}
        self.starved: dict[str, float] = {}  #: role -> longest silence forgiven as starved, s
        self.starving: set[str] = set()  #: roles silent now, and starved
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
        """The silence in seconds if ``role`` is hung (not merely starved of CPU), else
        None. Called every supervisor pass: each call while it is silent is a look."""
        silent = self.silent_s(role, pid, since)
        if silent <= 1.5 * heartbeat.PERIOD_S:  # beating
            self._looks.pop(role, None)
            self.starving.discard(role)
            return None
        looks = self._looks.setdefault(role, [0, 0])
        looks[0] += 1
        looks[1] += runnable(pid)
        if silent <= heartbeat.MISSED_S:
            return None
        if silent < STARVED_MAX_S and looks[1] >= STARVED_SHARE * looks[0]:
            self.starved[role] = max(self.starved.get(role, 0.0), silent)
            self.starving.add(role)
            return None
        self.starving.discard(role)
        return silent
