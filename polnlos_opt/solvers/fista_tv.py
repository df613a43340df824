"""``fista``: FISTA on the data term with a warm-started dual (Beck-Teboulle) prox of TV and
the Stokes cone (Beck & Teboulle, IEEE TIP 18, 2009: FGP for the constrained TV denoising
step), with O'Donoghue-Candes gradient restarts.

Scaled problem: minimise g(u) + h(u), g(u) = u^T Q u - 2 b^T u + y^T y (smooth, Lipschitz
gradient L = 2 ||Q||_2), h(u) = tv_hat TV(u) + i_K(u). An outer step from the extrapolated
point y is the prox of h / L at v = y - grad g(y) / L,

    u+ = argmin_{u in K} (1/2) ||u - v||^2 + mu TV(u),   mu = tv_hat / L,

solved on its dual (r in unit discs per TV group, u(r) = P_K(v - mu op^T r)) by
``inner`` accelerated projected-gradient steps of length 1 / (8 mu) (||op||^2 <= 8), started
from the previous outer step's r (the warm start that makes a few inner steps enough). The
outer sequence restarts its momentum when (y - u+)^T (u+ - u) > 0. The answer's TV dual is
tv_hat r; the run is judged as admm's and pdhg's (:mod:`.tv_polish`): the certificate the
verdict computes at the feasible u+ with that dual (the Lagrangian bound at u+ itself, so
first order in its distance to the optimum), the active-set Newton polish below 1e-3, the run
stopping when the verdict's computation confirms <= ``options.tol``. A first-order method
on g itself: its rate depends on L / (the smallest curvature the data give), which on these
LTMs is ~1e8 (Q's eigenvalues span 1 .. 1e-8); measured beside admm and pdhg in
results/tv_solvers.md. Without TV the prox is the projection (accelerated projected
gradient) and the certificate the Frank-Wolfe bound at u. Options (``extra``): x0, inner,
restart, polish, blas_threads, check_every.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from ..problem.regularisers import group_norms, project_groups
from .admm_parts import projector, start_point
from .base import Result, SolverOptions, check, known_options, solve_with, start_clock
from .tv_polish import certified_gap
from .tv_run import Finisher, dense_supports, tv_result

NAME = "fista"
DEFAULTS = {"x0": None, "inner": 10, "restart": True, "polish": True, "blas_threads": 1,
            "check_every": 10}


def supports(problem):
    return dense_supports(problem, "fista", "quadratic form")


def _options(options: SolverOptions) -> dict:
    o = known_options(options, "fista", DEFAULTS)
    for key in ("inner", "check_every"):
        check(not isinstance(o[key], bool) and isinstance(o[key], int) and o[key] >= 1, key,
              "an integer >= 1", repr(o[key]))
    return o


def solve(problem, options: SolverOptions) -> Result:
    return solve_with(_solve, problem, options, _options(options))


def _solve(problem, options, o, build_seconds) -> Result:
    sc = problem.scaled
    Q, b = sc.gram, sc.Aty
    tv = float(sc.tv_weight) if sc.has_tv else 0.0
    project = projector(sc.constraints)
    op = sp.csr_matrix(sc.tv_op) if sc.has_tv else sp.csr_matrix((0, sc.n))
    opT = sp.csr_matrix(op.T)
    L = 2.0 * (1.0 + sc.lam * float(np.max(sc.d ** 2)))  # ||A_hat||_2 = 1 by the scaling
    mu = tv / L
    step = 1.0 / (8.0 * mu) if mu > 0 else 0.0
    inner = o["inner"] if sc.has_tv else 0
    tracer, t0, deadline = start_clock(options)
    u = start_point(problem, o["x0"], project)
    y, t_mom = u.copy(), 1.0
    r = np.zeros(op.shape[0])
    finish = Finisher(problem, options.tol, deadline, enabled=bool(o["polish"]) and sc.has_tv)
    status, k, own, restarts = "max_iter", 0, float("inf"), 0
    history = []
    for k in range(1, options.max_iter + 1):
        v = y - (2.0 / L) * (Q @ y - b)
        # the prox by FGP on the dual, warm-started from the last step's r
        s, r_prev, t_in = r.copy(), r, 1.0
        for _ in range(inner):
            w = project(v - mu * (opT @ s))
            r_new = project_groups(s + step * (op @ w), 1.0)
            t_next = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t_in * t_in))
            s = r_new + ((t_in - 1.0) / t_next) * (r_new - r_prev)
            r_prev, t_in = r_new, t_next
        r = r_prev
        u_new = project(v - mu * (opT @ r))
        if o["restart"] and float((y - u_new) @ (u_new - u)) > 0:
            t_mom, restarts = 1.0, restarts + 1
        t_next = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t_mom * t_mom))
        y = u_new + ((t_mom - 1.0) / t_next) * (u_new - u)
        u, t_mom = u_new, t_next
        tracer.maybe(k, u)
        if k % o["check_every"] == 0 or k == options.max_iter:
            p_tv = project_groups(tv * r, tv)
            own = certified_gap(sc, u, p_tv, exact=False)[0]
            history.append((k, time.perf_counter() - t0, own))
            if options.verbose:
                print(f"fista {k:6d} certificate {own:.2e}")
            if finish.offer(u, p_tv, None, group_norms(r) < 1 - 1e-12, own):
                status = "optimal"
                break
        if time.perf_counter() > deadline:
            status = "time_limit"
            break
    p_tv = project_groups(tv * r, tv)
    u_best, p_best, _, gap = finish.final(u, p_tv, None,
                                          certified_gap(sc, u, p_tv, exact=False)[0])
    info = {"certified_gap": gap, "tv_dual": p_best, "dual_point": None, "lipschitz": L,
            "restarts": restarts, "inner": o["inner"], **finish.info(), "history": history}
    return tv_result(NAME, "fista", problem, (status, k, u_best, u, gap), tracer, finish,
                     build_seconds, info)
