"""How the cooperative agents combine a round's plans: the same combination at every
agent, one that never raises the plant-wide cost.

Every agent has the full model and, after a round, the same data: the common plans U the
round started from (N x 5), every agent's best response to them (its own input and its
partners', optimised on the whole cost) and the steps the combination took in the rounds
before. From them each computes

    U' = U + sum_j t_j D_j,

the directions D_j being each best response's move (the rows it optimised) and the last
``memory`` combined steps, the weights t the minimiser of the plant-wide cost J(U') over
the box ``T_BOUNDS`` (a bounded least-squares problem of a few variables: Gauss-Newton
SQP, ``agents.solver``), or, where that local solve does worse, the convex combination
or one direction alone, whichever costs least. A t that would raise J is not taken
(U' = U). As all agents
solve the same problem from the same numbers, all get the same U' without a message
more, and J falls (or stays) from round to round.

This contains the convex combinations of the best responses (weights that sum to 1) that
make a cooperative iteration converge to the centralised optimum (Stewart, Venkat,
Rawlings, Wright and Pannocchia, Systems & Control Letters 59, 2010), and takes the best
point of a larger set: the partners' columns that each agent computed anyway, and the
earlier steps (the iteration's momentum, which a Jacobi iteration between strongly
coupled inputs lacks: measured, ``bench.convergence``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from common.model.dynamics import NU

from .core import SUBSYSTEMS, jit_cache_dir, shift_plan
from .solver import GaussNewtonSQP

#: the combined steps of the rounds before that are directions of the next (per step)
MEMORY = 4
#: each direction's weight: a best response's within [0, 1] keeps its rows in the input
#: box; the combined plans are clipped to it in any case
T_BOUNDS = (-1.0, 2.0)
#: Gauss-Newton iterations of the weights' problem
WEIGHT_ITERATIONS = 10
#: the weights' starting point: the convex combination's (1/5 each)
T_START = 0.2
#: the most directions of a round: five best responses and the steps before
MAX_DIRECTIONS = 5 + MEMORY


class Combination:
    """The combination of one run's cooperative rounds (``ProblemBuilder`` ``b``: the
    model, the cost and the parameter vector p of every problem)."""

    def __init__(self, b, cache_dir=None):
        self.b = b
        self.N = b.N
        self._residual = b.central_residual()
        self._cache = cache_dir
        self._solvers: dict[int, GaussNewtonSQP] = {}

    def cost(self, U: np.ndarray, p: np.ndarray) -> float:
        """The plant-wide cost J of plans U (N x 5) with the problem data p."""
        return self.b.cost_of(U, p)

    def _solver(self, n: int) -> GaussNewtonSQP:
        if n not in self._solvers:
            size = NU * self.N
            t = ca.MX.sym("t", n)
            q = ca.MX.sym("q", size * (n + 1) + self.b.np)
            z = q[:size]
            for j in range(n):
                z = z + t[j] * q[size * (j + 1) : size * (j + 2)]
            f = ca.Function(f"r_weights_{n}", [t, q], [self._residual(z, q[size * (n + 1) :])])
            lo, hi = T_BOUNDS
            self._solvers[n] = GaussNewtonSQP(
                f, np.full(n, lo), np.full(n, hi), max_iter=WEIGHT_ITERATIONS,
                cache_dir=self._cache,
            )  # fmt: skip
        return self._solvers[n]

    def step(
        self, U: np.ndarray, responses: list, history: list, p: np.ndarray, j_now: float
    ) -> tuple[np.ndarray, float, np.ndarray]:
        """(U', J(U'), the weights) from plans U (cost ``j_now``), the round's best
        responses (each a full N x 5 plan: U with the rows its agent optimised replaced) and
        the combined steps of the rounds before (newest last)."""
        dirs = [np.asarray(v, dtype=float) - U for v in responses]
        dirs += [np.asarray(h, dtype=float) for h in history[-MEMORY:]]
        dirs = [d for d in dirs if np.any(d)]
        if not dirs:
            return U, j_now, np.zeros(0)
        n = len(dirs)
        q = np.concatenate([U.ravel()] + [d.ravel() for d in dirs] + [p])
        res = self._solver(n).solve(np.full(n, T_START), q)
        # the weights' solve is local (the cost is not convex): beside its answer, the
        # convex combination and each direction alone, the lowest cost of all
        tries = [res.z] if res.usable else []
        tries += [np.full(n, 1.0 / n)] + [np.eye(n)[j] for j in range(n)]
        best = (j_now, U, np.zeros(n))
        umax, stack = self.b.umax, np.array(dirs)
        for t in tries:
            new = np.clip(U + np.tensordot(t, stack, axes=1), -umax, umax)
            j_new = self.cost(new, p)
            if j_new < best[0]:  # (NaN never) never a higher cost
                best = (j_new, new, np.asarray(t, dtype=float))
        return best[1], best[0], best[2]


class Cooperation:
    """One agent's side of the combined rounds, the same in an agent process and in the
    in-process loop (``agents.loop.combined_rounds``).

    Round r of step k, at every agent:

    1. ``respond``: its best response V to the common plans U_r (its own input and its
       partners', optimised on the plant-wide cost). Its round message carries its own
       column of U_r (what it applies if the exchange ends before), J(U_r) and V's rows.
    2. After the exchange, ``combine``: U_r assembled from the messages (each agent's own
       column as that agent reported it: the columns an agent has wrong, after a restart
       or a lost message, are put right at the next round) and, with every response in,
       U_{r+1} (``Combination.step``). All agents have the same numbers, so all get the
       same U_{r+1}, and all stop at the same round: when no input changed by ``tol`` or
       more, or after the last round. Its own column of the last U is its final plan.

    Step k + 1 starts from the last U shifted by one sample (``start``); at step 0 from
    Algorithm 1's centralised solve; an agent with no plans of the step before (started or
    restarted mid-run) from its peers' newest plans, shifted, and the target's inputs for
    its own."""

    def __init__(self, agent):
        self.agent = agent
        self.name = agent.name
        self.i = agent.sub.input_index
        self.N = agent.N
        # the weights' problems compiled to C like the agents' own (a round's combination
        # then costs about what a solve does), each size built now, not mid-run
        cache = jit_cache_dir(agent.s) if agent.s.jit else None
        self.combination = Combination(agent.b, cache)
        for n in range(1, MAX_DIRECTIONS + 1):
            self.combination._solver(n)
        self.last: tuple[int, np.ndarray] | None = None  #: (seq, U) of the newest step
        self.history: list[np.ndarray] = []  #: this step's combined moves

    def start(self, k: int, x, window, disturbance, newest: dict) -> np.ndarray:
        """U_0 of step k (N x 5); ``newest``: each peer's newest plan (name -> PeerPlan)."""
        self.history = []
        if self.last is not None and 0 < k - self.last[0] < self.N:
            return shift_plan(self.last[1], k - self.last[0])
        agent = self.agent
        if k == 0:
            agent.initialise(x, window, disturbance)
        U = np.array(window.u_ref, dtype=float, copy=True)
        for n, sub in SUBSYSTEMS.items():
            pp = newest.get(n)
            if k == 0 and agent.peers_initial:
                U[:, sub.input_index] = agent.peers_initial[n]
            elif pp is not None and 0 <= k - pp.seq < len(pp.u):
                U[:, sub.input_index] = shift_plan(pp.u, k - pp.seq)
        return np.clip(U, -agent.b.umax, agent.b.umax)

    def respond(self, x, U: np.ndarray, window, disturbance):
        """(V, the solver's result, p, J(U)): its best response to U (``window``'s heading
        wrapped to x's), the problem data and the common plans' cost."""
        V, res = self.agent.best_response(x, U, window, disturbance)
        p = self.agent.b.pack(x, U, window, disturbance)
        return V, res, p, self.combination.cost(U, p)

    def rows(self, V: np.ndarray) -> dict:
        """V's columns of the inputs this agent optimises, by subsystem (its message's
        ``response``)."""
        names = {s.input_index: n for n, s in SUBSYSTEMS.items()}
        return {names[j]: V[:, j].copy() for j in self.agent.rows}

    def combine(self, U: np.ndarray, reported: dict, responses: dict, p, tol: float):
        """(U_{r+1}, its cost J, whether the exchange stops): from the common plans U as
        this agent had them, every agent's own column as reported (name -> (N,)) and the
        responses (name -> {subsystem: (N,)}, each the rows that agent optimised)."""
        U = np.array(U, dtype=float, copy=True)
        for n, u in reported.items():
            U[:, SUBSYSTEMS[n].input_index] = u
        cost = self.combination.cost(U, p)
        # a peer that did not report this round is not moved: what it applies (its plans
        # shifted, or the plant's safe hold when it is cut off) is not a partner's to set
        # (moving it, three agents flew a robot cut off from two into a roll-over)
        present = set(reported) | {self.name}
        full = []
        for n in SUBSYSTEMS:  # the same order at every agent
            if n not in responses:
                continue
            V = U.copy()
            for m, u in responses[n].items():
                if m in present:
                    V[:, SUBSYSTEMS[m].input_index] = u
            full.append(V)
        new, cost, _ = self.combination.step(U, full, self.history, p, cost)
        change = float(np.max(np.abs(new - U)))
        self.history.append(new - U)
        return new, cost, tol > 0 and change < tol  # (tol 0: every round, as many as asked)

    def finish(self, k: int, U: np.ndarray) -> None:
        """Step k ends with the common plans U (its own column applied)."""
        self.last = (k, np.array(U, dtype=float, copy=True))
