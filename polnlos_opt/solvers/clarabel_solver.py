"""Certified conic reference: Clarabel (interior point) on the quadratic form.

minimise u^T Q u - 2 (A^T y)^T u  (Q = A^T A + lam diag(d^2), scaled units) subject to, per
pixel, the box on s0 and the Stokes cone (rho s0, s1, s2[, s3]) in SOC, or for the thesis set
|s1| <= rho s0 (two linear rows) and (s0, s1, s2[, s3]) in SOC. Tolerances default to 1e-10
(``options.tol`` is used when tighter). "Almost solved" counts as failure. Provides f* for
relative gaps.

TV problems: the conic epigraph, one variable t_g per TV group with (t_g, (op u)_g) in SOC(3)
and tv_hat sum t added to the objective. Clarabel's own gap is relative to its objective,
which leaves out y^T y; so a TV solve is certified on the full objective instead: the dual
of its TV cones is the TV dual p of :func:`polnlos_opt.problem.core.dual_gap`, and the
returned ``info["certified_gap"]`` is (f(u) - L(u, p)) / f(u). Status is ``optimal`` only if
that gap is <= max(``options.tol``, ``CERTIFY_FLOOR``) and Clarabel solved it; when the
first solve misses the floor, up to ``MAX_POLISH`` polish solves follow, each in the step
from the best solution so far (:func:`_shifted_polish`; "AlmostSolved" accepted, since the
certificate is checked independently).
"""

from __future__ import annotations

import time

import clarabel
import numpy as np
import scipy.sparse as sp

from ..problem import constraints, core
from .base import Result, SolverOptions, trace_point

NAME = "clarabel"
REFERENCE_TOL = 1e-10
#: the certified full-objective gap a TV solve must reach to count as optimal: Clarabel's
#: tolerance is relative to its objective without y^T y, and at REFERENCE_TOL the full-objective
#: certificate measured 2e-9 to 2e-8 on small TV problems
CERTIFY_FLOOR = 1e-7


def supports(problem):
    return True, ""


def tv_epigraph(problem, G: sp.spmatrix, h: np.ndarray, cones: list):
    """Append the TV epigraph: variables t (one per TV group) after u, rows
    (t_g, (op u)_g) in SOC(3); returns (G, h, cones, number of t)."""
    op = sp.csc_matrix(problem.scaled.tv_op)
    n_t = op.shape[0] // 2
    groups = np.arange(n_t)
    t_rows = sp.csc_matrix((-np.ones(n_t), (3 * groups, groups)), shape=(3 * n_t, n_t))
    spread = sp.csc_matrix((np.ones(2 * n_t), (np.column_stack([3 * groups + 1,
                                                                3 * groups + 2]).ravel(),
                                               np.arange(2 * n_t))), shape=(3 * n_t, 2 * n_t))
    G_tv = sp.hstack([-(spread @ op), t_rows], format="csc")
    G = sp.vstack([sp.hstack([G, sp.csc_matrix((G.shape[0], n_t))]), G_tv], format="csc")
    return G, np.concatenate([h, np.zeros(3 * n_t)]), cones + [clarabel.SecondOrderConeT(3)] * n_t, n_t


def upper_csc(Q: np.ndarray, scale: float = 1.0) -> sp.csc_matrix:
    """The upper triangle of ``scale`` Q (symmetric, dense (n, n)) as CSC, built column by
    column from Q's rows (column j of the upper triangle is row j's first j + 1 entries): no
    dense or COO temporaries, 12 bytes per stored entry; exact zeros dropped."""
    n = Q.shape[0]
    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.arange(1, n + 1), out=indptr[1:])
    idx_type = np.int32 if indptr[-1] < 2 ** 31 else np.int64
    indices = np.empty(indptr[-1], idx_type)
    data = np.empty(indptr[-1])
    rows = np.arange(n, dtype=idx_type)
    for j in range(n):
        a, b = indptr[j], indptr[j + 1]
        indices[a:b] = rows[:j + 1]
        np.multiply(Q[j, :j + 1], scale, out=data[a:b])
    P = sp.csc_matrix((data, indices, indptr.astype(idx_type)), shape=(n, n))
    P.eliminate_zeros()
    return P


STATUS_MAP = {"Solved": "optimal", "MaxIterations": "max_iter", "MaxTime": "time_limit"}
#: second, tighter solve of a TV problem whose certificate missed CERTIFY_FLOOR; its
#: "AlmostSolved" is accepted when the certificate then passes
SHIFT_TOL = 1e-10  #: the polish around the first solution (_shifted_polish): Solved, not stalled
#: polish solves at most, each from the best point so far: whether one stalls is sensitive to
#: rounding (the same start to 1e-16 gave Solved at gap 1.7e-8 and AlmostSolved at 7.1e-7)
MAX_POLISH = 3


def _clarabel(P, q, G, h, cones, options: SolverOptions, tol: float, time_limit: float):
    settings = clarabel.DefaultSettings()
    settings.tol_gap_abs = tol
    settings.tol_gap_rel = tol
    settings.tol_feas = tol
    settings.tol_ktratio = min(1e-8, tol)
    settings.max_iter = min(options.max_iter, 500)
    settings.time_limit = float(time_limit)
    settings.verbose = options.verbose
    for k, v in options.extra.items():
        setattr(settings, k, v)
    sol = clarabel.DefaultSolver(P, q, G, h, cones, settings).solve()
    return sol, str(sol.status)


class _Shifted:
    """A solve around x0 seen as one of the original problem (x, z, obj_val, iterations)."""

    def __init__(self, sol, x0, obj0, iterations0):
        self.x = x0 + np.asarray(sol.x, float)
        self.z = np.asarray(sol.z, float)
        self.obj_val = obj0 + float(sol.obj_val)
        self.iterations = iterations0 + int(sol.iterations)


def _shifted_polish(P, q, G, h, cones, options: SolverOptions, sol, time_limit: float):
    """One more solve in the step d from the first solution x0 (minimise d^T P d / 2 +
    grad(x0)^T d, G d + s = h - G x0), at ``SHIFT_TOL``. Clarabel's gap is relative to its
    own objective, which leaves out y^T y: a TV problem's objective u^T Q u - 2 b^T u is
    about -y^T y, so its relative tolerance is an absolute error of tol y^T y, far above the
    full objective's share when the fit is good; around x0 the objective is small and
    ``SHIFT_TOL`` is nearly absolute (measured on glossy-close, smiley, TV 1e-5: the certified
    gap went from 7.4e-7, where a re-solve at tol 1e-12 stalled, to 1.7e-8)."""
    x0 = np.asarray(sol.x, float)
    Px0 = P @ x0 + P.T @ x0 - P.diagonal() * x0  # P holds the upper triangle
    obj0 = 0.5 * float(x0 @ Px0) + float(q @ x0)
    sol2, status = _clarabel(P, q + Px0, G, h - G @ x0, cones, options, SHIFT_TOL, time_limit)
    return _Shifted(sol2, x0, obj0, int(sol.iterations)), status


def _tv_dual(sol, n_t: int) -> np.ndarray:
    """The TV dual p (scaled units) of the TV cones' duals: p = -z_D (stationarity in u)."""
    z = np.asarray(sol.z, float)[-3 * n_t:].reshape(n_t, 3)
    return -z[:, 1:].ravel()


def _tv_certificate(sc, sol, u, n_t: int) -> float:
    """Certified relative gap on the full objective from the TV cones' duals (p = -z)."""
    cert, f = core.dual_gap(sc, u, _tv_dual(sol, n_t))
    return cert / max(f, core.GAP_FLOOR * sc.yty, np.finfo(float).tiny)


def solve(problem, options: SolverOptions) -> Result:
    t0 = time.perf_counter()
    sc = problem.scaled
    P = upper_csc(sc.gram, 2.0)
    q = -2.0 * sc.Aty
    G, h, cones = constraints.conic_constraints(problem.n_components, problem.n_pixels,
                                                problem.rho_max, problem.constraints)
    n_t = 0
    if sc.has_tv:
        G, h, cones, n_t = tv_epigraph(problem, G, h, cones)
        P = sp.block_diag([P, sp.csc_matrix((n_t, n_t))], format="csc")
        q = np.concatenate([q, np.full(n_t, sc.tv_weight)])
    tol = min(REFERENCE_TOL, options.tol)
    build = time.perf_counter() - t0
    t1 = time.perf_counter()
    sol, status = _clarabel(P, q, G, h, cones, options, tol, options.time_limit)
    st = STATUS_MAP.get(status, "failed")
    u = np.asarray(sol.x, float)[:problem.n]
    info = {"clarabel_status": status, "tol": tol}
    message = f"clarabel status {status}"
    if not np.all(np.isfinite(u)) or u.shape != (problem.n,):
        u = np.zeros(problem.n)
        st = "failed"
    elif sc.has_tv:
        floor = max(options.tol, CERTIFY_FLOOR)
        gap = _tv_certificate(sc, sol, u, n_t)
        polishes = []
        while st in ("optimal", "failed") and not gap <= floor and len(polishes) < MAX_POLISH \
                and time.perf_counter() - t1 < options.time_limit:
            sol2, status2 = _shifted_polish(P, q, G, h, cones, options, sol,
                                            options.time_limit - (time.perf_counter() - t1))
            u2 = np.asarray(sol2.x, float)[:problem.n]
            gap2 = _tv_certificate(sc, sol2, u2, n_t) if np.all(np.isfinite(u2)) else np.inf
            polishes.append((status2, gap2))
            if not gap2 < gap:
                break
            sol, u, gap, status = sol2, u2, gap2, status2
            message = (f"clarabel status {status} ({len(polishes)} polish solve"
                       f"{'s' if len(polishes) > 1 else ''} around the solution)")
            st = "optimal" if gap <= floor and status in ("Solved", "AlmostSolved") else "failed"
        if polishes:
            info["polishes"] = [{"status": a, "certified_gap": b} for a, b in polishes]
        info["certified_gap"] = gap
        info["tv_dual"] = _tv_dual(sol, n_t)  #: for the independent certificate (scaled units)
        info["epigraph_objective_scaled"] = float(sol.obj_val) + sc.yty
        message += f", certified gap {gap:.2e}"
        if st == "optimal" and not gap <= floor:
            st = "failed"
        if st == "failed":
            message += f" (needs <= {floor:.0e})"
    solve_s = time.perf_counter() - t1
    return Result(backend=NAME, x=problem.from_scaled(u), status=st, iterations=int(sol.iterations),
                  build_seconds=build, solve_seconds=solve_s,
                  trace=trace_point(problem, problem.from_scaled(u), solve_s) if options.trace else [],
                  message=message, info=info)
