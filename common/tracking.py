"""Tracking figures of a run's error over time: the whole run, and from when the robot
joined the path (the summary, the robustness study, the results command and the recorder's live
metrics share them).

The robot starts at rest; the target leaves from there and joins the path as fast as the
robot can, so the first seconds hold an error that says nothing of how well the robot
tracks once on the path. Both figures are given, each named: ``whole`` (every step) and
``joined`` (from ``joined_s``, the first time after which the error stays within
``JOIN_BOUND_M`` for the rest of the run).
"""

from __future__ import annotations

import numpy as np

#: the robot has joined the path once its error stays within this for the rest of the run,
#: m: a quarter of the start's 21 cm, above the 2-3 cm peaks of tracking under the paper's
#: force (so that "joined" marks the end of the start, not a disturbance's peak)
JOIN_BOUND_M = 0.05


def join_time(t, e, bound: float = JOIN_BOUND_M) -> float | None:
    """The first of the times ``t`` from which every error ``e`` (same length, m) is within
    ``bound``; None if the last one is not (the run never joined, or left again at its
    end). Not-a-number errors count as beyond the bound."""
    t, e = np.asarray(t, dtype=float), np.asarray(e, dtype=float)
    if t.shape != e.shape:
        raise ValueError(f"times {t.shape} and errors {e.shape} differ in shape")
    if t.size == 0:
        return None
    beyond = np.nonzero(~(e <= bound))[0]  # NaN is beyond
    if beyond.size == 0:
        return float(t[0])
    last = int(beyond[-1])
    return None if last == t.size - 1 else float(t[last + 1])


def stats(v) -> dict:
    """``rms_m``, ``max_m`` and ``mean_m`` of the errors ``v`` (m); None each when empty."""
    v = np.asarray(v, dtype=float)
    if v.size == 0:
        return {"rms_m": None, "max_m": None, "mean_m": None}
    return {
        "rms_m": float(np.sqrt(np.mean(v**2))),
        "max_m": float(v.max()),
        "mean_m": float(v.mean()),
    }


def error_windows(t, e, bound: float = JOIN_BOUND_M) -> dict:
    """``whole`` and ``joined`` (each ``rms_m``, ``max_m``, ``mean_m``; None when empty) of
    the errors ``e`` at times ``t``, ``joined_s`` (``join_time``) and ``join_bound_m``."""
    t, e = np.asarray(t, dtype=float), np.asarray(e, dtype=float)
    joined = join_time(t, e, bound)
    after = e[t >= joined - 1e-9] if joined is not None else e[:0]
    return {
        "whole": stats(e),
        "joined": stats(after),
        "joined_s": joined,
        "join_bound_m": bound,
    }
