"""NLopt formulations that keep the cone out of the optimiser: ``lbfgs-polar`` (the default of
the ``nlopt`` backend) and ``auglag-lbfgs``; the constrained MMA / CCSAQ rows are in
:mod:`.nlopt_solver`.

``lbfgs-polar``: the exact Stokes set K = {0 <= s0 <= 1, |s| <= rho s0} (scaled units) is the
image of the box t in [0, 1], v in R^(c-1) under the smooth polar map

    s0 = t,   s = rho t phi(v),   phi(v) = sin(|v|) v / |v|   (phi(0) = 0, |phi| <= 1),

so the problem becomes a bound-constrained one that NLopt's LD_LBFGS (Luksan's limited-memory
variable metric, :data:`VECTOR_STORAGE` pairs) solves without constraint rows. The map covers
the cone surface at |v| = pi/2 with zero radial derivative, so an optimum on the surface is
an ordinary stationary point. The price is non-convexity in (t, v): the map is singular at the
apex (t = 0: v has no gradient), where a pixel can stop although the convex problem wants it
to leave. Hence:

* ridge start: u_r = (Q + mu I)^-1 q (mu = :data:`RIDGE`, scaled units; Woodbury through the
  factor), projected onto K and mapped back (|phi| shrunk to :data:`START_SHRINK`, so no pixel
  starts on the surface's flat radial direction; pixels projected to the apex start there,
  and the restarts decide whether they leave. Measured on thesis-32: a floor t >= 1e-3
  instead cost 1.7x the evaluations, and a ridge of 1e-4 x mean diag Q (far weaker) 5x;
* Gauss-Newton scaling: every variable is scaled by 1 / sqrt of the diagonal of J^T Q J at the
  start (J the map's Jacobian), so LBFGS's first metric is the right one per pixel;
* restarts at the apex: after each LBFGS round the convex problem's optimality conditions are
  tested on the apex pixels (t <= :data:`APEX_T`): a pixel whose gradient g satisfies
  -g0 + rho |g_s| > 0 wants to leave along -g_s; it is moved there (t = :data:`APEX_T` x 10,
  |v| just inside pi/2 along -g_s) and LBFGS restarts from the current point, until no pixel
  wants to leave, a round stops improving f by more than ``tol`` relative, or the budget ends.

The claim ``optimal`` is never NLopt's return code: it is the apex test above passed with a
stalled restart (a stationary point of the smooth map that satisfies the convex problem's
conditions where the map is singular); the harness's certified gap decides success. The
Frank-Wolfe certified gap of the answer (:func:`polnlos_opt.problem.certificate.certify`) is
recorded in ``info["certified_gap"]`` (first order in the distance to the optimum, so looser
than the true gap). The thesis set (|s1| <= rho s0, |s| <= s0) has no such map: ``unsupported``.
Box-only models (one component) are LBFGS on t alone.

The objective uses the low-rank factor of :mod:`.lowrank` when A^T A has one at the tolerance
(rank <= :data:`FACTOR_MAX_SHARE` n; Q u = W^T (W u) + lam d^2 u, 2 r n flops instead of n^2),
its truncation bound recorded (``info["truncation_bound_rel"]``); else the dense Q.

``auglag-lbfgs``: NLopt's AUGLAG (augmented Lagrangian) around LD_LBFGS on u itself, the cone
as the norm rows sqrt(|s|^2 + :data:`NORM_EPS`^2) - rho s0 <= 0 (dense Jacobian), bounds on
s0. Its claim is NLopt's code mapped as in :mod:`.nlopt_solver` (a finding, not a verdict).

Options: ``tol`` -> the truncation share and the stalled-restart test (and AUGLAG's
ftol_rel / xtol_rel); ``max_iter`` = objective evaluations in all; ``time_limit`` = wall
seconds from the start of the solve, the start's Cholesky included; ``extra``: ``x0``
(start, problem units, instead of the ridge start), ``rank_tol`` (trace of the truncation
remainder instead of the tolerance's share).
"""

from __future__ import annotations

import time

import nlopt
import numpy as np
import scipy.linalg as sla

from .base import Result, SolverOptions, Tracer, start_clock, unknown_extra
from .lowrank import TRUNCATION_SHARE, capped_factor, rank_tolerance, truncation_bound
from .nlopt_common import (CODE_NAMES, OPTIMAL_CODES, best_point, kept_errors,
                           quadratic_objective, status_of)

RIDGE = 1e-4  #: ridge weight of the start, scaled units (||A_hat||_2 = 1)
START_SHRINK = 0.999  #: |phi| of the start at most this (strictly inside the cone surface)
START_T_FLOOR = 0.0  #: t of the start at least this (0: apex pixels start at the apex, their restarts decide)
APEX_T = 1e-6  #: t at or below this: an apex pixel, tested for wanting to leave
VECTOR_STORAGE = 10  #: LBFGS correction pairs
FACTOR_MAX_SHARE = 0.4  #: the factor is used while its rank is <= this share of n (2 r n < n^2)
MAX_ROUNDS = 20  #: LBFGS rounds (restarts) at most
NORM_EPS = 1e-12  #: smoothing of |s| in the auglag norm rows (scaled units)
OWN_EXTRA = ("x0", "rank_tol")


def _h(r: np.ndarray):
    """h(r) = sin(r)/r and h'(r)/r, with their series near 0 (phi(v) = h(|v|) v)."""
    small = r < 1e-4
    rs = np.where(small, 1.0, r)
    h = np.where(small, 1.0 - r * r / 6.0, np.sin(rs) / rs)
    dh_r = np.where(small, -1.0 / 3.0 + r * r / 30.0, (rs * np.cos(rs) - np.sin(rs)) / rs ** 3)
    return h, dh_r


class PolarMap:
    """The map z = (t, v) per pixel -> u = (t, rho t phi(v)) and its adjoint Jacobian."""

    def __init__(self, n_pixels: int, c: int, rho: float):
        self.L, self.c, self.rho = n_pixels, c, rho

    def u(self, z: np.ndarray) -> np.ndarray:
        Z = z.reshape(self.L, self.c)
        U = np.empty_like(Z)
        U[:, 0] = Z[:, 0]
        if self.c > 1:
            h, _ = _h(np.linalg.norm(Z[:, 1:], axis=1))
            U[:, 1:] = (self.rho * Z[:, 0] * h)[:, None] * Z[:, 1:]
        return U.ravel()

    def pullback(self, z: np.ndarray, g: np.ndarray) -> np.ndarray:
        """J(z)^T g: the gradient in z of a function with gradient g in u."""
        Z, G = z.reshape(self.L, self.c), g.reshape(self.L, self.c)
        out = np.empty_like(Z)
        if self.c == 1:
            out[:, 0] = G[:, 0]
            return out.ravel()
        t, V, gs = Z[:, 0], Z[:, 1:], G[:, 1:]
        h, dh_r = _h(np.linalg.norm(V, axis=1))
        vg = np.sum(V * gs, axis=1)
        out[:, 0] = G[:, 0] + self.rho * h * vg
        out[:, 1:] = (self.rho * t)[:, None] * (h[:, None] * gs + (dh_r * vg)[:, None] * V)
        return out.ravel()

    def z(self, u: np.ndarray) -> np.ndarray:
        """A preimage of u in K (|phi| at most START_SHRINK, t at least START_T_FLOOR)."""
        U = u.reshape(self.L, self.c)
        Z = np.empty_like(U)
        Z[:, 0] = np.clip(U[:, 0], START_T_FLOOR, 1.0)
        if self.c > 1:
            ns = np.linalg.norm(U[:, 1:], axis=1)
            a = np.clip(ns / np.maximum(self.rho * Z[:, 0], 1e-300), 0.0, START_SHRINK)
            direction = U[:, 1:] / np.maximum(ns, 1e-300)[:, None]
            Z[:, 1:] = np.arcsin(a)[:, None] * direction
        return Z.ravel()


class _Gram:
    """Q u through the low-rank factor (W^T (W u) + lam d^2 u) or the dense Q."""

    def __init__(self, sc, W):
        self.sc, self.W = sc, W
        self.lamd2 = sc.lam * sc.d ** 2

    def __matmul__(self, u):
        if self.W is None:
            return self.sc.gram @ u
        return self.W.T @ (self.W @ u) + self.lamd2 * u

    def ridge_solve(self, q: np.ndarray, mu: float) -> np.ndarray:
        """(Q + mu I)^-1 q: Woodbury through W, else a Cholesky of the dense Q."""
        if self.W is None:
            Q = self.sc.gram.copy()
            Q[np.diag_indices_from(Q)] += mu
            return sla.cho_solve(sla.cho_factor(Q, check_finite=False), q, check_finite=False)
        D = self.lamd2 + mu
        W = self.W
        small = np.eye(W.shape[0]) + (W / D) @ W.T
        return q / D - (W.T @ sla.solve(small, W @ (q / D), assume_a="pos")) / D


def supports(problem, formulation: str):
    if problem.has_tv:
        return False, (f"nlopt:{formulation}: total variation is nonsmooth on flat regions; "
                       "solve TV problems with admm, clarabel or ipopt")
    if problem.n_components > 1 and problem.constraints != "exact":
        return False, (f"nlopt:{formulation}: written for the exact Stokes cone only, not the "
                       f"{problem.constraints!r} set; use nlopt-mma or nlopt-ccsaq")
    return True, ""


def _start(problem, options: SolverOptions):
    """The scaled start: extra['x0'] projected onto K, or None (the ridge start)."""
    if "x0" not in options.extra:
        return None
    x0 = np.asarray(options.extra["x0"], float)
    if x0.shape != (problem.n,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"extra['x0']: expected a finite array of shape ({problem.n},), "
                         f"got shape {x0.shape}")
    return problem.to_scaled(problem.project(x0))


def _gram(sc, trace_tol: float):
    """(Q u as :class:`_Gram`, its info): the factor at ``trace_tol`` where it pays."""
    W, remainder = capped_factor(sc, trace_tol, FACTOR_MAX_SHARE)
    info = {"trace_tol": trace_tol, "hessian_form": "factor" if W is not None else "dense"}
    if W is not None:
        info.update(rank=int(W.shape[0]), remainder_trace=remainder)
    return _Gram(sc, W), info


def solve_polar(problem, options: SolverOptions) -> Result:
    """lbfgs-polar (module docstring)."""
    from ..problem.certificate import certify

    unknown_extra(options, "nlopt:lbfgs-polar", OWN_EXTRA)
    t0 = time.perf_counter()
    deadline = t0 + float(options.time_limit)
    sc = problem.scaled
    n, c, rho, L = problem.n, problem.n_components, problem.rho_max, problem.n_pixels
    q, c0 = sc.Aty, sc.yty
    u_given = _start(problem, options)
    u_guess = u_given if u_given is not None else np.tile([0.5] + [0.0] * (c - 1), L)
    Qm, info = _gram(sc, rank_tolerance(sc, u_guess, options))
    refactored = False
    pmap = PolarMap(L, c, rho)
    if u_given is None:
        u_given = sc.constraints.project(Qm.ridge_solve(q, RIDGE))
    z = pmap.z(u_given)
    # Gauss-Newton scaling at the start: 1 / sqrt(diag J^T Q J), t floored for the v part
    dQ = sc.gram.diagonal().reshape(L, c)
    D = np.empty((L, c))
    D[:, 0] = dQ[:, 0]
    if c > 1:
        D[:, 1:] = (rho * np.maximum(z.reshape(L, c)[:, 0], 0.05))[:, None] ** 2 * dQ[:, 1:]
    scale = 1.0 / np.sqrt(np.maximum(D.ravel(), 1e-12))
    lo = np.full((L, c), -np.inf)
    hi = np.full((L, c), np.inf)
    lo[:, 0], hi[:, 0] = 0.0, 1.0
    lo, hi = lo.ravel() / scale, hi.ravel() / scale
    evals = [0]
    best = {"f": np.inf, "w": None}

    errors: list = []  # the objective's own errors (kept_errors)

    def _objective(w, grad):
        zz = w * scale
        u = pmap.u(zz)
        Qu = Qm @ u
        f = float(u @ Qu - 2.0 * (q @ u) + c0)
        if grad.size:
            grad[:] = pmap.pullback(zz, 2.0 * (Qu - q)) * scale
        evals[0] += 1
        tracer.maybe(evals[0], u)
        if f < best["f"]:
            best["f"], best["w"] = f, np.array(w)
        return f

    # stopped at the cap: NLopt's maxeval lets LBFGS evaluate once more
    objective = kept_errors(errors, _objective, lambda: evals[0] >= options.max_iter)
    w = np.clip(z / scale, lo, hi)
    build = time.perf_counter() - t0
    tracer, t1, _ = start_clock(options)  # the objective's tracer
    rounds, restarts, codes, reason = 0, 0, [], ""
    f_prev = np.inf
    while True:
        remaining = deadline - time.perf_counter()
        if remaining <= 0:
            reason = "time_limit"
            break
        if evals[0] >= options.max_iter:
            reason = "max_iter"
            break
        opt = nlopt.opt(nlopt.LD_LBFGS, n)
        opt.set_min_objective(objective)
        opt.set_lower_bounds(lo)
        opt.set_upper_bounds(hi)
        opt.set_vector_storage(VECTOR_STORAGE)
        opt.set_ftol_rel(1e-15)
        opt.set_xtol_rel(1e-13)
        opt.set_maxeval(int(options.max_iter - evals[0]))
        opt.set_maxtime(remaining)
        try:
            opt.optimize(np.clip(w, lo, hi))
            codes.append(int(opt.last_optimize_result()))
        except Exception as e:  # LBFGS's line search at rounding level: the best is kept
            if errors:
                raise errors[0] from None
            codes.append(type(e).__name__)
        rounds += 1
        w = best["w"] if best["w"] is not None else w
        f_now = best["f"]
        if time.perf_counter() >= deadline:
            reason = "time_limit"
            break
        if evals[0] >= options.max_iter:
            reason = "max_iter"
            break
        # the convex problem's optimality test on the apex pixels (module docstring)
        zz = (w * scale).reshape(L, c)
        u = pmap.u(zz.ravel())
        g = (2.0 * (Qm @ u - q)).reshape(L, c)
        leave = np.zeros(L, bool)
        if c > 1:
            gs_norm = np.linalg.norm(g[:, 1:], axis=1)
            leave = (zz[:, 0] <= APEX_T) & (-g[:, 0] + rho * gs_norm > 0) & (gs_norm > 0)
        stalled = f_prev - f_now <= float(options.tol) * max(abs(f_now), 1e-300)
        if not leave.any() and stalled and Qm.W is not None and not refactored and \
                "rank_tol" not in options.extra and truncation_bound(
                    info["remainder_trace"], sc, u)["truncation_bound_rel"] > float(options.tol):
            # the start's estimate was optimistic: refactor for the answer's f and ||u||
            refactored = True
            trace_tol = TRUNCATION_SHARE * float(options.tol) * float(sc.objective(u)) / \
                max(float(u @ u), 1e-300)
            Qm, new_info = _gram(sc, trace_tol)
            info.update(new_info, refactored=True)
            best["f"], f_prev = np.inf, np.inf
            continue
        if not leave.any() and stalled:
            reason = "optimal"
            break
        if rounds >= MAX_ROUNDS:
            reason = "rounds"
            break
        if leave.any():
            restarts += int(leave.sum())
            zz[leave, 0] = 10 * APEX_T
            zz[leave, 1:] = (0.5 * np.pi * START_SHRINK) * (-g[leave, 1:] / gs_norm[leave, None])
            w = np.clip(zz.ravel() / scale, lo, hi)
            best["f"] = np.inf  # the moved point becomes the new best once evaluated
        f_prev = f_now
    solve_s = time.perf_counter() - t1
    u = sc.constraints.project(pmap.u(w * scale))
    x = problem.from_scaled(u)
    tracer.add(u)
    status = {"optimal": "optimal", "time_limit": "time_limit", "max_iter": "max_iter"}.get(
        reason, "failed")
    cert = certify(problem, x)
    info.update({"rounds": rounds, "apex_restarts": restarts, "nlopt_codes": codes,
                 "stop": reason, "certified_gap": cert.certified_gap, "evaluations": evals[0],
                 "formulation": "lbfgs-polar"})
    if info["hessian_form"] == "factor":
        info.update(truncation_bound(info["remainder_trace"], sc, u))
    message = (f"nlopt LBFGS on the polar map: {reason} after {rounds} round(s), "
               f"{restarts} apex restart(s), {evals[0]} evaluations; Frank-Wolfe certified gap "
               f"{cert.certified_gap:.1e}")
    return Result(backend="nlopt", x=x, status=status, iterations=evals[0], build_seconds=build,
                  solve_seconds=solve_s, trace=tracer.finish(problem), message=message, info=info)


def solve_auglag(problem, options: SolverOptions) -> Result:
    """auglag-lbfgs (module docstring)."""

    unknown_extra(options, "nlopt:auglag-lbfgs", OWN_EXTRA)
    t0 = time.perf_counter()
    sc = problem.scaled
    n, c, rho, L = problem.n, problem.n_components, problem.rho_max, problem.n_pixels
    q, c0 = sc.Aty, sc.yty
    u0 = _start(problem, options)
    if u0 is None:
        u0 = np.tile([0.5] + [0.0] * (c - 1), L)
    Qm, info = _gram(sc, rank_tolerance(sc, u0, options))
    lo, hi = sc.constraints.entry_bounds(n)
    tracer = Tracer(options.trace)
    evals = [0]
    best = {"f": np.inf, "u": None}
    objective = quadratic_objective(Qm, q, c0, sc.constraints, tracer, best, evals,
                                    max_evals=options.max_iter)

    opt = nlopt.opt(nlopt.AUGLAG, n)
    local = nlopt.opt(nlopt.LD_LBFGS, n)
    local.set_ftol_rel(float(options.tol))
    local.set_xtol_rel(float(options.tol))
    opt.set_local_optimizer(local)
    opt.set_min_objective(objective)
    opt.set_lower_bounds(lo)
    opt.set_upper_bounds(hi)
    if c > 1:
        rows = np.repeat(np.arange(L), c)
        cols = np.arange(n)

        def cone(result, u, grad):
            U = u.reshape(L, c)
            norm = np.sqrt(np.sum(U[:, 1:] ** 2, axis=1) + NORM_EPS ** 2)
            result[:] = norm - rho * U[:, 0]
            if grad.size:
                J = np.empty((L, c))
                J[:, 0] = -rho
                J[:, 1:] = U[:, 1:] / norm[:, None]
                grad.fill(0.0)
                grad[rows, cols] = J.ravel()

        opt.add_inequality_mconstraint(cone, np.zeros(L))
    opt.set_ftol_rel(float(options.tol))
    opt.set_xtol_rel(float(options.tol))
    opt.set_maxeval(int(options.max_iter))
    opt.set_maxtime(max(float(options.time_limit) - (time.perf_counter() - t0), 1e-3))
    build = time.perf_counter() - t0
    t1 = time.perf_counter()
    tracer.start()
    try:
        u_final = np.asarray(opt.optimize(np.clip(u0, lo, hi)), float)
        code = opt.last_optimize_result()
    except Exception:  # NLopt's own stop by exception (roundoff, forced): the best is kept
        u_final, code = np.full(n, np.nan), nlopt.ROUNDOFF_LIMITED
    solve_s = time.perf_counter() - t1
    if evals[0] >= options.max_iter and code not in OPTIMAL_CODES:
        code = nlopt.MAXEVAL_REACHED  # our own stop at the cap (ForcedStop)
    u = best_point(sc, best["u"], u_final, lo, hi, tracer)
    status = status_of(code)
    code_name = CODE_NAMES.get(code, str(code))
    evaluations = evals[0]
    info.update({"nlopt_result": code_name, "evaluations": evaluations,
                 "formulation": "auglag-lbfgs"})
    return Result(backend="nlopt", x=problem.from_scaled(u), status=status, iterations=evaluations,
                  build_seconds=build, solve_seconds=solve_s, trace=tracer.finish(problem),
                  message=f"nlopt AUGLAG + LD_LBFGS: {code_name}", info=info)


__all__ = ["PolarMap", "solve_auglag", "solve_polar", "supports"]
