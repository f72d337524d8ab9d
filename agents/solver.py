"""Solvers for the bounded nonlinear least-squares problems of the MPC controllers.

Every MPC problem here has the form ``min_z 1/2 |r(z, p)|^2  s.t.  lb <= z <= ub`` with a
residual ``r`` built in CasADi. Two solvers share that interface:

* ``GaussNewtonSQP`` (default, ``--solver sqp``): Gauss-Newton SQP. Each iteration solves
  the *bounded* quadratic model exactly with DAQP (a dual active-set QP solver), then takes
  an Armijo backtracking step on the true cost. A Newton step merely clipped to the box is
  not a QP solution and made one-shot DMPC oscillate in a prototype; this is.
* ``IpoptSolver`` (``--solver ipopt``): CasADi's IPOPT with default options, the reference.
"""

from __future__ import annotations

import fcntl
import hashlib
import math
import os
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import daqp
import numpy as np

from .cfun import CompiledFunction

#: flags for the machine's C compiler; -O1 compiles the generated MPC code ~1.5x faster
#: than -O2 and runs as fast (measured)
CFLAGS = ("-O1", "-shared", "-fPIC")


#: solver statuses whose solution is applied (ours, then IPOPT's return_status names)
USABLE_STATUSES = frozenset(
    {
        "ok",
        "max_iter",
        "Solved_To_Acceptable_Level",
        "Maximum_Iterations_Exceeded",
        "Maximum_CpuTime_Exceeded",
        "Maximum_WallTime_Exceeded",
    }
)


@dataclass
class SolveResult:
    z: np.ndarray  #: the solution
    cost: float  #: 1/2 |r|^2 at the solution
    iterations: int
    status: str  #: "ok", or why not
    solve_ms: float  #: wall time inside solve(), ms

    @property
    def usable(self) -> bool:
        """A solution to apply: finite, and the solver converged or stopped at its
        iteration/time cap (the SQP's real-time iteration budget). A failed QP, NaN or an
        infeasible/errored IPOPT solve is not: the controller then falls back."""
        return (
            bool(np.all(np.isfinite(self.z)))
            and math.isfinite(self.cost)
            and self.status in USABLE_STATUSES
        )


def compiled_library(src: Path, cache: Path, flags=CFLAGS) -> Path | None:
    """``src`` (generated C) compiled by the machine's compiler to a shared library in
    ``cache``, named by a hash of the source, the flags and CasADi's version, so that only
    the first run of a configuration compiles; None if no compiler works."""
    return library(src.stem, src.read_bytes(), cache, lambda _tmp: src, flags)


def library(stem: str, material: bytes, cache: Path, generate, flags=CFLAGS) -> Path | None:
    """The shared library ``stem`` in ``cache``, named by a hash of ``material`` (what
    determines its code: the source, or the functions' own serialised graphs), the flags
    and CasADi's version; on a miss ``generate(tmp)`` writes its C source into the
    directory ``tmp`` and returns its path, which the machine's compiler builds. None if no
    compiler works. Compiled under a lock of its own and written to a temporary name, then
    renamed: of the processes that need the same library at once, one compiles and the
    others wait for it (a lock dies with its holder: a killed compile frees it)."""
    blob = material + " ".join(flags).encode() + ca.__version__.encode()
    so = cache / f"{stem}-{hashlib.sha256(blob).hexdigest()[:20]}.so"
    if so.is_file():
        return so
    cache.mkdir(parents=True, exist_ok=True)
    with open(cache / f".{so.name}.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if so.is_file():
            return so
        part = cache / f".{so.name}.{os.getpid()}.part"
        with tempfile.TemporaryDirectory() as tmp:
            try:
                src = generate(Path(tmp))
                subprocess.run(
                    [os.environ.get("CC", "cc"), *flags, str(src), "-o", str(part), "-lm"],
                    check=True,
                    capture_output=True,
                    timeout=1800,
                )
            except (OSError, subprocess.SubprocessError):
                part.unlink(missing_ok=True)
                return None
        os.replace(part, so)
    return so


def compile_functions(name: str, functions, cache_dir: str | Path | None):
    """The CasADi functions compiled to C (``library``) and loaded back through ctypes
    (``CompiledFunction``). Returns the interpreted functions unchanged if ``cache_dir``
    is None or no compiler works. The library is named by the functions' serialised
    graphs: generating their C (most of an agent's start-up) is done only to compile it."""
    if cache_dir is None:
        return [f.expand() for f in functions]  # SX evaluates ~5x faster than MX

    def generate(tmp: Path) -> Path:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in functions:
            cg.add(f)
        cg.generate(str(tmp) + os.sep)
        return tmp / f"{name}.c"

    graphs = "\n".join(f.serialize() for f in functions).encode()
    so = library(name, graphs, Path(cache_dir), generate)
    if so is None:
        return [f.expand() for f in functions]
    out = []
    for f in functions:
        shapes = [f.size_out(i) for i in range(f.n_out())]
        # outputs stay 2-D (a one-column Jacobian, N = 1, is still a matrix)
        out.append(
            CompiledFunction(str(so), f.name(), [f.numel_in(i) for i in range(f.n_in())], shapes)
        )
    return out


class GaussNewtonSQP:
    """Gauss-Newton SQP with exact box-constrained QP steps (DAQP) and backtracking."""

    name = "sqp"

    def __init__(
        self, residual: ca.Function, lb, ub, max_iter: int = 8, tol: float = 1e-9, cache_dir=None
    ):
        z = residual.mx_in(0)
        p = residual.mx_in(1)
        r = residual(z, p)
        rj = ca.Function(f"{residual.name()}_rj", [z, p], [r, ca.densify(ca.jacobian(r, z))])
        rr = ca.Function(f"{residual.name()}_r", [z, p], [r])
        self._rj, self._r = compile_functions(residual.name(), [rj, rr], cache_dir)
        self.lb = np.asarray(lb, dtype=float)
        self.ub = np.asarray(ub, dtype=float)
        self.max_iter = max_iter
        self.tol = tol
        self._A = np.zeros((0, len(self.lb)))

    def solve(self, z0, p) -> SolveResult:
        """Minimise 1/2 |r(z, p)|^2 on the box from z0 (clipped into it). A state far out
        of the model's domain (a robot rolling over) can overflow the cost: that is no
        warning on stderr but what the status and the caller's checks already report."""
        with np.errstate(over="ignore", invalid="ignore"):
            return self._solve(z0, p)

    def _solve(self, z0, p) -> SolveResult:
        t0 = time.perf_counter()
        lb, ub = self.lb, self.ub
        z = np.clip(np.asarray(z0, dtype=float), lb, ub)
        cost = None
        status, it = "max_iter", 0
        while it < self.max_iter:
            it += 1
            r, J = (np.asarray(v) for v in self._rj(z, p))  # views of the compiled buffers
            r = r.ravel()
            if cost is None:
                cost = 0.5 * float(r @ r)
            g = J.T @ r
            H = J.T @ J
            H.flat[:: H.shape[0] + 1] += 1e-9 * (1.0 + H.diagonal())
            d, _, flag, _ = daqp.solve(H, g, self._A, ub - z, lb - z)
            if flag < 1 or not np.all(np.isfinite(d)):
                status = f"qp_failed({flag})"
                break
            slope = float(g @ d)
            if slope > -self.tol * (1.0 + cost):  # no descent left: stationary on the box
                status = "ok"
                break
            a = 1.0
            while True:  # Armijo backtracking on the true cost
                rn = np.asarray(self._r(z + a * d, p)).ravel()
                cn = 0.5 * float(rn @ rn)
                decrease = cn <= cost + 1e-4 * a * slope
                if decrease or a < 1e-4:
                    break
                a *= 0.5
            if not decrease:  # no step decreases the cost: not a solution to apply
                status = "line_search"
                break
            z = np.clip(z + a * d, lb, ub)
            cost_old, cost = cost, cn
            if cost_old - cost <= self.tol * (1.0 + cost_old):
                status = "ok"
                break
        if cost is None or not (np.all(np.isfinite(z)) and np.isfinite(cost)):
            return SolveResult(
                np.clip(np.nan_to_num(np.asarray(z0, dtype=float)), lb, ub),
                np.inf,
                it,
                "nan",
                _ms(t0),
            )
        return SolveResult(z, cost, it, status, _ms(t0))


#: flags for IPOPT's generated NLP functions: the exact Hessian of a horizon's rollout is
#: megabytes of straight-line C, which -O1 took 5 min to compile for one subsystem here
#: and -O0 6 s (its speed: ``bench.speed`` part 1)
IPOPT_CFLAGS = ("-O0", "-shared", "-fPIC")


class IpoptSolver:
    """The same problem through CasADi's IPOPT (default options, output off). With
    ``cache_dir`` its NLP functions (cost, gradient, Hessian of the Lagrangian) run as C
    generated by CasADi and compiled once (``compiled_library``), not interpreted: the
    same solver, so a comparison with the compiled SQP compares algorithms, not
    interpreters. ``compiled`` says which it got."""

    name = "ipopt"
    OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}

    def __init__(
        self, residual: ca.Function, lb, ub, max_iter: int = 3000, tol: float = 1e-8, cache_dir=None
    ):
        z = residual.mx_in(0)
        p = residual.mx_in(1)
        r = residual(z, p)
        nlp = {"x": z, "p": p, "f": 0.5 * ca.sumsqr(r)}
        self._solver = ca.nlpsol("mpc", "ipopt", nlp, {"expand": True, **self.OPTIONS})
        self.compiled = False
        if cache_dir is not None:
            with tempfile.TemporaryDirectory() as tmp:
                name = f"ipopt_{residual.name()}"
                cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
                cg.add(self._solver.oracle())  # "nlp", and what IPOPT calls: nlp_f, ...
                for f in self._solver.get_function():
                    cg.add(self._solver.get_function(f))
                cg.generate(tmp + os.sep)
                so = compiled_library(Path(tmp) / f"{name}.c", Path(cache_dir), IPOPT_CFLAGS)
            if so is not None:
                self._solver = ca.nlpsol("mpc", "ipopt", str(so), self.OPTIONS)
                self.compiled = True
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
