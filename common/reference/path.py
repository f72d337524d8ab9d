"""Reference paths and the paper's kinematic (level) reference derived from them.

A *path* gives the NED position rho(t) (m) and its first two time derivatives. From it the
kinematic reference of the paper's Section 3 is derived, in its consistent "level" form:
phi_R = theta_R = 0, psi_R = atan2(y_dot, x_dot) unwrapped in time,
u_R = |horizontal velocity|, v_R = 0, w_R = z_dot, p_R = q_R = 0, r_R = psi_R_dot. That
reference satisfies eta_dot = J(eta) nu exactly but is not dynamically feasible (the robot
has no sway thruster); see ``common.reference.feasible`` for a feasible one.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: a path may start at most this far from the robot's initial position, m
START_TOLERANCE_M = 0.05
#: minimum sampling rate of a CSV path, Hz
MIN_RATE_HZ = 10.0
#: horizontal speed below which the heading is held (undefined direction), m/s
HEADING_SPEED_EPS = 1e-6


class PathError(ValueError):
    """A reference that cannot be used; the message is a one-line explanation."""


class Path3D:
    """A smooth NED path. Subclasses implement ``derivatives``."""

    #: last time the path is defined, s (inf if unbounded)
    end_time: float = math.inf
    name: str = "path"
    #: the heading held while the path does not move horizontally (None: its first)
    psi0: float | None = None

    def derivatives(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration at times t (arrays of shape (len(t), 3))."""
        raise NotImplementedError

    def position(self, t) -> np.ndarray:
        return self.derivatives(np.atleast_1d(np.asarray(t, dtype=float)))[0]


@dataclass
class HelixPath(Path3D):
    """The paper's helix x = a cos(w t), y = a sin(w t), z = c t (NED: z = c t descends)."""

    radius: float = 0.5  #: m
    omega: float = 0.5  #: rad/s
    descent_rate: float = 0.1  #: m/s, positive down
    name: str = "helix"

    def derivatives(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        a, w, c = self.radius, self.omega, self.descent_rate
        cw, sw = np.cos(w * t), np.sin(w * t)
        pos = np.stack([a * cw, a * sw, c * t], axis=1)
        vel = np.stack([-a * w * sw, a * w * cw, np.full_like(t, c)], axis=1)
        acc = np.stack([-a * w * w * cw, -a * w * w * sw, np.zeros_like(t)], axis=1)
        return pos, vel, acc


class SampledPath(Path3D):
    """A path of samples ``t`` (s, strictly increasing from 0, at least 10 Hz) and ``xyz``
    (m, NED), interpolated by a C2 cubic spline (``check_samples`` validates them)."""

    def __init__(self, t, xyz, name: str = "samples"):
        from scipy.interpolate import CubicSpline

        self.name = name
        t, xyz = np.asarray(t, dtype=float), np.asarray(xyz, dtype=float)
        self._spline = CubicSpline(t, xyz, axis=0, bc_type="not-a-knot")
        self.start_time = float(t[0])
        self.end_time = float(t[-1])

    def derivatives(self, t):
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), self.start_time, self.end_time)
        s = self._spline
        return s(t), s(t, 1), s(t, 2)


class CsvPath(SampledPath):
    """A path read from a CSV file with header ``t,x,y,z`` (s, m, NED) (``read_path_csv``)."""

    def __init__(self, path: str | Path):
        super().__init__(*read_path_csv(path), name=str(path))


def waypoint_path(start, waypoints, speed: float, name: str = "waypoints") -> SampledPath:
    """Straight legs from ``start`` through ``waypoints`` (m, NED) at ``speed`` (m/s),
    sampled at 10 Hz along their length, then splined (the corners rounded, a little)."""
    pts = np.vstack([np.asarray(start, dtype=float)[None, :3], np.asarray(waypoints, float)])
    legs = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s_knots = np.concatenate([[0.0], np.cumsum(legs)])
    total = float(s_knots[-1])
    if not speed > 0 or total <= 0:
        raise PathError("waypoints: a positive speed and at least one waypoint away from the start")
    n = max(4, int(math.ceil(total / speed * MIN_RATE_HZ)) + 1)
    t = np.linspace(0.0, total / speed, n)
    xyz = np.stack([np.interp(t * speed, s_knots, pts[:, i]) for i in range(3)], axis=1)
    return SampledPath(t, xyz, name)


def check_samples(t, xyz, where: str) -> None:
    """Samples of a path: at least 4, times strictly increasing from 0, at least
    ``MIN_RATE_HZ``, finite. Raises PathError with a one-line reason naming ``where``."""
    t, xyz = np.asarray(t, dtype=float), np.asarray(xyz, dtype=float)
    if len(t) < 4:
        raise PathError(f"{where}: need at least 4 samples, got {len(t)}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(xyz))):
        raise PathError(f"{where}: non-finite value")
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise PathError(
            f"{where}: time is not strictly increasing (sample {int(np.argmax(dt <= 0)) + 2})"
        )
    if abs(t[0]) > 1e-9:
        raise PathError(f"{where}: time must start at 0, starts at {t[0]:g} s")
    if dt.max() > 1.0 / MIN_RATE_HZ + 1e-9:
        raise PathError(f"{where}: sampled below {MIN_RATE_HZ:g} Hz (largest step {dt.max():g} s)")


def read_path_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read and validate a ``t,x,y,z`` CSV. Raises PathError with a one-line reason."""
    p = Path(path)
    if not p.is_file():
        raise PathError(f"reference file not found: {p}")
    try:
        with p.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise PathError(f"cannot read reference file {p}: {exc}") from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise PathError(f"{p}: empty file, expected a header 't,x,y,z'")
    header = [c.strip().lower() for c in rows[0]]
    if header != ["t", "x", "y", "z"]:
        raise PathError(f"{p}: header must be 't,x,y,z', got '{','.join(rows[0])}'")
    data = []
    for lineno, row in enumerate(rows[1:], start=2):
        if len(row) != 4:
            raise PathError(f"{p}:{lineno}: expected 4 columns, got {len(row)}")
        try:
            vals = [float(c) for c in row]
        except ValueError:
            raise PathError(f"{p}:{lineno}: not a number in {row!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise PathError(f"{p}:{lineno}: non-finite value in {row!r}")
        data.append(vals)
    if len(data) < 4:
        raise PathError(f"{p}: need at least 4 samples, got {len(data)}")
    arr = np.asarray(data)
    t = arr[:, 0]
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0)) + 3
        raise PathError(f"{p}:{i}: time is not strictly increasing")
    if abs(t[0]) > 1e-9:
        raise PathError(f"{p}: time must start at 0, starts at {t[0]:g} s")
    if dt.max() > 1.0 / MIN_RATE_HZ + 1e-9:
        raise PathError(f"{p}: sampled below {MIN_RATE_HZ:g} Hz (largest step {dt.max():g} s)")
    return t, arr[:, 1:]


def check_path(path: Path3D, initial_position, duration: float) -> None:
    """Reject a path that starts away from the robot or ends before the run does."""
    start = path.position(0.0)[0]
    gap = float(np.linalg.norm(start - np.asarray(initial_position, dtype=float)))
    if gap > START_TOLERANCE_M:
        raise PathError(
            f"reference starts {gap:.3f} m from the robot's initial position "
            f"{tuple(float(v) for v in initial_position)} (tolerance {START_TOLERANCE_M} m)"
        )
    if path.end_time + 1e-9 < duration:
        raise PathError(
            f"reference ends at {path.end_time:g} s, before the run's duration {duration:g} s"
        )


def load_path(spec: str) -> Path3D:
    """``helix`` or the path of a CSV file."""
    if spec == "helix":
        return HelixPath()
    return CsvPath(spec)


def kinematic_reference(
    path: Path3D, t, psi0: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The level kinematic reference (eta_R, nu_R) at times t, shape (len(t), 6) each.

    The heading is continuous in time: atan2 is unwrapped along t, which must be sorted.
    Where the horizontal speed vanishes the heading is held (initially ``psi0``, else the
    first defined heading).
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    pos, vel, acc = path.derivatives(t)
    vh2 = vel[:, 0] ** 2 + vel[:, 1] ** 2
    moving = vh2 > HEADING_SPEED_EPS**2
    raw = np.arctan2(vel[:, 1], vel[:, 0])
    if not moving.all():
        first = raw[moving][0] if moving.any() else (psi0 or 0.0)
        hold = first if psi0 is None else psi0
        for i in range(len(t)):
            if not moving[i]:
                raw[i] = hold
            else:
                hold = raw[i]
    psi = np.unwrap(raw)
    r = np.where(
        moving, (vel[:, 0] * acc[:, 1] - vel[:, 1] * acc[:, 0]) / np.maximum(vh2, 1e-300), 0.0
    )
    zeros = np.zeros_like(t)
    eta = np.stack([pos[:, 0], pos[:, 1], pos[:, 2], zeros, zeros, psi], axis=1)
    nu = np.stack([np.sqrt(vh2), zeros, vel[:, 2], zeros, zeros, r], axis=1)
    return eta, nu
