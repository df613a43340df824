"""Certified conic reference: Clarabel (interior point) on the quadratic form.

minimise u^T Q u - 2 (A^T y)^T u  (Q = A^T A + lam diag(d^2), scaled units) subject to, per
pixel, the box on s0 and the Stokes cone (rho s0, s1, s2[, s3]) in SOC, or for the thesis set
|s1| <= rho s0 (two linear rows) and (s0, s1, s2[, s3]) in SOC. Tolerances default to 1e-10
(``options.tol`` is used when tighter). "Almost solved" counts as failure. Provides f* for
relative gaps.
"""

from __future__ import annotations

import time

import clarabel
import numpy as np
import scipy.sparse as sp

from .base import Result, SolverOptions, trace_point

NAME = "clarabel"
REFERENCE_TOL = 1e-10


def supports(problem):
    return True, ""


def conic_constraints(problem):
    """(G, h, cones) with G u + s = h, s in cones, for the problem's constraint set (scaled)."""
    c, L, rho = problem.n_components, problem.n_pixels, problem.rho_max
    n = problem.n
    s0 = np.arange(L) * c
    rows, cols, vals, h = [], [], [], []
    r = 0
    # box: -s0 <= 0 and s0 <= 1
    rows += list(range(r, r + L)); cols += list(s0); vals += [-1.0] * L; h += [0.0] * L; r += L
    rows += list(range(r, r + L)); cols += list(s0); vals += [1.0] * L; h += [1.0] * L; r += L
    cones = [clarabel.NonnegativeConeT(2 * L)]
    if c > 1 and problem.constraints == "thesis":
        for sign in (1.0, -1.0):
            rows += list(range(r, r + L)) * 2
            cols += list(s0 + 1) + list(s0)
            vals += [sign] * L + [-rho] * L
            h += [0.0] * L
            r += L
        cones = [clarabel.NonnegativeConeT(4 * L)]
    if c > 1:
        lead = 1.0 if problem.constraints == "thesis" else rho
        for l in range(L):
            rows += list(range(r, r + c))
            cols += list(range(l * c, l * c + c))
            vals += [-lead] + [-1.0] * (c - 1)
            h += [0.0] * c
            r += c
        cones += [clarabel.SecondOrderConeT(c)] * L
    G = sp.csc_matrix((vals, (rows, cols)), shape=(r, n))
    return G, np.asarray(h, float), cones


def solve(problem, options: SolverOptions) -> Result:
    t0 = time.perf_counter()
    sc = problem.scaled
    P = sp.triu(sp.csc_matrix(2.0 * sc.gram), format="csc")
    q = -2.0 * sc.Aty
    G, h, cones = conic_constraints(problem)
    settings = clarabel.DefaultSettings()
    tol = min(REFERENCE_TOL, options.tol)
    settings.tol_gap_abs = tol
    settings.tol_gap_rel = tol
    settings.tol_feas = tol
    settings.tol_ktratio = min(1e-8, tol)
    settings.max_iter = min(options.max_iter, 500)
    settings.time_limit = float(options.time_limit)
    settings.verbose = options.verbose
    for k, v in options.extra.items():
        setattr(settings, k, v)
    solver = clarabel.DefaultSolver(P, q, G, h, cones, settings)
    build = time.perf_counter() - t0
    t1 = time.perf_counter()
    sol = solver.solve()
    solve_s = time.perf_counter() - t1
    status = str(sol.status)
    mapping = {"Solved": "optimal", "MaxIterations": "max_iter", "MaxTime": "time_limit"}
    st = mapping.get(status, "failed")
    u = np.asarray(sol.x, float)
    if not np.all(np.isfinite(u)) or u.shape != (problem.n,):
        u = np.zeros(problem.n)
        st = "failed"
    return Result(backend=NAME, x=problem.from_scaled(u), status=st, iterations=int(sol.iterations),
                  build_seconds=build, solve_seconds=solve_s,
                  trace=trace_point(problem, problem.from_scaled(u), solve_s) if options.trace else [],
                  message=f"clarabel status {status}",
                  info={"clarabel_status": status, "tol": tol})
