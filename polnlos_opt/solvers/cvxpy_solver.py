"""CVXPY, the usual modelling route, in two formulations on two conic solvers.

An optional dependency (``pip install 'polnlos-opt[cvxpy]'``: cvxpy with Clarabel and SCS);
without it every formulation is ``unsupported`` with that instruction.

* ``natural-clarabel``, ``natural-scs``: what a user writes first, in the problem's own units
  and with the solver's default settings::

      x = cp.Variable(n); X = cp.reshape(x, (L, c), order="C")
      minimise cp.sum_squares(A @ x - y) + lam * cp.sum_squares(cp.multiply(d, x))
      s.t. 0 <= X[:, 0] <= I_max, cp.SOC(rho * X[:, 0], X[:, 1:], axis=1)

  (thesis set: |s1| <= rho s0 and cp.SOC(X[:, 0], X[:, 1:], axis=1)). CVXPY moves the m
  residuals into a second-order cone of size m + 2 and hands the solver A itself; the
  solvers' default tolerances (Clarabel 1e-8, SCS 1e-4) are relative to the objective
  without y^T y, which a low-residual problem cancels almost entirely, so a "solved" status
  can be far from the optimum (results/formulations.md).
* ``reduced-clarabel``, ``reduced-scs``: the scaled problem (||A_hat||_2 = 1) through the
  low-rank factor of :mod:`.lowrank`, A^T A ~ R^T R (r x n, truncated where its bound on the
  objective change stays below the tolerance's share, recorded as
  ``info["truncation_bound_rel"]``), f ~ ||R u - b||^2 + lam ||d u||^2 + (y^T y - ||b||^2)
  with R^T b = A^T y: the R u - Q^T y of a QR of A, r rows instead of m; the solvers'
  tolerances are set to ``options.tol`` (Clarabel tol_gap_abs / rel and tol_feas; SCS
  eps_abs / rel).

Status: CVXPY's ``optimal`` -> optimal; ``user_limit`` or ``optimal_inaccurate`` at the iteration
cap -> max_iter, at the time limit -> time_limit, else failed (a near miss is no claim);
others -> failed. ``time_limit`` and ``max_iter`` go to the solver (Clarabel time_limit / max_iter,
SCS time_limit_secs / max_iters); ``build_seconds`` covers building the CVXPY problem and
its compilation (``compilation_time``), ``solve_seconds`` the rest. Total variation is not
written for these rows (``unsupported``). ``options.extra`` is passed to the solver as
keyword settings.
"""

from __future__ import annotations

import importlib.util
import time

import numpy as np

from . import resolve_formulation
from .base import Result, SolverOptions, trace_point

NAME = "cvxpy"
INSTALL = "pip install 'polnlos-opt[cvxpy]' (cvxpy, with the Clarabel and SCS solvers)"


def _missing(formulation: str) -> str | None:
    """Why the formulation cannot run here (a library missing), or None."""
    if importlib.util.find_spec("cvxpy") is None:
        return f"cvxpy:{formulation}: cvxpy is not installed; {INSTALL}"
    solver = formulation.split("-")[-1]
    if importlib.util.find_spec(solver) is None:
        return f"cvxpy:{formulation}: the {solver} solver is not installed; {INSTALL}"
    return None


def supports(problem):
    return supports_formulation(problem, NAME, "")


def supports_formulation(problem, name: str, formulation: str):
    formulation = formulation or resolve_formulation(NAME)
    why = _missing(formulation)
    if why:
        return False, why
    if problem.has_tv:
        return False, f"cvxpy:{formulation}: total variation is not written for the cvxpy rows"
    return True, ""


def _cone_constraints(cp, x, c: int, L: int, rho: float, s0_max: float, constraints: str):
    X = cp.reshape(x, (L, c), order="C")
    s0 = X[:, 0]
    cons = [s0 >= 0, s0 <= s0_max]
    if c == 1:
        return cons
    if constraints == "exact":
        return cons + [cp.SOC(rho * s0, X[:, 1:], axis=1)]
    return cons + [cp.abs(X[:, 1]) <= rho * s0, cp.SOC(s0, X[:, 1:], axis=1)]


def _reduced_factor(sc, tol: float):
    """(R (r, n), b (r,), constant, info) with u^T A^T A u - 2 q^T u + y^T y ~
    ||R u - b||^2 + constant (A^T A ~ R^T R truncated at the tolerance, :mod:`.lowrank`)."""
    import scipy.linalg as sla

    from .lowrank import capped_factor, trace_tolerance

    u0 = np.tile([0.5] + [0.0] * (sc.constraints.c - 1), sc.n // sc.constraints.c)
    trace_tol = trace_tolerance(sc, u0, tol)
    R, remainder = capped_factor(sc, trace_tol, 1.0, high_rank=True)
    if R is None or R.shape[0] == 0:
        raise ValueError("the Gram factor has rank 0")
    b = sla.lstsq(R.T, sc.Aty)[0]  # R^T b = q (q lies in the row space of A)
    return R, b, float(sc.yty - b @ b), {"rank": int(R.shape[0]), "remainder_trace": remainder,
                                          "trace_tol": trace_tol}


def _settings(solver: str, options: SolverOptions, natural: bool, time_limit: float) -> dict:
    if solver == "clarabel":
        s = {"max_iter": int(min(options.max_iter, 10 ** 6)), "time_limit": float(time_limit)}
        if not natural:
            tol = float(options.tol)
            s.update(tol_gap_abs=tol, tol_gap_rel=tol, tol_feas=tol)
    else:
        s = {"max_iters": int(options.max_iter), "time_limit_secs": float(time_limit)}
        if not natural:
            s.update(eps_abs=float(options.tol), eps_rel=float(options.tol))
    s.update(options.extra)
    return s


def solve(problem, options: SolverOptions) -> Result:
    import cvxpy as cp

    formulation = resolve_formulation(NAME, options.formulation)
    kind, solver = formulation.split("-")
    natural = kind == "natural"
    t0 = time.perf_counter()
    n, c, L = problem.n, problem.n_components, problem.n_pixels
    info = {"formulation": formulation}
    if natural:
        x = cp.Variable(n)
        d = np.asarray(problem.tikhonov_diag, float)
        objective = cp.sum_squares(problem.A @ x - problem.y) + \
            float(problem.lam) * cp.sum_squares(cp.multiply(d, x))
        cons = _cone_constraints(cp, x, c, L, problem.rho_max, problem.I_max, problem.constraints)
        const = 0.0
    else:
        sc = problem.scaled
        R, b, const, factor_info = _reduced_factor(sc, float(options.tol))
        info.update(factor_info)
        x = cp.Variable(n)
        objective = cp.sum_squares(R @ x - b)
        if sc.lam > 0:
            objective = objective + float(sc.lam) * cp.sum_squares(cp.multiply(sc.d, x))
        cons = _cone_constraints(cp, x, c, L, problem.rho_max, 1.0, problem.constraints)
    prob = cp.Problem(cp.Minimize(objective), cons)
    setup = time.perf_counter() - t0
    remaining = max(float(options.time_limit) - setup, 1e-3)
    settings = _settings(solver, options, natural, remaining)
    info["settings"] = {k: v for k, v in settings.items()}
    t1 = time.perf_counter()
    status_text = "not solved"
    try:
        prob.solve(solver=cp.CLARABEL if solver == "clarabel" else cp.SCS,
                   verbose=bool(options.verbose), **settings)
        status_text = str(prob.status)
    except cp.error.SolverError as e:
        status_text = f"solver error: {e}"
    elapsed = time.perf_counter() - t1
    compile_s = float(getattr(prob, "compilation_time", 0.0) or 0.0)
    value = x.value
    if value is None or not np.all(np.isfinite(value)):
        xs = np.full(n, np.nan)
    else:
        xs = np.asarray(value, float).ravel()
        xs = xs if natural else problem.from_scaled(xs)
    stats = prob.solver_stats
    iterations = int(getattr(stats, "num_iters", 0) or 0) if stats is not None else 0
    if status_text == cp.OPTIMAL:
        status = "optimal"
    elif status_text in (cp.USER_LIMIT, cp.OPTIMAL_INACCURATE) and \
            iterations >= int(options.max_iter):
        status = "max_iter"
    elif status_text in (cp.USER_LIMIT, cp.OPTIMAL_INACCURATE) and \
            setup + elapsed >= 0.95 * float(options.time_limit):
        status = "time_limit"
    else:
        status = "failed"
    info.update(cvxpy_status=status_text, objective_reported=(
        float(prob.value) + const if prob.value is not None else float("nan")),
        compilation_seconds=compile_s)
    build = setup + compile_s
    solve_s = max(elapsed - compile_s, 0.0)
    x_out = problem.project(xs) if np.all(np.isfinite(xs)) else xs
    if np.all(np.isfinite(xs)):
        info["projection_shift"] = float(np.max(np.abs(x_out - xs)) / problem.I_max)
        if not natural:
            from .lowrank import truncation_bound

            info.update(truncation_bound(info["remainder_trace"], problem.scaled,
                                         problem.to_scaled(x_out)))
    return Result(backend=NAME, x=x_out, status=status, iterations=iterations,
                  build_seconds=build, solve_seconds=solve_s,
                  trace=trace_point(problem, x_out, solve_s) if options.trace else [],
                  message=f"cvxpy {formulation}: {status_text}", info=info)


__all__ = ["solve", "supports", "supports_formulation"]
