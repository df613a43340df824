"""The thesis's ADMM (eqs 3.14-3.17) as written, for comparison with the exact methods.

On the scaled problem (:class:`polnlos_opt.problem.ScaledProblem`, f(u) = u^T Q u - 2 b^T u +
y^T y, Q = A^T A + lam diag(d^2), b = A^T y; the thesis does not state units, the scaled ones
keep mu meaningful across scenes), with c = x - z:

    L(x, z, y) = f(x) + mu_k / 2 c^T c - y^T c                                      (3.14)
    x_{k+1} = argmin_x L  <=>  (2Q + mu_k I) x = 2b + mu_k z_k + y_k                 (3.15)
    z_{k+1} = "impose constraints" on x_{k+1}: ConstraintSet.clip (NOT the projection) (3.16)
    y_{k+1} = y_k - mu_k c_{k+1}                                                   (3.17)
    mu_{k+1} = min(beta mu_k, mu_max)

Sign of (3.17): the thesis text prints ``y_{k+1} = y_k + mu_k c_{k+1}``, which with the ``- y^T c``
of (3.14) is an ascent step on the wrong side (dL/dy = -c): on the tiny scene it overflows within
a few dozen iterations. The default ``dual_update="ascent"`` is the multiplier step consistent
with (3.14); ``"as-printed"`` runs the printed sign (expect status "failed").

The z-step clips x itself (3.16 says "impose constraints on x_{k+1}"), not x + y / mu as in
textbook ADMM, so the fixed points need not be optimal: the gap to the optimum is what this
backend is for (it is recorded by the harness, not forced). For the exact set, clip resets s0
into [0, I_max] and shrinks |s| radially to rho s0; for the thesis set it clips s0, s1, s2 (, s3)
one after another (:mod:`polnlos_opt.constraints`).

The Cholesky factor of 2Q + mu I is recomputed whenever mu changes (every iteration until
mu_max). Stopping: |c|_inf <= tol and |z_{k+1} - z_k|_inf <= tol (scaled units, ``options.tol``),
else "max_iter" / "time_limit"; the returned x is always the clipped z (feasible).
Options in ``SolverOptions.extra``: mu0 (1e-3), beta (1.5), mu_max (1e3), dual_update,
blas_threads (1: BLAS threads during the solve; on 2 shared cores a multi-threaded Cholesky was
measured up to 10x slower than a single-threaded one; None = library default).
"""

from __future__ import annotations

import time

import numpy as np

from .admm_linalg import CholeskySolver
from .base import Result, SolverOptions, check, known_options, solve_with, start_clock

NAME = "admm-thesis"
DEFAULTS = {"mu0": 1e-3, "beta": 1.5, "mu_max": 1e3, "dual_update": "ascent", "blas_threads": 1}
DUAL_UPDATES = {"ascent": -1.0, "as-printed": 1.0}


def supports(problem):
    if problem.has_tv:
        return False, "admm-thesis: the thesis's ADMM has no total-variation term; solve TV " \
                      "problems with admm, clarabel or ipopt"
    return True, ""


def _options(options: SolverOptions) -> dict:
    o = known_options(options, "admm-thesis", DEFAULTS)
    check(o["mu0"] > 0 and np.isfinite(o["mu0"]), "mu0", "> 0 and finite", o["mu0"])
    check(o["beta"] >= 1, "beta", ">= 1", o["beta"])
    check(o["mu_max"] >= o["mu0"], "mu_max", f">= mu0 = {o['mu0']}", o["mu_max"])
    check(o["dual_update"] in DUAL_UPDATES, "dual_update", f"one of {sorted(DUAL_UPDATES)}",
          repr(o["dual_update"]))
    return o


def solve(problem, options: SolverOptions) -> Result:
    return solve_with(_solve, problem, options, _options(options))


def _solve(problem, options: SolverOptions, o: dict, build_seconds: float) -> Result:
    sc = problem.scaled
    b = sc.Aty
    K = sc.constraints
    n = sc.n
    sign = DUAL_UPDATES[o["dual_update"]]
    tracer, _, deadline = start_clock(options)
    z = np.zeros(n)
    y = np.zeros(n)
    mu, chol = float(o["mu0"]), CholeskySolver(sc.gram)  # refactorised when mu changes
    status, message, k = "max_iter", "", 0
    c_norm = dz_norm = float("inf")
    with np.errstate(over="ignore", invalid="ignore"):  # divergence is detected below
        for k in range(1, options.max_iter + 1):
            x = chol.solve(2.0 * b + mu * z + y, mu)
            if not np.all(np.isfinite(x)):
                status, message = "failed", f"iterate diverged (non-finite) at iteration {k}"
                break
            z_new = K.clip(x)
            c = x - z_new
            y = y + sign * mu * c
            c_norm = float(np.max(np.abs(c)))
            dz_norm = float(np.max(np.abs(z_new - z)))
            z = z_new
            tracer.maybe(k, z)
            if options.verbose and (k % 50 == 0 or k == 1):
                print(f"admm-thesis {k:6d} f {sc.objective(z):.10e} |c| {c_norm:.2e} "
                      f"|dz| {dz_norm:.2e} mu {mu:.2e}")
            if c_norm <= options.tol and dz_norm <= options.tol:
                status = "optimal"
                break
            if time.perf_counter() > deadline:
                status = "time_limit"
                break
            mu = min(o["beta"] * mu, o["mu_max"])
    tracer.add(z)  # finite: z is the clip of the last finite x
    solve_seconds = time.perf_counter() - tracer.t0
    message = message or (f"admm-thesis {status} after {k} iterations "
                          f"(|c| {c_norm:.2e}, |dz| {dz_norm:.2e})")
    return Result(backend=NAME, x=problem.from_scaled(z), status=status, iterations=k,
                  build_seconds=build_seconds, solve_seconds=solve_seconds,
                  trace=tracer.finish(problem), message=message,
                  info={"c_norm": c_norm, "dz_norm": dz_norm, "mu": mu,
                        "factorisations": chol.factorisations, "dual_update": o["dual_update"],
                        "mu0": o["mu0"], "beta": o["beta"], "mu_max": o["mu_max"]})
