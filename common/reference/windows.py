"""The controllers' target computed window by window (the planner process's core, and the
in-process loop's).

The feasible target (``common.reference.feasible``) is one trajectory optimisation of a
whole run, which grows with the mission and needs the whole path in advance. Here the same
optimal control problem (Hermite-Simpson collocation of the controllers' model, the path
tracked in position, roll and pitch bounded, inputs within a margin of their limits) is
solved over a *window* of ``solve`` samples and only its first ``commit`` samples are kept;
the next window starts where the kept part ends:

* its initial state is the previous window's state at that sample (the state is
  continuous by construction), and its first input is held near the previous window's
  last (the input-increment weight ties them; ``continuity`` measures both);
* the rest of the solved window (``solve - commit`` samples of look-ahead) is what lets a
  window end in a state from which the path can still be followed: a receding-horizon
  plan of the target itself.

One NLP of fixed size is built once (its path samples, weights, initial state and
previous input are parameters) and solved again for every window, warm-started from the
previous window's solution shifted, so a window costs the same at t = 10 s and t = 3590 s.

``Planner`` holds the run's path (``PathSegment``s: the path and the sample from which it
is followed, its weight ramped in from there) and makes the windows:

* ``ahead(k0)``: the window from sample k0, continuing the last one;
* ``replan(k0, x)``: a window from state x (where the robot is), not from the old target;
  with ``resume_s``, the path resumes from that time of it (``nearest_time``: where the
  robot stopped, for a robot that was held while the target ran on);
* ``new_path(k0, path)``: the rest of the run follows ``path``, joined from the target
  (by a transfer to its start, ``common.reference.transfer``, when that is out of reach).

A window's optimisation is bounded by IPOPT's iterations (``max_iter``) and by nothing
else unless it is given time limits (``cpu_s``, ``wall_s``): only the planner process of a
wall-clock run is, so that everywhere else (a lockstep run, the in-process loop, the tests)
the target is the same however busy the machine. There the work of a window is bounded by
the processor time it takes (``WINDOW_CPU_S``), which a busy machine does not shorten, and
its lateness by a wall-time cap twice that (``WINDOW_WALL_S``): a machine that gives the
planner half a core still gets the windows of an idle one, later.

A window whose solve does not succeed (IPOPT stops at an acceptable level, its iteration
cap or, on the wall clock, a time limit) is replaced by the best feasible
continuation: IPOPT's last iterate if the model flies it (defect below ``DEFECT_OK``,
states within ``SANE_STATE``), else the previous solution's inputs integrated from the
window's state, else (that runs away) a hover where the state is; ``Window.status`` says
which. A replan that ends neither solved nor on a feasible iterate is not made: the
target stays.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from common.model.dynamics import (
    NU,
    NX,
    actuated,
    discrete_dynamics,
    dynamics_function,
    inverse_dynamics,
    rotation_matrix,
)
from common.model.params import RobotParams
from common.reference.feasible import FeasibleSettings, cached_nlpsol
from common.reference.path import Path3D, kinematic_reference
from common.reference.transfer import REACH_M, plan_transfer

#: samples kept of each window (10 s at 0.1 s)
COMMIT = 100
#: samples solved of each window: the kept ones and a look-ahead of 6 s
SOLVE = 160
#: the most processor time one window's optimisation may take in a wall-clock run, s: the
#: work a window is allowed, the same on a busy machine as on an idle one (a window takes
#: 0.5-0.9 s here, a replan or a join 1-3.5 s; one IPOPT cannot finish falls back: see
#: ``Planner._fallback``). Only the realtime planner process passes it: by default a window
#: has no time limit, only its iterations
WINDOW_CPU_S = 4.0
#: the most wall time one window's optimisation may take in a wall-clock run, s: a window
#: is due 10 s ahead, and a machine that gives the planner half a core (a CPU hog beside
#: the run's own load, measured) still finishes one within it
WINDOW_WALL_S = 2 * WINDOW_CPU_S
#: how long a lockstep window may take at most (no wall limit: 500 iterations), s: the
#: planner's allowance for its loop to be silent during one, and how long a lockstep plant
#: waits for a window before it fails the run (or drops one announced); a bound for a
#: machine many times slower and busier than this one (a window takes 0.4 s here, a
#: replan up to 3.5 s), not a limit a load reaches
LOCKSTEP_WINDOW_S = 120.0
#: the largest body velocities a window may ask for [u, v, w] m/s and [p, q, r] rad/s:
#: well beyond the helix's (0.27 m/s, 0.5 rad/s) and what the thrusters reach
SPEED_MAX = (1.5, 1.5, 1.5, 3.0, 3.0, 3.0)
#: samples kept of a window that did not succeed (1 s): the next one tries again from there
FALLBACK_KEEP = 10
#: a replan that did not succeed leaves its last iterate as the next replan's warm start
#: while it is at most this old, samples (5 s): IPOPT's work is continued, not redone
UNFINISHED_AGE = 50
#: how fast the attitude bound closes in on a window that starts beyond it, rad/s
ATTITUDE_RECOVERY = 0.5
#: a window's states beyond these are not a target (roll and pitch: the plant's model ends
#: at 1.45 rad; speeds: far beyond what the thrusters reach): the hover fallback replaces it
SANE_STATE = (1e4, 1e4, 1e4, 1.4, 1.4, 1e4, 5.0, 5.0, 5.0, 10.0, 10.0, 10.0)
#: a model defect (largest collocation residual) below which a window IPOPT did not
#: declare solved is still taken as feasible, state units
DEFECT_OK = 1e-6


@dataclass
class PathSegment:
    """The path followed from sample ``from_k`` on; its weight ramps in over the feasible
    settings' ``ramp_s`` from there (the join from wherever the target was)."""

    path: Path3D
    from_k: int
    #: the time on the path at sample from_k, s (0 for a path given with the run; a
    #: requested path starts at its receipt)
    path_t0: float = 0.0
    #: False: it continues the segment before (a transfer's end), its weight 1 at once
    ramp: bool = True
    #: its end point is held once it ends (a requested path; the run's own lasts the run)
    hold_end: bool = False

    def path_time(self, k, dt: float):
        return self.path_t0 + (np.asarray(k, dtype=float) - self.from_k) * dt


@dataclass
class Window:
    """A piece of the target: states x (n+1, 12) and inputs u (n, 5) on samples k0..k0+n,
    the user's reference (eta_ref, nu_ref: (n+1, 6)) on the same samples."""

    k0: int
    x: np.ndarray
    u: np.ndarray
    eta_ref: np.ndarray
    nu_ref: np.ndarray
    status: str  #: the solver's status, or "fallback(...)" for a continuation
    reason: str  #: start, ahead, replan or path
    solve_s: float
    index: int = 0  #: the window's number in the run (0, 1, ...)
    extra: dict = field(default_factory=dict)

    @property
    def end(self) -> int:
        """The last sample it covers."""
        return self.k0 + len(self.u)

    @property
    def ok(self) -> bool:
        return not self.status.startswith("fallback")

    def deviation(self) -> np.ndarray:
        """The target's distance from the user's path at each of its samples, m."""
        return np.linalg.norm(self.x[:, :3] - self.eta_ref[:, :3], axis=1)


class WindowProblem:
    """The windowed trajectory optimisation, built once: ``solve(x0, u_prev, pos, w, guess)``.
    Bounded by ``max_iter`` IPOPT iterations; ``cpu_s`` and ``wall_s`` add limits on the
    processor time (the process's) and the wall time it takes (None, the default: none,
    so the same answer however busy the machine)."""

    def __init__(
        self, params: RobotParams, dt: float, steps: int, settings: FeasibleSettings,
        max_iter: int = 500, wall_s: float | None = None, cache_dir=None,
        cpu_s: float | None = None,
    ):  # fmt: skip
        self.params, self.dt, self.steps, self.settings = params, dt, steps, settings
        self.wall_s = wall_s  #: IPOPT's wall-time limit of a window (None: none)
        self.cpu_s = cpu_s  #: its processor-time limit (None: none)
        n = steps
        f = dynamics_function(params)
        X = ca.MX.sym("X", NX, n + 1)
        Xm = ca.MX.sym("Xm", NX, n)
        U = ca.MX.sym("U", NU, n)
        P = ca.MX.sym("P", 3, n + 1)  # the path's positions
        W = ca.MX.sym("W", 1, n + 1)  # the position weight of each sample (0..1)
        u_prev = ca.MX.sym("u_prev", NU)  # the input before the window
        w_prev = ca.MX.sym("w_prev")  # 1: tie the first input to u_prev, 0: free
        fmap = f.map(n, "serial")
        tau = ca.vertcat(U[0, :], ca.MX.zeros(1, n), U[1:, :])
        f0, f1, fm = fmap(X[:, :-1], tau), fmap(X[:, 1:], tau), fmap(Xm, tau)
        g_mid = Xm - (X[:, :-1] + X[:, 1:]) / 2 - dt / 8 * (f0 - f1)
        g_end = X[:, 1:] - X[:, :-1] - dt / 6 * (f0 + 4 * fm + f1)
        s = settings
        cost = s.w_pos * ca.sum2(W * ca.sum1((X[0:3, :] - P) ** 2))
        cost += s.w_att * ca.sumsqr(X[3:5, :])
        cost += s.w_du * ca.sumsqr(U[:, 1:] - U[:, :-1]) + s.w_u * ca.sumsqr(U)
        cost += w_prev * s.w_du * ca.sumsqr(U[:, 0] - u_prev)
        self._g = ca.Function("defect", [ca.veccat(X, Xm, U)], [ca.veccat(g_mid, g_end)])
        nlp = {
            "x": ca.veccat(X, Xm, U),
            "p": ca.veccat(P, W, u_prev, w_prev),
            "f": cost,
            "g": ca.veccat(g_mid, g_end),
        }
        options = {
            "expand": True,
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": max_iter,
            "ipopt.mu_strategy": "adaptive",
            # the realtime planner's budget and deadline; None: iterations only, the same
            # answer however busy the machine (lockstep, the in-process loop, tests)
            **({"ipopt.max_wall_time": wall_s} if wall_s is not None else {}),
            **({"ipopt.max_cpu_time": cpu_s} if cpu_s is not None else {}),
        }
        self.solver = cached_nlpsol("window", nlp, options, cache_dir)
        umax = s.margin * np.asarray(params.tau_max)
        xlb = np.full((NX, n + 1), -np.inf)
        xlb[3:5, :] = -s.attitude_max
        mlb = np.full((NX, n), -np.inf)
        mlb[3:5, :] = -s.attitude_max
        self._lb = (xlb, mlb, np.tile(-umax, n))
        self.umax = umax

    def bounds(self, x0) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on z from x0: the state x0 at the first knot; roll and pitch within the
        attitude bound, or, from a state beyond it (a replan from a banked robot), within
        a bound that closes in on it at ``ATTITUDE_RECOVERY`` rad/s."""
        xlb, mlb, ulb = self._lb
        xlb, mlb = xlb.copy(), mlb.copy()
        x0 = np.asarray(x0, dtype=float)
        n = self.steps
        for j in (3, 4):
            excess = abs(x0[j]) - self.settings.attitude_max
            if excess > 0:
                knots = np.maximum(0.0, excess - ATTITUDE_RECOVERY * self.dt * np.arange(n + 1))
                mids = np.maximum(0.0, excess - ATTITUDE_RECOVERY * self.dt * (np.arange(n) + 0.5))
                xlb[j, :] -= knots
                mlb[j, :] -= mids
        # speeds and rates within what the robot reaches (or x0's, when beyond): a window
        # that collocates a fast oscillation (a spurious optimum of the discretisation,
        # found from a poor start) is ruled out
        reach = np.maximum(np.asarray(SPEED_MAX), np.abs(x0[6:]))
        xlb[6:, :] = np.maximum(xlb[6:, :], -reach[:, None])
        mlb[6:, :] = np.maximum(mlb[6:, :], -reach[:, None])
        xub = -xlb
        xlb[:, 0] = xub[:, 0] = x0
        lbz = np.concatenate([xlb.ravel(order="F"), mlb.ravel(order="F"), ulb])
        ubz = np.concatenate([xub.ravel(order="F"), -mlb.ravel(order="F"), -ulb])
        return lbz, ubz

    def pack(self, X, U) -> np.ndarray:
        """z of states X (n+1, 12) and inputs U (n, 5) (midpoints: the knots' means)."""
        Xm = (X[:-1] + X[1:]) / 2
        return np.concatenate([X.ravel(), Xm.ravel(), U.ravel()])

    def unpack(self, z) -> tuple[np.ndarray, np.ndarray]:
        n = self.steps
        z = np.asarray(z, dtype=float).ravel()
        X = z[: NX * (n + 1)].reshape(n + 1, NX)
        U = z[NX * (n + 1) + NX * n :].reshape(n, NU)
        return X, U

    def defect(self, z) -> float:
        return float(np.max(np.abs(np.asarray(self._g(z)))))

    def solve(self, x0, u_prev, pos, weight, guess: np.ndarray):
        """(X, U, status, defect) from x0; ``u_prev`` None leaves the first input free."""
        n = self.steps
        tie = 0.0 if u_prev is None else 1.0
        up = np.zeros(NU) if u_prev is None else np.asarray(u_prev, dtype=float)
        p = np.concatenate([np.asarray(pos, float).T.ravel(order="F"), weight, up, [tie]])
        lbz, ubz = self.bounds(x0)
        guess = np.clip(guess, lbz, ubz)
        sol = self.solver(x0=guess, p=p, lbx=lbz, ubx=ubz, lbg=0, ubg=0)
        status = self.solver.stats()["return_status"]
        z = np.asarray(sol["x"]).ravel()
        if not np.all(np.isfinite(z)):
            return None, None, status, math.inf
        X, U = self.unpack(z)
        assert X.shape == (n + 1, NX)
        return X, U, status, self.defect(z)


class Planner:
    """The run's target, window by window (see the module's text). Each window's
    optimisation takes at most ``max_iter`` iterations and, only if ``cpu_s`` or ``wall_s``
    is given (the realtime planner process), that much processor or wall time.
    ``cache_dir``: where its built solver is kept between runs (``cached_nlpsol``; None:
    built every time)."""

    def __init__(
        self,
        params: RobotParams,
        path: Path3D,
        dt: float,
        reach: int,
        commit: int = COMMIT,
        solve: int = SOLVE,
        settings: FeasibleSettings = FeasibleSettings(),
        target: str = "feasible",
        max_iter: int = 500,
        wall_s: float | None = None,
        cache_dir=None,
        cpu_s: float | None = None,
    ):
        if not 1 <= commit <= solve:
            raise ValueError(f"a window keeps 1..{solve} of its samples, got {commit}")
        self.params, self.dt, self.commit, self.settings = params, dt, commit, settings
        #: samples a published window reaches past its kept part (the controllers'
        #: horizon: the plant needs x[k..k+N] at the kept part's last step)
        self.reach = min(reach, solve - commit)
        if target not in ("feasible", "kinematic"):
            raise ValueError(f"unknown target {target!r}")
        self.target = target
        self.steps = solve
        self.problem = (
            WindowProblem(params, dt, solve, settings, max_iter, wall_s, cache_dir, cpu_s)
            if target == "feasible"
            else None
        )
        self.segments = [PathSegment(path, 0)]
        self.failed_replans = 0  #: replans whose optimisation did not succeed (none sent)
        #: the last replan that did not succeed (its status and solve time are reported)
        self.failed: Window | None = None
        #: the last iterate of the newest solve, and of a replan that did not succeed
        #: (the next replan's warm start): k0, X, U
        self._iterate: tuple[int, np.ndarray, np.ndarray] | None = None
        self._unfinished: tuple[int, np.ndarray, np.ndarray] | None = None
        #: the kept parts of the newest windows, oldest first (a replan or a new path drops
        #: those that start after it: it supersedes them)
        self.kept: list[Window] = []
        self._solution: tuple[int, np.ndarray, np.ndarray] | None = None  # k0, X, U solved
        self.count = 0

    # -- the path ----------------------------------------------------------------------
    def segment_at(self, k: int) -> PathSegment:
        return next(s for s in reversed(self.segments) if s.from_k <= k)

    def reference(self, ks) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The user's reference on samples ``ks``: positions (n, 3), the weight of each
        (the ramp after each segment's start; past the run's own path's end zero), eta_ref,
        nu_ref."""
        ks = np.asarray(ks)
        pos = np.zeros((len(ks), 3))
        weight = np.zeros(len(ks))
        eta, nu = np.zeros((len(ks), 6)), np.zeros((len(ks), 6))
        ramp = self.settings.ramp_s
        for seg in self.segments:
            nxt = [s.from_k for s in self.segments if s.from_k > seg.from_k]
            sel = (ks >= seg.from_k) & (ks < (min(nxt) if nxt else np.inf))
            if not sel.any():
                continue
            tp = seg.path_time(ks[sel], self.dt)
            e, v = kinematic_reference(seg.path, tp, seg.path.psi0)
            eta[sel], nu[sel] = e, v
            pos[sel] = e[:, :3]
            since = (ks[sel] - seg.from_k) * self.dt + (seg.path_t0 if seg.from_k == 0 else 0.0)
            w = np.minimum(1.0, since / ramp) ** 2 if ramp > 0 and seg.ramp else np.ones(len(tp))
            # past its end the run's own path is not tracked (only the last horizon reaches
            # there); a requested one's end is held (the run goes on)
            weight[sel] = w * ((tp <= seg.path.end_time + 1e-9) | seg.hold_end)
        # the heading continuous across segments (each is unwrapped on its own)
        eta[:, 5] = np.unwrap(eta[:, 5])
        return pos, weight, eta, nu

    def new_path(
        self, k0: int, path: Path3D, clock: str = "joined", reach: float = REACH_M
    ) -> tuple[Window, int]:
        """From sample k0 on, follow ``path`` (its time 0 at k0), joined from the target, or
        by a transfer from it when its start is more than ``reach`` off (``plan_transfer``:
        its clock from the transfer's end, or with ``clock`` "receipt" from k0); the window
        and the sample from which the path itself is followed."""
        x0, u_prev = self._target_at(k0)
        v0 = rotation_matrix(*x0[3:6]) @ x0[6:9]
        try:  # the target's acceleration (NED): its velocity a sample before
            before = self.target_at(k0 - 1)
            a0 = (v0 - rotation_matrix(*before[3:6]) @ before[6:9]) / self.dt
        except ValueError:
            a0 = np.zeros(3)
        tr, t_path = plan_transfer(x0[:3], v0, a0, path, clock, self.dt, float(x0[5]), reach=reach)
        keep = [s for s in self.segments if s.from_k < k0]
        if tr is None:
            self.segments, begin = keep + [PathSegment(path, k0, hold_end=True)], k0
        else:
            begin = k0 + round(tr.end_time / self.dt)
            tail = PathSegment(path, begin, t_path, ramp=False, hold_end=True)
            self.segments = keep + [PathSegment(tr, k0), tail]
        return self._window(k0, x0, u_prev, "path"), begin

    # -- windows -----------------------------------------------------------------------
    def first(self, x0) -> Window:
        """The first window, from the robot's initial state at rest (no previous input)."""
        return self._window(0, np.asarray(x0, dtype=float), None, "start")

    def ahead(self) -> Window:
        """The next window, from where the newest one's kept part ends."""
        k0 = self.last.end
        x0, u_prev = self._target_at(k0)
        return self._window(k0, x0, u_prev, "ahead")

    def replan(self, k0: int, x, resume_s: float | None = None) -> Window | None:
        """A window from state ``x`` at sample k0 (where the robot is), its first input tied
        to the target's there; None if its optimisation does not succeed (a continuation
        from a state off the target is no better than the target itself, which stays).
        With ``resume_s`` the same path is followed from its time ``resume_s`` on (joined
        over the ramp): a robot held while the target ran on joins it where it stopped.
        The last iterate of one that did not succeed is the next replan's warm start (for
        ``UNFINISHED_AGE`` samples): where a replan is cut short (its iterations, or the
        realtime planner's time limits), the next attempt goes on from where it stopped."""
        _, u_prev = self._target_at(k0)
        kept, solution, count = list(self.kept), self._solution, self.count
        segments = list(self.segments)
        if resume_s is not None:  # (a path accepted from a later step stays)
            at = self.segment_at(k0)
            self.segments = [s for s in segments if s.from_k < k0]
            self.segments.append(PathSegment(at.path, k0, float(resume_s), hold_end=at.hold_end))
            self.segments += [s for s in segments if s.from_k > k0]
        w = self._window(k0, np.asarray(x, dtype=float), u_prev, "replan")
        if w.ok or w.status.endswith("feasible iterate)"):
            self._unfinished = None
            return w
        self.kept, self._solution, self.count = kept, solution, count
        self.segments = segments
        self._unfinished = self._iterate
        self.failed_replans += 1
        self.failed = w
        return None

    def nearest_time(self, k: int, position, back_s: float) -> float:
        """The time of the path followed at sample k, at most ``back_s`` before its time
        there (and not before 0), whose point is nearest ``position``: where a robot that
        stopped on the path while the target ran on rejoins it."""
        seg = self.segment_at(k)
        t_now = float(seg.path_time(k, self.dt))
        ts = np.arange(max(0.0, t_now - max(0.0, back_s)), t_now + self.dt / 2, self.dt)
        if len(ts) == 0:
            return t_now
        eta, _ = kinematic_reference(seg.path, ts)
        gaps = np.linalg.norm(eta[:, :3] - np.asarray(position, dtype=float)[:3], axis=1)
        return float(ts[int(np.argmin(gaps))])

    @property
    def last(self) -> Window | None:
        """The newest window's kept part."""
        return self.kept[-1] if self.kept else None

    def covering(self, k: int) -> Window | None:
        """The newest kept window with sample k in it."""
        return next((w for w in reversed(self.kept) if w.k0 <= k <= w.end), None)

    def target_at(self, k: int) -> np.ndarray:
        """The target's state at sample k (ValueError if no kept window has k)."""
        return self._target_at(k)[0]

    def _target_at(self, k: int) -> tuple[np.ndarray, np.ndarray | None]:
        """The target's state at sample k and its input before k."""
        w = self.covering(k)
        if w is None:
            raise ValueError(f"no target at sample {k}")
        i = k - w.k0
        if i > 0:
            return w.x[i].copy(), w.u[i - 1].copy()
        before = self.covering(k - 1) if k > 0 else None  # the input before the window
        u_prev = None if before is None or before is w else before.u[k - 1 - before.k0].copy()
        return w.x[i].copy(), u_prev

    def _keep(self, w: Window) -> None:
        """``w``'s kept part becomes the newest; windows starting after it are superseded.
        Of a window that did not succeed only ``FALLBACK_KEEP`` samples are kept, so that
        the next one (planned as soon as the plant is in it) tries again a second later
        instead of ten."""
        keep = self.commit if w.ok else min(self.commit, FALLBACK_KEEP)
        self.kept = [v for v in self.kept if v.k0 < w.k0][-2:] + [self._cut(w, keep)]

    def _guess(
        self, k0: int, x0, eta_k: np.ndarray, nu_k: np.ndarray, reason: str = "ahead"
    ) -> np.ndarray:
        """Warm start: the last solution shifted to k0 where it reaches, the kinematic
        reference beyond (its heading continued from the solution's), zero inputs there.
        For a new path: its kinematic reference, the offset from x0 fading out over the
        ramp (the old solution follows the old path: measured on a join of 0.8 m, 3.0 s
        against 6.2 s for IPOPT). For a replan after one that did not succeed: that one's
        last iterate shifted (it starts near the robot, not on the old target)."""
        n = self.steps
        X = np.hstack([eta_k, nu_k])
        U = np.zeros((n, NU))
        source = self._solution
        going_on = False  # a replan after one cut short: that one's iterate
        if reason == "replan" and self._unfinished is not None:
            if 0 <= k0 - self._unfinished[0] <= UNFINISHED_AGE:
                source, going_on = self._unfinished, True
        # a solution of the old path (or of the path before a resumed replan) is no guess
        # for a new one, until a window of it succeeds, unless a replan goes on from its own
        stale = self._solution is not None and self._solution[0] < self.segment_at(k0).from_k
        if reason == "path" or (stale and not going_on):
            if self._solution is not None:
                U[:] = self._solution[2][-1]
            X[:, 5] += 2 * np.pi * np.round((x0[5] - X[0, 5]) / (2 * np.pi))
            ramp = max(1, int(round(self.settings.ramp_s / self.dt)))
            fade = np.maximum(0.0, 1.0 - np.arange(n + 1) / ramp)[:, None]
            X = X + fade * (np.asarray(x0, dtype=float) - X[0])
            X[0] = x0
            return self.problem.pack(X, U)
        if source is not None:
            s0, Xs, Us = source
            off = k0 - s0
            if 0 <= off < len(Us):
                m = min(n, len(Us) - off)
                X[: m + 1], U[:m] = Xs[off : off + m + 1], Us[off : off + m]
                if m < n:  # the tail: the reference, its heading by whole turns near ours
                    turns = np.round((X[m, 5] - X[m + 1, 5]) / (2 * np.pi))
                    X[m + 1 :, 5] += 2 * np.pi * turns
                    U[m:] = Us[-1]
        if source is None:  # heading continuous from x0
            X[:, 5] += 2 * np.pi * np.round((x0[5] - X[0, 5]) / (2 * np.pi))
        X[0] = x0
        return self.problem.pack(X, U)

    def _window(self, k0: int, x0, u_prev, reason: str) -> Window:
        n = self.steps
        ks = np.arange(k0, k0 + n + 1)
        pos, weight, eta, nu = self.reference(ks)
        at = self.covering(k0)
        if at is not None:  # the user's heading continuous with the target's before
            prev = at.eta_ref[k0 - at.k0, 5]
            eta[:, 5] += 2 * np.pi * np.round((prev - eta[0, 5]) / (2 * np.pi))
        if self.target == "kinematic":
            return self._kinematic(k0, eta, nu, reason)
        eta_k = eta.copy()
        eta_k[:, 5] += 2 * np.pi * np.round((x0[5] - eta[0, 5]) / (2 * np.pi))
        t0 = time.perf_counter()
        X, U, status, defect = self.problem.solve(
            x0, u_prev, pos, weight, self._guess(k0, x0, eta_k, nu, reason)
        )
        took = time.perf_counter() - t0
        self._iterate = None if X is None else (k0, X, U)
        if status == "Solve_Succeeded" and not sane(X):
            status = "Solve_Succeeded_beyond_bounds"
        if status != "Solve_Succeeded":
            X, U, status = self._fallback(k0, x0, X, U, status, defect)
        else:
            self._solution = (k0, X, U)
        w = Window(k0, X, U, eta, nu, status, reason, took, self.count, {"defect": defect})
        self.count += 1
        self._keep(w)
        return self._cut(w, self.commit + self.reach)

    def _kinematic(self, k0: int, eta, nu, reason: str) -> Window:
        """The paper's target: the kinematic reference itself, its inputs by inverse
        dynamics (clipped to the limits)."""
        x = np.hstack([eta, nu])
        nu_dot = np.gradient(nu, self.dt, axis=0)
        tau_max = np.asarray(self.params.tau_max)
        u = np.array(
            [
                actuated(inverse_dynamics(self.params, eta[i], nu[i], nu_dot[i]))
                for i in range(len(eta) - 1)
            ]
        )
        w = Window(
            k0, x, np.clip(u, -tau_max, tau_max), eta, nu, "kinematic", reason, 0.0, self.count
        )
        self.count += 1
        self._keep(w)
        return self._cut(w, self.commit + self.reach)

    @staticmethod
    def _cut(w: Window, n: int) -> Window:
        """The first n samples of ``w`` (its inputs; n + 1 states)."""
        return Window(
            w.k0, w.x[: n + 1], w.u[:n], w.eta_ref[: n + 1], w.nu_ref[: n + 1],
            w.status, w.reason, w.solve_s, w.index, w.extra,
        )  # fmt: skip

    def _fallback(self, k0, x0, X, U, status, defect):
        """The best feasible continuation of a window IPOPT did not solve (see the
        module's text)."""
        if X is not None and defect <= DEFECT_OK and sane(X):
            # IPOPT stopped (acceptable level, iterations, wall time) on a trajectory the
            # model flies: feasible, if not optimal
            self._solution = (k0, X, U)
            return X, U, f"fallback({status}, feasible iterate)"
        n = self.steps
        # the previous solution's continuation from k0, its last input held beyond: the
        # model integrated from x0, so it is feasible (from a replan's state it may run
        # away: then the hover below)
        F = discrete_dynamics(self.params, self.dt, 4)
        Us = np.zeros((n, NU))
        if self._solution is not None:
            s0, _, U_prev = self._solution
            off = max(0, k0 - s0)
            m = max(0, min(n, len(U_prev) - off))
            Us[:m] = U_prev[off : off + m]
            if m < n:
                Us[m:] = U_prev[-1] if len(U_prev) else 0.0
        Xs = np.zeros((n + 1, NX))
        Xs[0] = x0
        with np.errstate(over="ignore", invalid="ignore"):
            for i in range(n):
                Xs[i + 1] = np.asarray(F(Xs[i], Us[i])).ravel()
        if sane(Xs):
            return Xs, Us, f"fallback({status})"
        Xs, Us = self.hover(x0, n)
        return Xs, Us, f"fallback({status}, hover)"

    def hover(self, x0, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The last resort: stay where x0 is, level, at rest, heading held, the inputs the
        static trim (the net weight on heave). Not the model's motion from x0's velocity,
        but a target every controller can settle to from anywhere near it."""
        X = np.zeros((n + 1, NX))
        X[:, :3] = np.asarray(x0, dtype=float)[:3]
        X[:, 5] = float(x0[5])
        X[0] = x0
        U = np.zeros((n, NU))
        U[:, 1] = np.clip(
            -(self.params.W - self.params.B), -self.params.tau_max[1], self.params.tau_max[1]
        )
        return X, U


def sane(X) -> bool:
    """Whether states X are a target at all (finite, within ``SANE_STATE``)."""
    return bool(np.all(np.isfinite(X)) and np.all(np.abs(X) <= np.asarray(SANE_STATE)))


def continuity(prev: Window, nxt: Window) -> tuple[float, np.ndarray]:
    """How ``nxt`` joins ``prev`` at its first sample: the state jump (largest
    component) and the input step (5: nxt's first input minus prev's input before it)."""
    i = nxt.k0 - prev.k0
    dx = float(np.max(np.abs(nxt.x[0] - prev.x[i])))
    du = nxt.u[0] - prev.u[i - 1]
    return dx, du
