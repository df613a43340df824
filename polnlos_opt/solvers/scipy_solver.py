"""SciPy backends: ``lsq_linear`` for box-only models, ``trust-constr`` for the Stokes cones.

Both work on the scaled problem (:attr:`Problem.scaled`, u = x / I_max).

* n_components == 1 (intensity, known-angle; K is the box 0 <= u <= 1): bounded linear least
  squares on the stacked system [A_hat; sqrt(lam) diag(d)] u ~ [y_hat; 0] by
  :func:`scipy.optimize.lsq_linear`, method "bvls" (active set, exact at termination) for
  n <= :data:`BVLS_MAX_UNKNOWNS`, else "trf". ``options.tol`` is its ``tol`` (bvls: relative
  change of the cost and first-order optimality; trf: the same plus the step), ``max_iter`` its
  ``max_iter``. lsq_linear has no callback, so ``time_limit`` is not enforced (these solves take
  seconds for the sizes used here).
* n_components > 1: :func:`scipy.optimize.minimize` ``method="trust-constr"`` (interior point
  with trust-region SQP) on f_hat(u) = u^T Q u - 2 q^T u + ||y_hat||^2 with exact gradient and
  Hessian 2Q, :class:`~scipy.optimize.Bounds`, and the smooth per-pixel constraints of
  :func:`smooth_pixel_constraints` as one :class:`~scipy.optimize.NonlinearConstraint` (sparse
  Jacobian, constant diagonal constraint Hessians) plus, for the thesis set, the rows
  |s1| <= rho s0 as a :class:`~scipy.optimize.LinearConstraint`. Its ``gtol`` (Lagrangian
  gradient norm), ``xtol`` (trust radius) and ``barrier_tol`` are absolute, in scaled units,
  and its stop test ignores complementarity, so each is set to ``options.tol *``
  :data:`TRUST_CONSTR_TOL_FACTOR`: on the tiny scene's box-only problem gtol = 1e-8 stops at a
  2.8e-4 relative gap, 1e-13 at 1.4e-7. With cones it converges slowly (tiny linear model:
  ~2e-2 gap after 3 s, ~3e-3 after 60 s, still improving). Problems with more than
  :data:`CONE_MAX_UNKNOWNS` unknowns are refused. The time limit is enforced between
  iterations by the callback (status ``time_limit`` with the last iterate).
  ``options.extra['x0']`` (problem units, projected onto K) replaces the start s0 = 1/2, s = 0.

Statuses: solver success -> ``optimal`` (a claim checked independently later), iteration limit ->
``max_iter``, time limit -> ``time_limit``, anything else -> ``failed``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp
from scipy.optimize import Bounds, LinearConstraint, NonlinearConstraint, lsq_linear, minimize

from .base import Result, SolverOptions, start_clock, trace_point, unknown_extra

NAME = "scipy"
BVLS_MAX_UNKNOWNS = 1000  #: lsq_linear uses "bvls" up to this many unknowns, "trf" beyond
CONE_MAX_UNKNOWNS = 1000  #: trust-constr is refused beyond this many unknowns
TRUST_CONSTR_TOL_FACTOR = 1e-4  #: gtol = xtol = barrier_tol = options.tol * this (absolute)


@dataclass
class PixelConstraintGroup:
    """Rows g_r(u) <= 0 (scaled units), row r touching only the entries ``cols[r]``.

    ``value(u) -> (m,)``, ``jac(u) -> (m, k)`` (derivatives at ``cols``); ``hess_diag`` (k,)
    is the constant diagonal Hessian shared by every row, ``None`` for linear rows.
    """

    name: str
    cols: np.ndarray  #: (m, k) int column indices
    value: Callable[[np.ndarray], np.ndarray]
    jac: Callable[[np.ndarray], np.ndarray]
    hess_diag: np.ndarray | None

    @property
    def m(self) -> int:
        return self.cols.shape[0]

    def sparse_jac(self, u, n: int) -> sp.csr_matrix:
        """The (m, n) Jacobian at u as CSR."""
        m, k = self.cols.shape
        return sp.csr_matrix((self.jac(u).ravel(), self.cols.ravel(), np.arange(0, m * k + 1, k)),
                             shape=(m, n))


def smooth_pixel_constraints(problem) -> list[PixelConstraintGroup]:
    """The cone constraints of ``problem`` (n_components > 1) as smooth rows in scaled units.

    exact: |s|^2 - (rho s0)^2 <= 0 per pixel (with s0 >= 0 from the bounds this is exactly
    |s| <= rho s0; the gradient vanishes at the apex s = 0, s0 = 0).
    thesis: s1 - rho s0 <= 0 and -s1 - rho s0 <= 0 (linear), |s|^2 - s0^2 <= 0 per pixel.
    An empty list for n_components == 1 (the box is handled by bounds).
    """
    c, L, rho = problem.n_components, problem.n_pixels, problem.rho_max
    if c == 1:
        return []
    blocks = np.arange(L * c).reshape(L, c)
    lead2 = rho ** 2 if problem.constraints == "exact" else 1.0

    def quad_value(u):
        U = u.reshape(L, c)
        return np.einsum("ij,ij->i", U[:, 1:], U[:, 1:]) - lead2 * U[:, 0] ** 2

    def quad_jac(u):
        J = 2.0 * u.reshape(L, c)
        J[:, 0] *= -lead2
        return J

    hess = np.full(c, 2.0)
    hess[0] = -2.0 * lead2
    name = "cone" if problem.constraints == "exact" else "dop_bound"
    groups = [PixelConstraintGroup(name, blocks, quad_value, quad_jac, hess)]
    if problem.constraints == "thesis":
        sign = np.concatenate([np.ones(L), -np.ones(L)])
        cols = np.vstack([blocks[:, :2], blocks[:, :2]])
        lin_jac = np.column_stack([np.full(2 * L, -rho), sign])

        def lin_value(u):
            U = u.reshape(L, c)
            return sign * np.tile(U[:, 1], 2) - rho * np.tile(U[:, 0], 2)

        groups.insert(0, PixelConstraintGroup("s1_bound", cols, lin_value,
                                              lambda u: lin_jac.copy(), None))
    return groups


def scaled_bounds(problem):
    """(lower, upper) per-entry bounds in scaled units implied by the constraint set.

    s0 in [0, 1]; the polarised entries in [-rho, rho] where the set implies it (every one for
    the exact cone, s1 for the thesis set) and in [-1, 1] otherwise.
    """
    sc = problem.scaled
    lo, hi = sc.constraints.entry_bounds(problem.n)
    c, rho = problem.n_components, problem.rho_max
    if c > 1:
        k = slice(1, c) if problem.constraints == "exact" else slice(1, 2)
        lo = lo.reshape(-1, c)
        hi = hi.reshape(-1, c)
        lo[:, k], hi[:, k] = -rho, rho
        lo, hi = lo.ravel(), hi.ravel()
    return lo, hi


def start_point(problem, options: SolverOptions) -> np.ndarray:
    """Scaled start: ``options.extra['x0']`` (problem units) projected onto K, else s0 = 1/2,
    s = 0."""
    if "x0" in options.extra:
        x0 = np.asarray(options.extra["x0"], float)
        if x0.shape != (problem.n,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"extra['x0']: expected a finite vector of shape ({problem.n},)")
        return problem.scaled.constraints.project(problem.to_scaled(x0))
    u0 = np.zeros((problem.n_pixels, problem.n_components))
    u0[:, 0] = 0.5
    return u0.ravel()


def supports(problem):
    if problem.has_tv:
        return False, ("scipy: lsq_linear / trust-constr take no total-variation term; solve TV "
                       "problems with admm, clarabel or ipopt")
    if problem.n_components > 1 and problem.n > CONE_MAX_UNKNOWNS:
        return False, (f"scipy trust-constr is limited to n <= {CONE_MAX_UNKNOWNS} unknowns for "
                       f"cone models (dense Newton steps); this problem has n = {problem.n}")
    return True, ""


EXTRA_KEYS = ("x0",)  #: the only ``options.extra`` key (cone models; the box solver has none)


def solve(problem, options: SolverOptions) -> Result:
    unknown_extra(options, "scipy", EXTRA_KEYS)
    ok, reason = supports(problem)
    if not ok:
        raise ValueError(reason)
    if problem.n_components == 1:
        return _solve_box(problem, options)
    return _solve_cones(problem, options)


def _solve_box(problem, options: SolverOptions) -> Result:
    t0 = time.perf_counter()
    sc = problem.scaled
    reg = np.sqrt(sc.lam) * sc.d
    keep = reg != 0
    if sc.op.sparse:
        A_aug = sp.vstack([sc.A, sp.diags(reg)[keep]], format="csr")
    else:
        A_aug = np.vstack([np.asarray(sc.A), np.diag(reg)[keep]])
    b_aug = np.concatenate([sc.y, np.zeros(int(keep.sum()))])
    lo, hi = scaled_bounds(problem)
    method = "bvls" if problem.n <= BVLS_MAX_UNKNOWNS else "trf"
    build = time.perf_counter() - t0
    t1 = time.perf_counter()
    res = lsq_linear(A_aug, b_aug, bounds=(lo, hi), method=method, tol=options.tol,
                     max_iter=options.max_iter, verbose=2 if options.verbose else 0)
    solve_s = time.perf_counter() - t1
    status = "optimal" if res.status >= 1 else "max_iter" if res.status == 0 else "failed"
    x = problem.from_scaled(np.clip(res.x, lo, hi))
    trace = trace_point(problem, x, solve_s) if options.trace else []
    return Result(backend=NAME, x=x, status=status, iterations=int(res.nit), build_seconds=build,
                  solve_seconds=solve_s, trace=trace,
                  message=f"lsq_linear {method} status {res.status}: {res.message}",
                  info={"method": f"lsq_linear-{method}", "scipy_status": int(res.status),
                        "tol": options.tol})


def _solve_cones(problem, options: SolverOptions) -> Result:
    t0 = time.perf_counter()
    sc = problem.scaled
    n = problem.n
    Q, q, c0 = sc.gram, sc.Aty, sc.yty
    H = 2.0 * Q

    def fun(u):
        Qu = Q @ u
        return float(u @ Qu - 2.0 * (q @ u) + c0), 2.0 * (Qu - q)

    constraints = []
    for g in smooth_pixel_constraints(problem):
        if g.hess_diag is None:
            constraints.append(LinearConstraint(g.sparse_jac(np.zeros(n), n), -np.inf, 0.0))
        else:
            constraints.append(NonlinearConstraint(
                g.value, -np.inf, 0.0, jac=lambda u, g=g: g.sparse_jac(u, n),
                hess=lambda u, v, g=g: _constraint_hessian(g, v, n)))
    lo, hi = scaled_bounds(problem)
    u0 = start_point(problem, options)
    abs_tol = options.tol * TRUST_CONSTR_TOL_FACTOR
    stopped_by_time = [False]

    def callback(u, state):
        tracer.maybe(state.nit, u)
        if time.perf_counter() > deadline:  # start_clock's, below
            stopped_by_time[0] = True
            return True
        return False

    build = time.perf_counter() - t0
    tracer, t1, deadline = start_clock(options)
    res = minimize(fun, u0, jac=True, hess=lambda u: H, method="trust-constr",
                   bounds=Bounds(lo, hi), constraints=constraints, callback=callback,
                   options={"gtol": abs_tol, "xtol": abs_tol, "barrier_tol": abs_tol,
                            "maxiter": options.max_iter,
                            "sparse_jacobian": True, "verbose": 2 if options.verbose else 0})
    solve_s = time.perf_counter() - t1
    tracer.add(res.x)
    if stopped_by_time[0]:
        status = "time_limit"
    elif res.status in (1, 2):
        status = "optimal"
    elif res.status == 0:
        status = "max_iter"
    else:
        status = "failed"
    return Result(backend=NAME, x=problem.from_scaled(res.x), status=status,
                  iterations=int(res.nit), build_seconds=build, solve_seconds=solve_s,
                  trace=tracer.finish(problem),
                  message=f"trust-constr status {res.status}: {res.message}",
                  info={"method": "trust-constr", "scipy_status": int(res.status),
                        "constr_violation": float(res.constr_violation), "tol": options.tol,
                        "gtol": abs_tol})


def _constraint_hessian(group: PixelConstraintGroup, v, n: int) -> sp.csr_matrix:
    """sum_r v_r Hess g_r as an (n, n) sparse diagonal matrix."""
    diag = np.zeros(n)
    np.add.at(diag, group.cols.ravel(), (np.asarray(v)[:, None] * group.hess_diag[None, :]).ravel())
    return sp.diags(diag, format="csr")
