"""A dynamically feasible reference: an offline trajectory optimisation of the whole run.

The paper's kinematic reference asks for zero side-slip and level attitude, which this
underactuated robot cannot do on the helix. Here we solve, once
before the run, the optimal control problem

    min  sum_k  w_pos |p_k - rho(t_k)|^2 + w_att (phi_k^2 + theta_k^2)
               + w_du |u_k - u_{k-1}|^2 + w_u |u_k|^2
    s.t. x_{k+1} = F(x_k, u_k)  (the controllers' own RK4 model),  x_0 = initial state,
         |u_k| <= margin * tau_max,  |phi_k|, |theta_k| <= attitude_max

by direct multiple shooting and IPOPT. Its states and inputs are then one trajectory that
every subsystem can agree on. Position is measured against the user's path, not this.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from common.model import dynamics
from common.model.dynamics import NU, NX, dynamics_function
from common.model.params import RobotParams
from common.reference.path import Path3D, kinematic_reference


@dataclass(frozen=True)
class FeasibleSettings:
    """Weights and bounds of the offline trajectory optimisation."""

    w_pos: float = 1e4  #: weight on position error, 1/m^2
    w_att: float = 1.0  #: weight on roll and pitch, 1/rad^2
    w_du: float = 1.0  #: weight on input increments (smooths the start-up), 1/N^2
    w_u: float = 1e-4  #: weight on inputs, 1/N^2
    margin: float = 0.85  #: fraction of the generalised-force limits the reference may use
    attitude_max: float = 1.2  #: bound on |phi|, |theta|, rad (model: < pi/2; plant stops at 1.45)
    ramp_s: float = 5.0  #: the position weight ramps in quadratically over this time, s


@dataclass
class FeasibleReference:
    """States x (K+1, 12) and inputs u (K, 5) on the grid t_k = k dt."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    solve_s: float
    status: str


def _cache_file(
    params: RobotParams, pos_ref, x0, dt: float, settings: FeasibleSettings, cache_dir
) -> Path:
    """Where the answer for these inputs is cached: the key covers the inputs, the code
    that computes the answer (the model and this file) and the CasADi that solves it
    (IPOPT with it), so a change to any of them misses."""
    code = b"".join(Path(f).read_bytes() for f in (dynamics.__file__, __file__))
    code += ca.__version__.encode()
    blob = (
        json.dumps(
            [
                repr(params),
                asdict(settings),
                np.round(pos_ref, 12).tolist(),
                list(map(float, x0)),
                dt,
            ],
        ).encode()
        + hashlib.sha256(code).digest()
    )
    return Path(cache_dir) / f"feasible-{hashlib.sha256(blob).hexdigest()[:20]}.npz"


def _collocation_problem(
    params: RobotParams,
    path: Path3D,
    t: np.ndarray,
    pos_ref: np.ndarray,
    dt: float,
    steps: int,
    settings: FeasibleSettings,
):
    """The NLP's decision vector z = (X, Xm, U), its cost and its equality constraints g.

    Hermite-Simpson collocation with the input held over each sample: fourth order like
    the controllers' RK4, and its Hessian is that of f alone (an RK4 shooting Hessian is
    ~50x larger and made this solve take minutes)."""
    f = dynamics_function(params)
    X = ca.MX.sym("X", NX, steps + 1)
    Xm = ca.MX.sym("Xm", NX, steps)
    U = ca.MX.sym("U", NU, steps)
    fmap = f.map(steps, "serial")
    tau = ca.vertcat(U[0, :], ca.MX.zeros(1, steps), U[1:, :])
    f0 = fmap(X[:, :-1], tau)
    f1 = fmap(X[:, 1:], tau)
    fm = fmap(Xm, tau)
    g_mid = Xm - (X[:, :-1] + X[:, 1:]) / 2 - dt / 8 * (f0 - f1)
    g_end = X[:, 1:] - X[:, :-1] - dt / 6 * (f0 + 4 * fm + f1)
    # track the path only where it exists, with the weight ramped in over the start-up
    # transient (the robot starts at rest, the path does not)
    valid = (t <= path.end_time + 1e-9) * np.minimum(1.0, t / settings.ramp_s) ** 2
    P = ca.DM(pos_ref.T)
    W = ca.DM(valid).T
    e = X[0:3, :] - P
    cost = settings.w_pos * ca.sum2(W * ca.sum1(e**2))
    cost += settings.w_att * ca.sumsqr(X[3:5, :])
    cost += settings.w_du * ca.sumsqr(U[:, 1:] - U[:, :-1]) + settings.w_u * ca.sumsqr(U)
    g = ca.veccat(g_mid, g_end)
    z = ca.veccat(X, Xm, U)
    return z, cost, g


def _bounds(
    params: RobotParams, x0, steps: int, settings: FeasibleSettings
) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds on z: x_0 fixed, roll and pitch bounded at the knots and the
    midpoints, the inputs within margin * tau_max."""
    umax = settings.margin * np.asarray(params.tau_max)
    xlb = np.full((NX, steps + 1), -np.inf)
    xub = np.full((NX, steps + 1), np.inf)
    xlb[3:5, :], xub[3:5, :] = -settings.attitude_max, settings.attitude_max
    xlb[:, 0] = xub[:, 0] = np.asarray(x0, dtype=float)
    mlb = np.full((NX, steps), -np.inf)
    mub = np.full((NX, steps), np.inf)
    mlb[3:5, :], mub[3:5, :] = -settings.attitude_max, settings.attitude_max
    lbz = np.concatenate([xlb.ravel(order="F"), mlb.ravel(order="F"), np.tile(-umax, steps)])
    ubz = np.concatenate([xub.ravel(order="F"), mub.ravel(order="F"), np.tile(umax, steps)])
    return lbz, ubz


def _initial_guess(path: Path3D, t: np.ndarray, x0, steps: int) -> np.ndarray:
    """z's starting point: the level kinematic reference, heading continuous from x0, and
    zero inputs."""
    eta_k, nu_k = kinematic_reference(path, t)
    x_guess = np.hstack([eta_k, nu_k])
    x_guess[0] = np.asarray(x0, dtype=float)
    xm_guess = (x_guess[:-1] + x_guess[1:]) / 2
    return np.concatenate([x_guess.ravel(), xm_guess.ravel(), np.zeros(NU * steps)])


def _ipopt_solver(z, cost, g):
    """IPOPT on the NLP, quiet, with the options this problem is solved with."""
    return ca.nlpsol(
        "feasible",
        "ipopt",
        {"x": z, "f": cost, "g": g},
        {
            "expand": True,
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": 500,
            "ipopt.mu_strategy": "adaptive",
        },
    )


def solve_feasible_reference(
    params: RobotParams,
    path: Path3D,
    x0,
    dt: float,
    steps: int,
    settings: FeasibleSettings = FeasibleSettings(),
    cache_dir: str | Path | None = None,
) -> FeasibleReference:
    """Trajectory optimisation over ``steps`` samples of ``dt`` starting from state x0."""
    t = np.arange(steps + 1) * dt
    pos_ref = path.derivatives(t)[0]
    key = None
    if cache_dir is not None:
        key = _cache_file(params, pos_ref, x0, dt, settings, cache_dir)
        cached = _read_cache(key, steps)
        if cached is not None:
            return FeasibleReference(t, *cached, 0.0, "cached")
    z, cost, g = _collocation_problem(params, path, t, pos_ref, dt, steps, settings)
    lbz, ubz = _bounds(params, x0, steps, settings)
    z0 = _initial_guess(path, t, x0, steps)
    solver = _ipopt_solver(z, cost, g)
    t0 = time.perf_counter()
    sol = solver(x0=z0, lbx=lbz, ubx=ubz, lbg=0, ubg=0)
    elapsed = time.perf_counter() - t0
    status = solver.stats()["return_status"]
    zs = np.asarray(sol["x"]).ravel()
    nxs = NX * (steps + 1)
    xs = zs[:nxs].reshape(steps + 1, NX)
    us = zs[nxs + NX * steps :].reshape(steps, NU)
    if not solver.stats()["success"]:
        raise RuntimeError(f"feasible reference optimisation failed: {status}")
    if key is not None and status == "Solve_Succeeded":  # never an "acceptable" answer
        _write_cache(key, xs, us)
    return FeasibleReference(t, xs, us, elapsed, status)


def _read_cache(key: Path, steps: int):
    """The cached (x, u) of ``key``, or None if there is none or it is not whole (a file
    cut short, or of another shape, is a miss, not an error)."""
    try:
        with np.load(key) as data:
            xs, us = data["x"], data["u"]
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None
    if xs.shape != (steps + 1, NX) or us.shape != (steps, NU):
        return None
    return xs, us


def _write_cache(key: Path, xs, us) -> None:
    """Write the answer under a temporary name, then rename it into place: a reader never
    sees half a file, and two runs writing the same key at once both leave a whole one."""
    key.parent.mkdir(parents=True, exist_ok=True)
    part = key.with_name(f"{key.name}.{os.getpid()}.part")
    try:
        with open(part, "wb") as f:
            np.savez(f, x=xs, u=us)
        os.replace(part, key)
    finally:
        part.unlink(missing_ok=True)


def cached_nlpsol(name: str, nlp: dict, options: dict, cache_dir) -> ca.Function:
    """IPOPT on ``nlp`` (``ca.nlpsol``), kept in ``cache_dir`` (None: not kept) once
    built. Building the window's solver expands its graph and its exact Hessian (about
    3 s, the planner's start-up); loading it back takes a third of that. The file is
    named by a hash of the problem's own graph, the options and CasADi's version, so a
    changed problem is never loaded for the old one; a file that does not load is
    built again."""
    if cache_dir is None:
        return ca.nlpsol(name, "ipopt", nlp, options)
    graph = ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]]).serialize()
    blob = graph.encode() + repr(sorted(options.items())).encode() + ca.__version__.encode()
    path = Path(cache_dir) / f"{name}-{hashlib.sha256(blob).hexdigest()[:20]}.casadi"
    if path.is_file():
        try:
            return ca.Function.deserialize(path.read_text())
        except (OSError, RuntimeError, UnicodeDecodeError):
            pass  # built again below (and the file replaced)
    solver = ca.nlpsol(name, "ipopt", nlp, options)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        part = path.with_name(f".{path.name}.{os.getpid()}.part")
        part.write_text(solver.serialize())
        os.replace(part, path)  # whole or not at all: other processes may load it meanwhile
    except OSError:
        pass  # a cache that cannot be written costs the build next time, nothing else
    return solver


@dataclass
class Demand:
    """How much of the thrusters' force a path asks for, at its worst (``thrust_demand``)."""

    horizontal: float  #: ratio of the horizontal force needed to what the thrusters give
    t_horizontal: float  #: where (path time, s)
    vertical: float  #: the same for depth
    t_vertical: float

    @property
    def worst(self) -> float:
        return max(self.horizontal, self.vertical)

    def text(self) -> str:
        """One line: by how much the path asks for more than the robot can do."""
        if self.horizontal >= self.vertical:
            what, ratio, t = "horizontal", self.horizontal, self.t_horizontal
        else:
            what, ratio, t = "vertical", self.vertical, self.t_vertical
        return (
            f"the path asks for {ratio:.2f} times the {what} force the thrusters can give "
            f"within the planner's margin (at t = {t:.1f} s on the path): it cannot be flown "
            "there, the target leaves it"
        )


def thrust_demand(
    params: RobotParams, path: Path3D, t_end: float, dt: float = 0.1,
    settings: FeasibleSettings = FeasibleSettings(),
) -> Demand:  # fmt: skip
    """A necessary condition for flying ``path`` up to ``t_end``: the force its
    accelerations and the oil's drag take, against what the thrusters give within the
    planner's margin. Horizontally the robot is taken at its easiest (surge's added mass and
    damping, pushed by surge and by heave banked to the attitude bound); vertically, heave
    against drag, inertia and the net weight. A ratio above 1 cannot be flown; one below
    1 may still not be (the turn, the heading), which the planner's windows then show."""
    t = np.arange(0.0, min(t_end, path.end_time) + dt / 2, dt)
    _, vel, acc = path.derivatives(t)
    m = params.mass_diag
    lin, quad = np.asarray(params.linear_damping), np.asarray(params.quadratic_damping)
    tau = settings.margin * np.asarray(params.tau_max)
    vh = np.linalg.norm(vel[:, :2], axis=1)
    fh = m[0] * acc[:, :2] + ((lin[0] + quad[0] * vh) * vel[:, :2].T).T
    fh_max = math.hypot(tau[0], tau[1] * math.sin(settings.attitude_max))
    w = vel[:, 2]
    fv = m[2] * acc[:, 2] + (lin[2] + quad[2] * np.abs(w)) * w + (params.W - params.B)
    rh = np.linalg.norm(fh, axis=1) / fh_max
    rv = np.abs(fv) / tau[1]
    ih, iv = int(np.argmax(rh)), int(np.argmax(rv))
    return Demand(float(rh[ih]), float(t[ih]), float(rv[iv]), float(t[iv]))
