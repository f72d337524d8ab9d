"""Controller cores: the five single-input subsystem NMPCs and the centralised NMPC.

No networking here: ``SubsystemAgent.plan(...)`` takes the state, the reference window and
the peers' plans and returns a plan, so the whole DMPC loop runs in one process in tests
(``agents.loop``) exactly as it runs across processes.

Two formulations (``MPCSettings.formulation``):

* ``paper`` -- Section 4 and Algorithm 1 of Wei et al.: subsystem i's state is the pose plus
  its own velocity ``xi = [eta, nu_i]``; the other velocities are fixed coefficients obtained
  by rolling the full model forward from x(k) with the peers' previous plans, shifted (the
  paper's assumed controls); cost on the matching rows of Q and P; one exchange per step.
* ``coop`` -- cooperative: subsystem i predicts with the full 12-state model, the peers'
  inputs fixed at their latest plans, and minimises the whole cost over its own input and
  those of its ``neighbours`` nearest partners (the registry's ``partners``), of which it
  applies only its own; K exchange rounds per step, each new plan ``alpha * solution +
  (1 - alpha) * previous``. The neighbourhood lets an agent see what its input does
  together with a partner's (a sway force met by yaw and surge together), which a
  one-input best response to fixed peers does not.

At t = 0 every agent solves the centralised problem (Algorithm 1, line 2) from the same data,
so all agents start from the same first plans without an extra process.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from common.control import registry
from common.control.settings import MPCSettings
from common.model.disturbance import DisturbanceEstimate
from common.model.dynamics import (
    NTAU,
    NU,
    NX,
    disturbed_dynamics,
    dynamics_function,
    expand_actuated,
    rk4,
)
from common.model.params import RobotParams
from common.reference.run import code_cache_dir

from .solver import SOLVERS, GaussNewtonSQP, SolveResult, compile_functions


@dataclass(frozen=True)
class Subsystem:
    """One single-input subsystem: its input (index into [X, Z, K, M, N]) and the body
    velocity it owns (index into nu = [u, v, w, p, q, r])."""

    name: str
    input_index: int
    velocity_index: int

    @property
    def state_index(self) -> int:
        """Index of its velocity in the 12-state x."""
        return 6 + self.velocity_index


#: the distributed MPC's subsystems (``common.control.registry``), by name
SUBSYSTEMS = {c.name: Subsystem(c.name, c.inputs[0], c.velocity) for c in registry.SUBSYSTEMS}
SUBSYSTEM_NAMES = tuple(SUBSYSTEMS)


@dataclass
class RefWindow:
    """The reference the controllers track over one horizon: states x_ref (N+1, 12) and
    inputs u_ref (N, 5), from the current step on."""

    x_ref: np.ndarray
    u_ref: np.ndarray


@dataclass
class PeerPlan:
    """What an agent needs of a peer's plan: the step and round it was made for and its
    inputs over the horizon (N,)."""

    seq: int
    round: int
    u: np.ndarray
    #: combined rounds: its best response to the round's common plans, by subsystem
    response: dict | None = None


@dataclass
class Plan:
    """A controller's plan for step ``seq`` (round ``round``)."""

    controller: str
    seq: int
    round: int
    u: np.ndarray  #: (N,) for a subsystem, (N, 5) for the centralised controller
    x_pred: np.ndarray  #: (N+1, 12) predicted state trajectory
    solve_ms: float
    status: str
    iterations: int
    peer_seq: dict = field(default_factory=dict)
    stale: bool = False  #: built on a peer plan older than the previous step
    #: the plant-wide cost of the plans it applies with its peers', as it has them
    cost: float | None = None
    #: combined rounds: its best response to the round's common plans (name -> (N,))
    response: dict | None = None


#: roll and pitch beyond this are penalised in every MPC's cost (the feasible targets keep
#: within 1.2 rad; the plant's model ends at 1.45 rad), rad
ATTITUDE_SOFT_MAX = 1.25
#: weight of that penalty's residual: 1e3 rad^-1, i.e. 1e6 per rad^2 in the cost, as the
#: terminal position weight
ATTITUDE_WEIGHT = 1e3


def shift_plan(u: np.ndarray, steps: int) -> np.ndarray:
    """The paper's assumed controls: drop the first ``steps`` samples, repeat the last."""
    u = np.asarray(u, dtype=float)
    if steps <= 0:
        return u.copy()
    steps = min(steps, len(u))
    tail = np.repeat(u[-1:], steps, axis=0)
    return np.concatenate([u[steps:], tail], axis=0)


def wrap_heading_reference(x_ref: np.ndarray, psi_now: float) -> np.ndarray:
    """Shift the reference heading by whole turns so that its first sample is within pi of
    the robot's heading (the heading error is then in (-pi, pi] without a wrap in the cost)."""
    x_ref = np.array(x_ref, dtype=float, copy=True)
    turns = np.round((psi_now - x_ref[0, 5]) / (2 * np.pi))
    x_ref[:, 5] += 2 * np.pi * turns
    return x_ref


class ProblemBuilder:
    """Builds the residual functions r(z, p) of every MPC problem of one run.

    The parameter vector is the same for all: ``p = [x0 (12), U_assumed (5N), X_ref
    (12(N+1)), U_ref (5N), d (6), d_rate (6)]``, matrices stored column-major
    (one column per sample). The last 12 are the estimator's ``DisturbanceEstimate``:
    ``d`` the generalised disturbance force (body frame) and ``d_rate`` its rate of change.
    Sample k of the horizon predicts with the force ``d + (k + 1/2) dt d_rate``
    (extrapolated to the sample's middle) added to the inputs. With them a constant unknown
    force or a model error leaves no steady offset (offset-free MPC), and a force that
    changes is met where it will be rather than where it was.
    """

    def __init__(self, params: RobotParams, settings: MPCSettings):
        self.params = params
        self.s = settings
        N = settings.horizon
        self.N = N
        self.Fd = disturbed_dynamics(params, settings.dt, settings.substeps)
        self.np = NX + NU * N + NX * (N + 1) + NU * N + DisturbanceEstimate.SIZE
        self.sym = ca.MX.sym  # calls of the SX model F keep the graph (and generated C) small
        self.p = self.sym("p", self.np)
        i = 0
        self.x0 = self.p[i : i + NX]
        i += NX
        self.Ua = ca.reshape(self.p[i : i + NU * N], NU, N)
        i += NU * N
        self.Xr = ca.reshape(self.p[i : i + NX * (N + 1)], NX, N + 1)
        i += NX * (N + 1)
        self.Ur = ca.reshape(self.p[i : i + NU * N], NU, N)
        i += NU * N
        self.d = self.p[i : i + NTAU]
        self.d_rate = self.p[i + NTAU : i + 2 * NTAU]
        w = settings.weights
        self.sQ = np.sqrt(np.asarray(w.Q, dtype=float))
        self.sP = np.sqrt(np.asarray(w.P, dtype=float))
        self.sR = np.sqrt(np.asarray(w.R, dtype=float))
        self.umax = np.asarray(params.tau_max, dtype=float)

    def pack(
        self, x0, U_assumed, window: RefWindow, disturbance: DisturbanceEstimate | None = None
    ) -> np.ndarray:
        """The parameter vector p (see the class docstring); ``disturbance`` None: none."""
        disturbance = disturbance or DisturbanceEstimate.of()
        return np.concatenate(
            [
                np.asarray(x0, dtype=float),
                np.asarray(U_assumed, dtype=float).ravel(order="C"),  # (N,5) rows = samples
                np.asarray(window.x_ref, dtype=float).ravel(order="C"),
                np.asarray(window.u_ref, dtype=float).ravel(order="C"),
                disturbance.vector(),
            ]
        )

    def disturbance_at(self, k: int):
        """The disturbance force the prediction uses over sample k: extrapolated to the
        sample's middle."""
        return self.d + (k + 0.5) * self.s.dt * self.d_rate

    def _rollout(self, U):
        xs = [self.x0]
        for k in range(self.N):
            xs.append(self.Fd(xs[-1], U[:, k], self.disturbance_at(k)))
        return xs

    def _input_residual(self, U, rows):
        if self.s.weights.deviation:
            E = U[rows, :] - self.Ur[rows, :]
        else:
            E = U[rows, :]
        return ca.vec(ca.diag(self.sR[rows]) @ E)

    def _state_residual(self, xs, rows):
        res = []
        for k in range(1, self.N + 1):
            sw = self.sQ if k < self.N else self.sP
            res.append(sw[rows] * (xs[k][rows] - self.Xr[rows, k]))
        return ca.vertcat(*res)

    def _attitude_residual(self, xs):
        """A soft bound on roll and pitch: zero within ``ATTITUDE_SOFT_MAX`` (beyond every
        feasible target's attitude, so normal tracking never feels it), then growing
        linearly (a squared hinge in the cost) so steeply that no plan banks the robot out
        of the model's domain while it recovers from far off its target. With the
        settings' ``attitude_smooth`` (rad) the hinge's kink is rounded over that width:
        an iteration over blocks of inputs (the combined rounds) stalls on the kink."""
        eps = self.s.attitude_smooth
        res = []
        for x in xs[1:]:
            for j in (3, 4):
                if eps > 0:  # the hinge smoothed over eps: eps log(1 + exp(h / eps)),
                    # as max(h, 0) + eps log(1 + exp(-|h| / eps)) (no overflow far out)
                    h = ca.sqrt(x[j] ** 2 + 1e-6) - ATTITUDE_SOFT_MAX
                    soft = ca.fmax(h, 0) + eps * ca.log1p(ca.exp(-ca.fabs(h) / eps))
                    res.append(ATTITUDE_WEIGHT * soft)
                else:
                    res.append(ATTITUDE_WEIGHT * ca.fmax(0, ca.fabs(x[j]) - ATTITUDE_SOFT_MAX))
        return ca.vertcat(*res)

    def with_own(self, i, z):
        """U_assumed with the rows ``i`` (an input index, or a list of them: a subsystem's
        own and its partners') replaced by the decision z (N per row, in that order)."""
        rows = [i] if isinstance(i, int) else list(i)
        U = [self.Ua[j, :] for j in range(NU)]
        for m, j in enumerate(rows):
            U[j] = ca.reshape(z[m * self.N : (m + 1) * self.N], 1, self.N)
        return ca.vertcat(*U)

    def coop_residual(self, inputs) -> ca.Function:
        """The cooperative subproblem over ``inputs`` (its own input first, then its
        partners'; one int: its own alone), the others' fixed at their assumed plans, on
        the whole cost."""
        rows = [inputs] if isinstance(inputs, int) else list(inputs)
        z = self.sym("z", self.N * len(rows))
        U = self.with_own(rows, z)
        xs = self._rollout(U)
        r = ca.vertcat(
            self._state_residual(xs, list(range(NX))),
            self._input_residual(U, rows),
            self._attitude_residual(xs),
        )
        return ca.Function(f"r_coop_{'_'.join(map(str, rows))}", [z, self.p], [r])

    def paper_residual(self, sub: Subsystem) -> ca.Function:
        """Section 4: state xi = [eta, nu_own]; the other velocities are fixed coefficients
        from rolling the full model forward from x0 with the assumed controls.

        The full rollout and the subsystem are integrated side by side by the same RK4, so
        each RK4 stage of the subsystem uses the other velocities of the same stage of the
        full rollout: with z equal to the assumed own input, xi reproduces the full model's
        pose and own velocity exactly (a test checks this).
        """
        z = self.sym("z", self.N)
        i, vi = sub.input_index, sub.velocity_index
        f = dynamics_function(self.params)
        rows = list(range(6)) + [6 + vi]
        tau_idx = (0, 2, 3, 4, 5)[i]

        def f_aug(y, inputs):
            uk, zk, dk = inputs
            x_full, xi = y[0:NX], y[NX:]
            nu = ca.vertcat(*[xi[6] if j == vi else x_full[6 + j] for j in range(6)])
            tau = ca.vertcat(*[zk if j == tau_idx else 0 for j in range(6)])
            xdot = f(ca.vertcat(xi[0:6], nu), tau + dk)
            return ca.vertcat(f(x_full, expand_actuated(uk) + dk), xdot[0:6], xdot[6 + vi])

        y = ca.vertcat(self.x0, self.x0[rows])
        res, poses = [], [None]
        for k in range(self.N):
            inputs = (self.Ua[:, k], z[k], self.disturbance_at(k))
            y = rk4(f_aug, y, inputs, self.s.dt, self.s.substeps)
            sw = self.sQ if k + 1 < self.N else self.sP
            res.append(sw[rows] * (y[NX:] - self.Xr[rows, k + 1]))
            poses.append(y[NX : NX + 6])
        U = self.with_own(i, z)
        r = ca.vertcat(*res, self._input_residual(U, [i]), self._attitude_residual(poses))
        return ca.Function(f"r_paper_{i}", [z, self.p], [r])

    def central_residual(self) -> ca.Function:
        z = self.sym("z", NU * self.N)
        U = ca.reshape(z, NU, self.N)
        xs = self._rollout(U)
        r = ca.vertcat(
            self._state_residual(xs, list(range(NX))),
            self._input_residual(U, list(range(NU))),
            self._attitude_residual(xs),
        )
        return ca.Function("r_central", [z, self.p], [r])

    def plant_cost(self) -> ca.Function:
        """J(z, p): the plant-wide cost of all five inputs z (U, N x 5, row by row), the
        centralised MPC's objective (its residual's squared norm); built once."""
        if getattr(self, "_plant_cost", None) is None:
            r = self.central_residual()
            z = ca.MX.sym("z", r.size1_in(0))
            p = ca.MX.sym("p", r.size1_in(1))
            rz = r(z, p)
            f = ca.Function(f"plant_cost_N{self.N}", [z, p], [ca.dot(rz, rz)])
            cache = jit_cache_dir(self.s) if self.s.jit else None  # compiled C, or SX
            self._plant_cost = compile_functions(f.name(), [f], cache)[0]
        return self._plant_cost

    def cost_of(self, U, p) -> float:
        """The plant-wide cost J of plans U (N x 5) with the problem data p."""
        j = self.plant_cost()(np.asarray(U, dtype=float).ravel(), p)
        return float(np.asarray(j).reshape(-1)[0])

    def rollout_function(self) -> ca.Function:
        """X (12, N+1) predicted from x0 with inputs U (5, N)."""
        U = self.sym("U", NU, self.N)
        return ca.Function("rollout", [self.p, U], [ca.horzcat(*self._rollout(U))])


def _make_solver(settings: MPCSettings, residual: ca.Function, lb, ub, compiled: bool = False):
    cls = SOLVERS[settings.solver]
    if cls is GaussNewtonSQP:
        cache = jit_cache_dir(settings) if (compiled and settings.jit) else None
        return cls(residual, lb, ub, max_iter=settings.max_iter, cache_dir=cache)
    cache = jit_cache_dir(settings) if settings.ipopt_compiled else None
    return cls(residual, lb, ub, cache_dir=cache)


def jit_cache_dir(settings: MPCSettings | None = None) -> Path:
    """Where compiled MPC code is kept between runs: the settings' ``jit_cache``, else
    $DMPC_JIT_CACHE, else the user cache."""
    return code_cache_dir(settings.jit_cache if settings is not None else None)


class CentralisedMPC:
    """The centralised NMPC over all five inputs (the paper's CMPC, and Algorithm 1's
    initialisation)."""

    def __init__(
        self,
        params: RobotParams,
        settings: MPCSettings,
        builder: ProblemBuilder | None = None,
        compiled: bool = False,
        name: str = "cmpc",
    ):
        self.name = name
        self.b = builder or ProblemBuilder(params, settings)
        N = self.b.N
        lb = np.tile(-self.b.umax, N)
        # compiled=False for Algorithm 1's one initial solve, where compiling would cost more
        self.solver = _make_solver(settings, self.b.central_residual(), lb, -lb, compiled=compiled)
        self._rollout = self.b.rollout_function()
        self.b.plant_cost()  # built (compiled) now, not in the first step
        self.N = N
        self._last: tuple[int, np.ndarray] | None = None

    def solve(
        self, x0, window: RefWindow, U_guess=None, disturbance=None
    ) -> tuple[np.ndarray, SolveResult]:
        """Optimal inputs (N, 5) from x0 (and the disturbance estimate) and the solver's
        result."""
        U_guess = window.u_ref if U_guess is None else U_guess
        p = self.b.pack(x0, U_guess, window, disturbance)
        res = self.solver.solve(np.asarray(U_guess, dtype=float).ravel(), p)
        return res.z.reshape(self.N, NU), res

    def predict(self, x0, U, window: RefWindow, disturbance=None) -> np.ndarray:
        p = self.b.pack(x0, U, window, disturbance)
        return np.asarray(self._rollout(p, np.asarray(U, dtype=float).T)).T

    def plan(self, seq: int, x0, window: RefWindow, disturbance=None) -> Plan:
        """The centralised controller's plan for step ``seq``, warm-started from its
        previous plan shifted (from the target's inputs at the first step); ``disturbance``
        the estimate it predicts with (None: none)."""
        x0 = np.asarray(x0, dtype=float)
        window = RefWindow(wrap_heading_reference(window.x_ref, x0[5]), window.u_ref)
        guess = None if self._last is None else shift_plan(self._last[1], seq - self._last[0])
        U, res = self.solve(x0, window, guess, disturbance)
        status = res.status
        if not res.usable:  # apply the previous plan shifted (or the target's inputs)
            U = np.clip(window.u_ref if guess is None else guess, -self.b.umax, self.b.umax)
            status = f"fallback({res.status})"
        self._last = (seq, U)
        p = self.b.pack(x0, U, window, disturbance)
        x_pred = np.asarray(self._rollout(p, np.asarray(U, dtype=float).T)).T
        x_pred, status = finite_prediction(x_pred, x0, status)
        cost = self.b.cost_of(U, p)
        return Plan(self.name, seq, 0, U, x_pred, res.solve_ms, status, res.iterations, cost=cost)


class SubsystemAgent:
    """One single-input subsystem controller (the same class for all five)."""

    def __init__(self, name: str, params: RobotParams, settings: MPCSettings):
        if name not in SUBSYSTEMS:
            raise ValueError(f"unknown subsystem {name!r}; expected one of {', '.join(SUBSYSTEMS)}")
        self.sub = SUBSYSTEMS[name]
        self.name = name
        self.s = settings.validate()
        self.params = params
        self.b = ProblemBuilder(params, settings)
        self.N = self.b.N
        i = self.sub.input_index
        #: the inputs it optimises: its own, then its partners' (the cooperative scheme)
        self.rows = [i]
        if settings.formulation == "paper":
            residual = self.b.paper_residual(self.sub)
        else:
            partners = registry.controller(name).partners[: settings.neighbours]
            self.rows += [SUBSYSTEMS[q].input_index for q in partners]
            residual = self.b.coop_residual(self.rows)
        ub = np.concatenate([np.full(self.N, self.b.umax[j]) for j in self.rows])
        self.solver = _make_solver(settings, residual, -ub, ub, compiled=True)
        rollout = self.b.rollout_function()
        cache = jit_cache_dir(settings) if (settings.jit and settings.solver == "sqp") else None
        self._rollout = compile_functions(f"rollout_N{self.N}", [rollout], cache)[0]
        self.b.plant_cost()  # built (compiled) now, not in the first step
        self._central = None
        self.own: PeerPlan | None = None  # own latest plan (after mixing)
        self.peers_initial: dict[str, np.ndarray] = {}

    # -- Algorithm 1, line 2 -------------------------------------------------------------
    def initialise(self, x0, window: RefWindow, disturbance=None) -> None:
        """Solve the centralised problem at t = 0; its rows are every agent's first plans."""
        if self._central is None:
            self._central = CentralisedMPC(self.params, self.s, self.b)
        U, _ = self._central.solve(x0, window, disturbance=disturbance)
        self.peers_initial = {n: U[:, s.input_index].copy() for n, s in SUBSYSTEMS.items()}

    def assumed_controls(
        self, seq: int, peers: dict[str, PeerPlan], own_prev: np.ndarray, u_target=None
    ) -> tuple[np.ndarray, dict, bool]:
        """The (N, 5) assumed inputs: each peer's newest plan shifted to step ``seq``; a
        peer with no plan yet, or whose newest plan has run out, is assumed to apply the
        target's inputs (``u_target``, N x 5) after step 0, Algorithm 1's initial plan at
        step 0."""
        U = np.zeros((self.N, NU))
        used, stale = {}, False
        for n, s in SUBSYSTEMS.items():
            if n == self.name:
                U[:, s.input_index] = own_prev
                continue
            pp = peers.get(n)
            if pp is not None and seq - pp.seq >= len(pp.u):
                # its plan has run out: it says nothing of what the peer does now (the
                # plant's safe hold has its inputs, or it is about to come back)
                pp = None
            if pp is None:
                if seq == 0 and self.peers_initial:
                    U[:, s.input_index] = self.peers_initial[n]
                elif u_target is not None:
                    U[:, s.input_index] = u_target[:, s.input_index]
                stale = stale or seq > 0
                used[n] = -1
                continue
            gap = seq - pp.seq
            stale = stale or gap > 1 or gap < 0
            U[:, s.input_index] = shift_plan(pp.u, max(gap, 0))
            used[n] = pp.seq
        return U, used, stale

    def best_response(
        self, x0, U: np.ndarray, window: RefWindow, disturbance=None
    ) -> tuple[np.ndarray, SolveResult]:
        """Its best response to the common plans U (N x 5; ``window``'s heading already
        wrapped to x0's): U with the rows it optimises (its own input and its partners')
        replaced by its solution within their limits, U itself if the solve fails; and the
        solver's result. What ``agents.combine`` combines."""
        p = self.b.pack(x0, U, window, disturbance)
        res = self.solver.solve(U[:, self.rows].T.ravel(), p)
        V = np.array(U, dtype=float, copy=True)
        if res.usable:
            for m, j in enumerate(self.rows):
                z = res.z[m * self.N : (m + 1) * self.N]
                V[:, j] = np.clip(z, -self.b.umax[j], self.b.umax[j])
        return V, res

    def plan(
        self,
        seq: int,
        round_: int,
        x0,
        window: RefWindow,
        peers: dict[str, PeerPlan],
        disturbance: DisturbanceEstimate | None = None,
    ) -> Plan:
        """This subsystem's plan for step ``seq``, round ``round_``; ``disturbance`` the
        estimate it predicts with (None: none)."""
        x0 = np.asarray(x0, dtype=float)
        window = RefWindow(wrap_heading_reference(window.x_ref, x0[5]), window.u_ref)
        if seq == 0 and round_ == 0 and not self.peers_initial:
            self.initialise(x0, window, disturbance)
        # own previous plan: this step's previous round, or the previous step's shifted
        i = self.sub.input_index
        if self.own is None:
            # the first plan: Algorithm 1's initialisation at step 0; a controller started
            # (or restarted) mid-run rejoins from the target's inputs, its peers' newest
            # plans assumed
            own_prev = (
                self.peers_initial[self.name]
                if self.peers_initial
                else np.array(window.u_ref[:, i], dtype=float)
            )
        elif self.own.seq == seq:
            own_prev = self.own.u
        else:
            own_prev = shift_plan(self.own.u, seq - self.own.seq)
        U, used, stale = self.assumed_controls(seq, peers, own_prev, window.u_ref)
        p = self.b.pack(x0, U, window, disturbance)
        # from its own previous plan and its partners' assumed ones; it applies its own
        res = self.solver.solve(U[:, self.rows].T.ravel(), p)
        status = res.status
        if res.usable:
            alpha = self.s.mixing
            u_new = alpha * res.z[: self.N] + (1.0 - alpha) * own_prev
        else:  # the solver failed: keep the previous plan (shifted), say so
            u_new = own_prev
            status = f"fallback({res.status})"
        u_new = np.clip(u_new, -self.b.umax[i], self.b.umax[i])
        U[:, i] = u_new
        x_pred, status = finite_prediction(np.array(self._rollout(p, U.T)).T, x0, status)
        self.own = PeerPlan(seq, round_, u_new)
        return Plan(
            self.name, seq, round_, u_new, x_pred, res.solve_ms, status, res.iterations, used,
            stale, cost=self.b.cost_of(U, p),
        )  # fmt: skip


def finite_prediction(x_pred: np.ndarray, x0: np.ndarray, status: str) -> tuple[np.ndarray, str]:
    """A plan's predicted trajectory, never NaN: a non-finite prediction (the model left its
    domain) is replaced by x0 held over the horizon, and the status says so."""
    if np.all(np.isfinite(x_pred)):
        return x_pred, status
    return np.tile(
        np.asarray(x0, dtype=float), (x_pred.shape[0], 1)
    ), f"{status}; prediction not finite, x0 held"


def subsystem_agent(name: str, params: RobotParams, settings: MPCSettings) -> SubsystemAgent:
    """The registry's factory of a distributed-MPC subsystem."""
    return SubsystemAgent(name, params, settings)


def centralised_mpc(name: str, params: RobotParams, settings: MPCSettings) -> CentralisedMPC:
    """The registry's factory of the centralised NMPC (compiled, as a process runs it)."""
    return CentralisedMPC(params, settings, compiled=True, name=name)
