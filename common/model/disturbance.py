"""Disturbances on the robot: generalised forces (6, body frame) as functions of time, and a
uniform current of the oil."""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


def no_disturbance(t: float) -> np.ndarray:
    return np.zeros(6)


def paper_disturbance(t: float) -> np.ndarray:
    """Section 5.3: w(t) = [5 sin t, 5 cos t, 5 sin t] N, taken as body-frame forces on
    surge, sway and heave (the paper does not say which frame)."""
    return np.array([5 * math.sin(t), 5 * math.cos(t), 5 * math.sin(t), 0.0, 0.0, 0.0])


DISTURBANCES = {"none": no_disturbance, "paper": paper_disturbance}


#: the header of a disturbance CSV: time, then the body-frame generalised force
CSV_HEADER = ("t", "X", "Y", "Z", "K", "M", "N")


@dataclass(frozen=True)
class Disturbance:
    """What the environment does to the robot: a body-frame generalised force of time
    (``force(t)``, 6: N, N m) and a uniform world-frame current (``current``, 3: m/s NED),
    which acts through the velocity relative to the oil (Fossen's irrotational current)."""

    spec: str
    force: Callable[[float], np.ndarray] = no_disturbance
    current: tuple = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class DisturbanceEstimate:
    """What an estimator knows of the disturbance, as the controllers predict with it: a
    generalised force (6, body frame, N and N m: the disturbance and the model's error
    together) and its rate of change (6, per second)."""

    force: np.ndarray
    rate: np.ndarray

    SIZE = 12  #: the length of ``vector()``

    def vector(self) -> np.ndarray:
        return np.concatenate([self.force, self.rate]).astype(float)

    @classmethod
    def of(cls, force=None, rate=None) -> DisturbanceEstimate:
        """An estimate from optional parts (None: zero)."""

        def vec(v):
            return np.zeros(6) if v is None else np.asarray(v, dtype=float).ravel()

        return cls(vec(force), vec(rate))

    @classmethod
    def from_state(cls, state: dict) -> DisturbanceEstimate | None:
        """The estimate a state message carries (its ``d_hat`` and ``d_rate``); None if it
        carries none (the truth, with no estimator)."""
        if state.get("d_hat") is None:
            return None
        return cls.of(state["d_hat"], state.get("d_rate"))


def make_disturbance(spec: str | None) -> Disturbance:
    """The disturbance of ``--disturbance``: ``none``, ``paper``, ``current:VX,VY,VZ`` (m/s,
    world frame) or a CSV file with header t,X,Y,Z,K,M,N (s; body-frame N and N m),
    linearly interpolated and held before its first and after its last row. A bad spec or
    file is a one-line ValueError."""
    spec = spec or "none"
    if spec in DISTURBANCES:
        return Disturbance(spec, DISTURBANCES[spec])
    if spec.startswith("current:"):
        return Disturbance(spec, current=_current(spec))
    if spec.lower().endswith(".csv"):
        return Disturbance(spec, _csv_force(spec))
    raise ValueError(
        f"--disturbance: expected none, paper, current:VX,VY,VZ or a .csv file, got {spec!r}"
    )


def check_disturbance(spec: str) -> str:
    """``spec`` if it is a valid disturbance (for the command line)."""
    make_disturbance(spec)
    return spec


def _current(spec: str) -> tuple:
    parts = spec[len("current:") :].split(",")
    try:
        v = tuple(float(x) for x in parts)
    except ValueError:
        v = ()
    if len(v) != 3 or not all(math.isfinite(x) for x in v) or max(map(abs, v)) > 10:
        raise ValueError(f"--disturbance: expected current:VX,VY,VZ (m/s, |v| <= 10), got {spec!r}")
    return v


def _csv_force(path: str):
    where = f"--disturbance {path}"
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise ValueError(f"{where}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{where}: cannot read it ({exc})") from None
    if not rows or tuple(h.strip() for h in rows[0]) != CSV_HEADER:
        raise ValueError(f"{where}: the header must be {','.join(CSV_HEADER)}")
    try:
        data = np.array([[float(x) for x in r] for r in rows[1:] if r], dtype=float)
    except ValueError:
        raise ValueError(f"{where}: every value must be a number") from None
    if data.ndim != 2 or data.shape[0] < 1 or data.shape[1] != len(CSV_HEADER):
        raise ValueError(f"{where}: expected at least one row of {len(CSV_HEADER)} numbers")
    if not np.all(np.isfinite(data)) or np.any(np.abs(data[:, 1:]) > 1e4):
        raise ValueError(f"{where}: values must be finite, forces within 1e4")
    t = data[:, 0]
    if t[0] < 0 or np.any(np.diff(t) <= 0):
        raise ValueError(f"{where}: t must start at 0 or later and strictly increase")

    def force(time: float) -> np.ndarray:
        return np.array([np.interp(time, t, data[:, j]) for j in range(1, 7)])

    return force
