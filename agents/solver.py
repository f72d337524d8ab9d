"""Solvers for the bounded nonlinear least-squares problems of the MPC controllers.

Every MPC problem here has the form ``min_z 1/2 |r(z, p)|^2  s.t.  lb <= z <= ub`` with a
residual ``r`` built in CasADi. Two solvers share that interface:

* ``GaussNewtonSQP`` (default, ``--solver sqp``): Gauss-Newton SQP. Each iteration solves
  the *bounded* quadratic model exactly with DAQP (a dual active-set QP solver), then takes
  an Armijo backtracking step on the true cost. A Newton step merely clipped to the box is
  not a QP solution and makes one-shot DMPC oscillate (model.md); this is.
* ``IpoptSolver`` (``--solver ipopt``): CasADi's IPOPT with default options, the reference.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import daqp
import numpy as np


@dataclass
class SolveResult:
    z: np.ndarray  #: the solution
    cost: float  #: 1/2 |r|^2 at the solution
    iterations: int
    status: str  #: "ok", or why not
    solve_ms: float  #: wall time inside solve(), ms


class GaussNewtonSQP:
    """Gauss-Newton SQP with exact box-constrained QP steps (DAQP) and backtracking."""

    name = "sqp"

    def __init__(self, residual: ca.Function, lb, ub, max_iter: int = 8, tol: float = 1e-7):
        z = ca.SX.sym("z", residual.size1_in(0))
        p = ca.SX.sym("p", residual.size1_in(1))
        r = residual(z, p)
        self._rj = ca.Function("rj", [z, p], [r, ca.jacobian(r, z)])
        self._r = ca.Function("r", [z, p], [r])
        self.lb = np.asarray(lb, dtype=float)
        self.ub = np.asarray(ub, dtype=float)
        self.max_iter = max_iter
        self.tol = tol
        self._A = np.zeros((0, len(self.lb)))

    def solve(self, z0, p) -> SolveResult:
        t0 = time.perf_counter()
        z = np.clip(np.asarray(z0, dtype=float), self.lb, self.ub)
        r, J = (np.asarray(v) for v in self._rj(z, p))
        r = r.ravel()
        cost = 0.5 * float(r @ r)
        status, it = "max_iter", 0
        for it in range(1, self.max_iter + 1):
            g = J.T @ r
            H = J.T @ J
            H[np.diag_indices_from(H)] += 1e-9 * (1.0 + np.abs(np.diag(H)))
            d, _, flag, _ = daqp.solve(H, g, self._A, self.ub - z, self.lb - z)
            if flag < 1 or not np.all(np.isfinite(d)):
                status = f"qp_failed({flag})"
                break
            slope = float(g @ d)
            if slope > -1e-14 * (1.0 + cost):
                status = "ok"
                break
            a = 1.0
            while True:
                rn = np.asarray(self._r(z + a * d, p)).ravel()
                cn = 0.5 * float(rn @ rn)
                if cn <= cost + 1e-4 * a * slope or a < 1e-4:
                    break
                a *= 0.5
            step = a * d
            z = np.clip(z + step, self.lb, self.ub)
            r, J = (np.asarray(v) for v in self._rj(z, p))
            r = r.ravel()
            cost = 0.5 * float(r @ r)
            if np.max(np.abs(step)) <= self.tol * (1.0 + np.max(np.abs(z))):
                status = "ok"
                break
        if not (np.all(np.isfinite(z)) and np.isfinite(cost)):
            return SolveResult(np.clip(np.nan_to_num(z0), self.lb, self.ub), np.inf, it, "nan", _ms(t0))
        return SolveResult(z, cost, it, status, _ms(t0))


class IpoptSolver:
    """The same problem through CasADi's IPOPT (default options, output off)."""

    name = "ipopt"

    def __init__(self, residual: ca.Function, lb, ub, max_iter: int = 3000, tol: float = 1e-8):
        z = ca.SX.sym("z", residual.size1_in(0))
        p = ca.SX.sym("p", residual.size1_in(1))
        r = residual(z, p)
        self._solver = ca.nlpsol(
            "mpc",
            "ipopt",
            {"x": z, "p": p, "f": 0.5 * ca.sumsqr(r)},
            {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"},
        )
        self.lb = np.asarray(lb, dtype=float)
        self.ub = np.asarray(ub, dtype=float)

    def solve(self, z0, p) -> SolveResult:
        t0 = time.perf_counter()
        sol = self._solver(x0=np.clip(z0, self.lb, self.ub), p=p, lbx=self.lb, ubx=self.ub)
        st = self._solver.stats()
        z = np.asarray(sol["x"]).ravel()
        ok = st["success"] and np.all(np.isfinite(z))
        status = "ok" if ok else str(st["return_status"])
        if not np.all(np.isfinite(z)):
            z = np.clip(np.nan_to_num(z0), self.lb, self.ub)
        return SolveResult(z, float(sol["f"]), int(st.get("iter_count", 0)), status, _ms(t0))


SOLVERS = {"sqp": GaussNewtonSQP, "ipopt": IpoptSolver}


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3
