"""Everything a run needs of its reference, on the run's sample grid t_k = k dt.

* the user's reference (``eta_ref``, ``nu_ref``: the level kinematic reference of the path),
  published unchanged in every ``state`` message and used to measure tracking;
* the *target* the controllers track (``x_target`` (12), ``u_target`` (5)): the feasible
  trajectory optimisation (default) or the kinematic reference itself (the paper's), with
  the horizon window for step k published on the ``reference`` topic.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.model.dynamics import actuated, inverse_dynamics
from common.model.params import RobotParams
from common.reference.feasible import FeasibleSettings, solve_feasible_reference
from common.reference.path import Path3D, check_path, kinematic_reference


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "transformer-dmpc"


def code_cache_dir(configured: str | Path | None = None) -> Path:
    """Where built solver code is kept between runs (the controllers' compiled C, the
    planner's built window solver): ``configured`` (``--cache-dir``), else
    $DMPC_JIT_CACHE, else the user cache."""
    if configured:
        return Path(configured)
    env = os.environ.get("DMPC_JIT_CACHE")
    return Path(env) if env else default_cache_dir() / "jit"


@dataclass
class RunReference:
    t: np.ndarray  #: (K + N + 1,) sample times, s
    eta_ref: np.ndarray  #: (K + N + 1, 6) the user's reference pose
    nu_ref: np.ndarray  #: (K + N + 1, 6) the user's reference body velocity
    x_target: np.ndarray  #: (K + N + 1, 12) what the controllers track
    u_target: np.ndarray  #: (K + N, 5) the target's inputs
    steps: int  #: K, samples in the run
    horizon: int  #: N
    target: str

    def window(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(x_target[k : k+N+1], u_target[k : k+N])."""
        N = self.horizon
        return self.x_target[k : k + N + 1], self.u_target[k : k + N]


def build_run_reference(
    params: RobotParams,
    path: Path3D,
    x0,
    dt: float,
    duration: float,
    horizon: int,
    target: str = "feasible",
    cache_dir: str | Path | None = None,
    feasible: FeasibleSettings = FeasibleSettings(),
    windowed: bool = True,
) -> RunReference:
    """Validate the path against the run and build the reference arrays. The feasible
    target is planned window by window as the planner process does
    (``common.reference.windows``); ``windowed=False``: one optimisation of the whole run
    (``common.reference.feasible``, cached in ``cache_dir``), the windows' yardstick."""
    check_path(path, np.asarray(x0)[:3], duration)
    steps = int(round(duration / dt))
    n = steps + horizon
    t = np.arange(n + 1) * dt
    # past the path's end (only inside the last horizon) the path is held at its end point
    eta, nu = kinematic_reference(path, t)
    if target == "kinematic":
        nu_dot = np.gradient(nu, dt, axis=0)
        x_target = np.hstack([eta, nu])
        u_target = np.array(
            [actuated(inverse_dynamics(params, eta[k], nu[k], nu_dot[k])) for k in range(n)]
        )
        u_target = np.clip(u_target, -np.asarray(params.tau_max), np.asarray(params.tau_max))
    elif target == "feasible" and not windowed:
        fr = solve_feasible_reference(params, path, x0, dt, n, feasible, cache_dir=cache_dir)
        x_target, u_target = fr.x, fr.u
    elif target == "feasible":  # as the planner process plans it, window by window
        x_target, u_target, *_ = planned_target(params, path, x0, dt, n, horizon, target)
    else:
        raise ValueError(f"unknown target {target!r}")
    return RunReference(t, eta, nu, x_target, u_target, steps, horizon, target)


def planned_target(
    params: RobotParams, path: Path3D, x0, dt: float, samples: int, reach: int, target: str,
    requests: tuple = (),
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list]:  # fmt: skip
    """The target of a whole run as the planner process gives it, window after window:
    states (samples+1, 12), inputs (samples, 5), the user's reference (eta, nu) on the same
    samples, and the windows. ``requests``: (step, path, reach) of paths requested during
    the run, in order, each followed from its step on as ``launch.py goto`` asks the
    planner to (its clock from the join; a transfer when its start is more than ``reach``
    from the target). No wall-time limit: the same target however busy the machine."""
    from common.model.dynamics import NU, NX
    from common.reference.windows import Planner

    planner = Planner(params, path, dt, reach, target=target)
    windows = [planner.first(x0)]
    pending = list(requests)
    while windows[-1].k0 + planner.commit < samples:
        if pending and pending[0][0] < windows[-1].k0 + planner.commit:
            k0, new, reach = pending.pop(0)
            windows.append(planner.new_path(k0, new, reach=reach)[0])
            continue
        windows.append(planner.ahead())
    x, u = np.zeros((samples + 1, NX)), np.zeros((samples, NU))
    eta, nu = np.zeros((samples + 1, 6)), np.zeros((samples + 1, 6))
    for w in windows:  # each from its start, the next overriding its look-ahead
        m = min(len(w.x), samples + 1 - w.k0)
        x[w.k0 : w.k0 + m], eta[w.k0 : w.k0 + m], nu[w.k0 : w.k0 + m] = (
            w.x[:m], w.eta_ref[:m], w.nu_ref[:m],
        )  # fmt: skip
        mu = min(len(w.u), samples - w.k0)
        u[w.k0 : w.k0 + mu] = w.u[:mu]
    return x, u, eta, nu, windows
