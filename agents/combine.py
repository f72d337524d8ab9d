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


class Combination:
    """The combination of one run's cooperative rounds (``ProblemBuilder`` ``b``: the
    model, the cost and the parameter vector p of every problem)."""

    def __init__(self, b, cache_dir=None):
        self.b = b
        self.N = b.N
        r = b.central_residual()
        z = ca.MX.sym("z", r.size1_in(0))
        p = ca.MX.sym("p", r.size1_in(1))
        rz = r(z, p)
        self._cost = ca.Function("plant_cost", [z, p], [ca.dot(rz, rz)])
        self._residual = r
        self._cache = cache_dir
        self._solvers: dict[int, GaussNewtonSQP] = {}

    def cost(self, U: np.ndarray, p: np.ndarray) -> float:
        """The plant-wide cost J of plans U (N x 5) with the problem data p."""
        return float(self._cost(np.asarray(U, dtype=float).ravel(), p))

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
