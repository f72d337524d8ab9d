"""The plant's book of the planner's target windows (``target`` messages).

Each window covers steps k0..k0 + len(u); the newest window (by its number) that starts
at or before a step gives that step's horizon. Windows wholly behind the plant are
dropped, so the book's size does not grow with the run.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np


@dataclass
class TargetWindow:
    index: int
    k0: int
    x: np.ndarray  #: (n+1, 12)
    u: np.ndarray  #: (n, 5)
    eta_ref: np.ndarray  #: (n+1, 6)
    nu_ref: np.ndarray  #: (n+1, 6)
    target: str
    reason: str
    status: str

    @property
    def end(self) -> int:
        return self.k0 + len(self.u)


class TargetBook:
    """The windows received, thread-safe (``add`` runs on Zenoh's threads)."""

    def __init__(self, horizon: int):
        self.N = horizon
        self.windows: list[TargetWindow] = []
        #: windows the planner announced (``target_pending``): number -> its first step
        self.pending: dict[int, int] = {}
        #: the newest step whose state the planner has checked (``target_check``), -1: none
        self.checked = -1
        self._lock = threading.Lock()
        self.changed = threading.Event()

    def add(self, msg: dict) -> bool:
        """File a decoded ``target`` message; False for a copy of a window already filed
        or a window of the wrong shape."""
        x = np.asarray(msg["x"], dtype=float)
        u = np.asarray(msg["u"], dtype=float)
        eta, nu = np.asarray(msg["eta_ref"], float), np.asarray(msg["nu_ref"], float)
        if len(u) < 1 or not (len(x) == len(eta) == len(nu) == len(u) + 1):
            return False
        w = TargetWindow(msg["window"], msg["seq"], x, u, eta, nu, msg["target"],
                         msg["reason"], msg["status"])  # fmt: skip
        with self._lock:
            if any(v.index == w.index for v in self.windows):
                return False
            self.windows.append(w)
            self.windows.sort(key=lambda v: v.index)
            self.pending = {i: k for i, k in self.pending.items() if i > w.index}
        self.changed.set()
        return True

    def _at(self, k: int) -> TargetWindow | None:
        """The newest window that starts at or before step k and still reaches it; if none
        reaches it (the planner is behind, realtime), the newest that starts before it."""
        for w in reversed(self.windows):
            if w.k0 <= k <= w.end:
                return w
        return next((w for w in reversed(self.windows) if w.k0 <= k), None)

    def announce(self, window: int, from_step: int) -> None:
        """The planner is planning window ``window`` from ``from_step`` (a replan, a new
        path): a lockstep plant waits for it there (``ready``)."""
        with self._lock:
            if self.windows and window <= self.windows[-1].index:
                return  # already here
            if len(self.pending) < 8:  # a few at a time; more is not a planner's
                self.pending[window] = from_step
        self.changed.set()

    def check(self, msg: dict) -> None:
        """File a decoded ``target_check``: the planner has checked the state of step
        ``seq``; with a ``window`` it is planning that window from step seq + 1 on."""
        k, window = msg["seq"], msg["window"]
        if window >= 0:
            self.announce(window, k + 1)
        with self._lock:
            self.checked = max(self.checked, k)
        self.changed.set()

    def unchecked(self, k: int) -> bool:
        """Lockstep: whether step k must still wait for the planner's verdict on the state
        of step k - 1 (step 0 has none to wait for)."""
        with self._lock:
            return self.checked < k - 1

    def withdraw(self, window: int) -> None:
        """The announced window ``window`` will not come."""
        with self._lock:
            self.pending.pop(window, None)
        self.changed.set()

    def forget_pending(self) -> None:
        with self._lock:
            self.pending.clear()

    def ready(self, k: int) -> bool:
        """Lockstep: whether the planner has checked the state of step k - 1, step k's
        horizon is here and no announced window that starts at or before k is still to
        come."""
        with self._lock:
            waiting = self.checked < k - 1 or any(start <= k for start in self.pending.values())
        return not waiting and self.covers(k)

    def covers(self, k: int) -> bool:
        """Whether step k's whole horizon (x[k..k+N]) is in the book."""
        with self._lock:
            w = self._at(k)
            return w is not None and k + self.N <= w.end

    def window(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, str]:
        """Step k's horizon of the target (x (N+1, 12), u (N, 5)), the user's reference at k
        (eta_ref, nu_ref) and the target's kind; a horizon beyond the window's end holds its
        last sample (the planner is behind), also past the window's end. KeyError if no
        window starts at or before k."""
        with self._lock:
            w = self._at(k)
            if w is None:
                raise KeyError(k)
            i = min(k - w.k0, len(w.x) - 1)
            rows = np.minimum(np.arange(i, i + self.N + 1), len(w.x) - 1)
            x, u = w.x[rows], w.u[np.minimum(rows[:-1], len(w.u) - 1)]
            return x, u, w.eta_ref[i], w.nu_ref[i], w.target

    def forget_before(self, k: int) -> None:
        """Drop the windows a newer one has overtaken by step k (one that starts at or
        before k): what is left is the one step k uses and those ahead of it."""
        with self._lock:
            self.windows = [
                w
                for j, w in enumerate(self.windows)
                if not any(v.k0 <= k for v in self.windows[j + 1 :])
            ]
