"""The transfer to a path that starts out of reach.

A path requested during a run may start anywhere. Joining it at once, with its clock
already running, sets the target a dash from rest to a point that moves on meanwhile: the
target then banks the robot to the planner's attitude bound, and on a robot that is not
quite its model, rolls it over. So a path whose start is more than ``REACH_M`` from the
target is reached first by a transfer: a quintic in time on each axis from the target's
position and velocity (acceleration 0) to the path's start, position, velocity and
acceleration matched, as short as keeps the speed within ``TRANSFER_SPEED_M_S`` and the
acceleration within ``TRANSFER_ACCEL_M_S2`` (the helix asks 0.27 m/s and 0.125 m/s^2 of
the robot). The path's clock starts when the transfer ends, on a sample (``clock
"joined"``); with ``clock "receipt"`` the path's times count from the request, and the
transfer goes to the point the path has reached when the transfer arrives.
"""

from __future__ import annotations

import math

import numpy as np

from .path import Path3D, PathError

#: a path's start farther than this from the target is reached by a transfer, m
REACH_M = 0.05
#: the transfer's highest speed, m/s (higher only where the target or the path is faster)
TRANSFER_SPEED_M_S = 0.2
#: the transfer's highest acceleration, m/s^2
TRANSFER_ACCEL_M_S2 = 0.1
#: a transfer that starts or ends faster, or accelerating harder, than its bounds may exceed
#: its ends' speed and acceleration by this factor (a quintic that matches them overshoots
#: them a little just after; the robot is trimmed for them there)
ENDS_MARGIN = 1.05
#: the shortest transfer, s
MIN_TRANSFER_S = 1.0
#: the longest, s (2 m at the default speed takes 19 s)
MAX_TRANSFER_S = 600.0
#: the two clocks of a requested path
CLOCKS = ("joined", "receipt")


class TransferPath(Path3D):
    """A quintic on each axis over [0, ``duration``]: from position ``p0``, velocity ``v0``
    and acceleration ``a0`` to ``p1``, ``v1``, ``a1`` (past its end: its end's values; the
    path joined follows on from there). ``psi0``: the heading held while it does not move
    horizontally (a vertical transfer keeps the robot's heading)."""

    def __init__(self, p0, v0, a0, p1, v1, a1, duration: float, psi0: float | None = None):
        self.name = "transfer"
        self.end_time = float(duration)
        self.psi0 = psi0
        T = self.end_time
        p0, v0, a0, p1, v1, a1 = (np.asarray(v, dtype=float)[:3] for v in (p0, v0, a0, p1, v1, a1))
        # c0 + c1 s + ... + c5 s^5 in the scaled time s = t / T, per axis
        A = np.array(
            [[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
             [1, 1, 1, 1, 1, 1], [0, 1, 2, 3, 4, 5], [0, 0, 2, 6, 12, 20]],
            dtype=float,
        )  # fmt: skip
        rhs = np.stack([p0, v0 * T, a0 * T * T, p1, v1 * T, a1 * T * T])
        self._c = np.linalg.solve(A, rhs)  # (6, 3)

    def derivatives(self, t):
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.end_time)
        T = self.end_time
        s = t / T
        pw = np.stack([s**i for i in range(6)], axis=1)
        d1 = np.stack([i * s ** max(i - 1, 0) for i in range(6)], axis=1)
        d2 = np.stack([i * (i - 1) * s ** max(i - 2, 0) for i in range(6)], axis=1)
        pos = pw @ self._c
        vel = d1 @ self._c / T
        acc = d2 @ self._c / T**2
        return pos, vel, acc

    def peaks(self, n: int = 200) -> tuple[float, float]:
        """The highest speed and acceleration over the transfer."""
        _, v, a = self.derivatives(np.linspace(0.0, self.end_time, n))
        return float(np.linalg.norm(v, axis=1).max()), float(np.linalg.norm(a, axis=1).max())


def plan_transfer(
    p0, v0, a0, path: Path3D, clock: str, dt: float, psi0: float | None = None,
    speed: float = TRANSFER_SPEED_M_S, accel: float = TRANSFER_ACCEL_M_S2,
    reach: float = REACH_M,
) -> tuple[TransferPath | None, float]:  # fmt: skip
    """How a requested ``path`` is joined from the target at ``p0`` (velocity ``v0``,
    acceleration ``a0``: the transfer continues the target's motion): (None, 0)
    when its start is within ``reach`` (joined at once), else the shortest transfer of
    a whole number of samples ``dt`` within ``speed`` and ``accel`` (or ``ENDS_MARGIN``
    times the larger of its two ends' speeds and accelerations), and the path's time at
    its end: 0 for ``clock`` "joined"; for "receipt" the time the transfer took (it goes
    to where the path has got to by then).
    PathError for an unknown clock, or when no transfer reaches the path before it ends
    (or within ``MAX_TRANSFER_S``)."""
    if clock not in CLOCKS:
        raise PathError(f"path request: clock must be one of {', '.join(CLOCKS)}, got {clock!r}")
    p0, v0, a0 = (np.asarray(v, dtype=float)[:3] for v in (p0, v0, a0))
    start = path.position(0.0)[0]
    d = float(np.linalg.norm(start - p0))
    if d <= reach:
        return None, 0.0
    # from the target's acceleration; where no transfer keeps to the bounds from it (its
    # bulge grows with the transfer's length: a long one from a turning target), from 0
    for a_start in (a0, np.zeros(3)) if np.any(a0) else (a0,):
        tr = _shortest(p0, v0, a_start, path, clock, dt, psi0, speed, accel, d)
        if tr is not None:
            return tr
    last = MAX_TRANSFER_S if clock == "joined" else min(MAX_TRANSFER_S, path.end_time)
    where = "before the path ends" if last < MAX_TRANSFER_S else f"in {MAX_TRANSFER_S:g} s"
    raise PathError(
        f"no transfer within {speed:g} m/s and {accel:g} m/s^2 reaches the path, whose start "
        f"is {d:.2f} m away, {where} (clock {clock})"
    )


def _shortest(p0, v0, a0, path, clock, dt, psi0, speed, accel, d):
    """``plan_transfer``'s search from acceleration ``a0``: (transfer, the path's time at
    its end), or None when none keeps to the bounds."""
    n = max(1, math.ceil(MIN_TRANSFER_S / dt))
    if clock == "joined":  # rest to rest a quintic peaks at 1.875 d / T and 5.77 d / T^2
        n = max(n, math.floor(0.8 * max(1.875 * d / speed, math.sqrt(5.77 * d / accel)) / dt))
    last = MAX_TRANSFER_S if clock == "joined" else min(MAX_TRANSFER_S, path.end_time)
    while n * dt <= last + 1e-9:
        t_path = 0.0 if clock == "joined" else n * dt
        pos, vel, acc = (v[0] for v in path.derivatives(np.array([t_path])))
        tr = TransferPath(p0, v0, a0, pos, vel, acc, n * dt, psi0)
        v_peak, a_peak = tr.peaks()
        top = max(speed, ENDS_MARGIN * float(max(np.linalg.norm(v0), np.linalg.norm(vel))))
        a_top = max(accel, ENDS_MARGIN * float(max(np.linalg.norm(a0), np.linalg.norm(acc))))
        if v_peak <= top * (1 + 1e-6) and a_peak <= a_top * (1 + 1e-6):
            return tr, t_path
        n += 1 if clock == "receipt" else max(1, n // 50)
    return None
