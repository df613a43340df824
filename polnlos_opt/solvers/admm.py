"""Fast exact ADMM on the scaled problem, one spectral factorisation for every penalty.

Scaled problem (:class:`polnlos_opt.problem.ScaledProblem`, all quantities dimensionless):

    minimise f(u) = u^T Q u - 2 b^T u + y^T y,  Q = A^T A + lam diag(d^2),  b = A^T y,  u in K

Splitting x = z, z in K, with the exact Euclidean projection P_K: ``StokesCone.project`` for
the exact set (and the box for one-component models), ``project_thesis_set`` (closed form, in
:mod:`polnlos_opt.problem.constraints`) for the thesis set. Iteration (scaled dual w = y / rho,
over-relaxation alpha):

    x~ = (2Q + rho I)^-1 (2b + rho (z - w))
    v  = alpha x~ + (1 - alpha) z
    z  = P_K(v + w),   w <- w + v - z

Linear algebra (``extra["factor"]``): ``"lowrank"`` (default) factors A^T A alone, never
forming Q: a pivoted Cholesky A^T A ~ F F^T (LAPACK dpstrf on A^T A formed once in an n x n
buffer, factorised in place and shrunk to F; stopped when the largest remaining pivot is below
``rank_tol`` times a bound of ||A^T A||_2; the remainder is a Schur complement, so PSD), cached
on the problem (the reference's admm runs reuse it), and the Tikhonov diagonal goes into
h = rho + 2 lam d^2, so by Woodbury

    (2 F F^T + diag(h))^-1 v = (v - F C^-1 F^T (v / h)) / h,  C = I / 2 + F^T diag(1 / h) F

(:class:`DataFactorSolver`: C from the r x r Grams of the rows sharing a value of d^2, so a new
rho costs one r x r Cholesky and inverse; an iteration 4 n r + r^2 flops). Its rank is the
data's: the Tikhonov diagonal lifts the rank of Q, not of A^T A (glossy-close linear, noise
1e-3: 1899 against 2355 for Q at 30 x 30; results/memory.md for 48 and 64). A wide A (m < n:
a compressed problem's S_k V_k^T, :mod:`forward.compress`) needs no factorisation: F = A^T is
exact, so its n x n A^T A is never formed. ``"lowrank-q"`` is
the former default: the pivoted Cholesky of Q itself, Q ~ F F^T, and the eigendecomposition
F^T F = V diag(S) V^T; with M = F V

    (2 F F^T + rho I)^-1 v = (v - M diag(1 / (S + rho/2)) M^T v) / rho

for every rho (the thesis-size linear LTM has r ~ 970 of n = 2700). ``"eig"`` does the same with
a full eigendecomposition of Q, ``"chol"`` caches a Cholesky factor of 2Q + rho I and
refactorises whenever rho changes. Measured on the thesis-size problem (linear model, noise
0.01, 2 shared cores, 1 BLAS thread; 100 iterations, 3 rho changes; before ``"lowrank"``
became the data factor): time to a 1e-6 relative gap lowrank-q 2.2 s (factorisation 1.1-1.7 s,
then ~4 ms per iteration), chol 3.0 s (each refactorisation ~0.9 s, ~10 ms per iteration), eig
9.9 s (the eigendecomposition alone 9 s).

Penalty: residual balancing every ``adapt_every`` iterations, rho <- rho sqrt(r_p / r_b) with
r_p = |x~ - z| / max(|x~|, |z|) and r_b = |s| / |rho w| (s the dual residual below), applied when
it moves rho by more than a factor ``adapt_ratio`` (w rescaled, Anderson memory cleared).
Anderson acceleration (``anderson`` = memory, 0 = off; type II on the map (z, w) -> (z+, w+));
an extrapolated state whose fixed-point residual grows by more than ``anderson_guard`` over the
previous one is discarded for the plain ADMM iterate it replaced.

Stopping, checked every ``check_every`` iterations (infinity norms; OSQP's definitions):
primal residual |x~ - z| <= eps_abs + eps_rel max(|x~|, |z|) and dual residual
|s| = |2Q~ x~ - 2b + rho w| <= eps_abs + eps_rel max(|2Q~ x~|, |2b|, |rho w|); or a certified
relative duality gap <= ``options.tol`` (a residual stop where the factor's term
z^T (Q - Q~) z / f(z) below exceeds ``RESIDUAL_GAP_SLACK`` x tol is ``failed``: the
factor's approximate problem). The certificate: y^ = -grad f~(x~) = 2b - 2Q~ x~ comes
free from the x-step and gives the dual bound d(y^) = y^T y - x~^T Q~ x~ - sigma_K(y^) <=
min f~ <= min f (Q~ <= Q), so

    f(z) - min f <= f(z) - d(y^) = (z - x~)^T Q~ (z - x~) + z^T (Q - Q~) z + sigma_K(y^) - y^^T z,

(z^T Q z from A z when the problem holds no Q),

every term >= 0 (evaluated in this form: no cancellation), relative to max(f(z),
GAP_FLOOR y^T y). The returned x is always z (exactly feasible); limits give "max_iter" /
"time_limit" with that iterate. Time: ``build_seconds`` covers forming Q or A^T A (Q cached on the
problem); ``solve_seconds`` and the trace include the factorisation.

Total variation (``problem.has_tv``): the split, its linear algebra and its certificate are
in :mod:`.admm_tv`; :func:`solve` dispatches there.

Threads: Q (or A^T A) is formed with the BLAS library's default threads (build, timed as
``build_seconds``, outside ``time_limit``); the factorisation and
the iterations run with ``blas_threads`` (default 1) BLAS threads. On the project's 2 shared
cores, multi-threaded OpenBLAS was measured 2-20x slower for dpstrf / eigh / Cholesky / gemv
than single-threaded when other processes compete (oversubscription); None = library default.

Options in ``SolverOptions.extra`` (defaults in ``DEFAULTS``): x0 (warm start, problem units;
projected; the dual starts at -grad f(x0); with TV the TV dual starts at
tv_hat (op x0)_g / ||(op x0)_g|| (0 on flat groups) and the constraint dual takes the rest of
-grad g(x0)), rho0, alpha, factor (lowrank, lowrank-q, eig, chol), rank_tol, eps_abs, eps_rel,
adapt_every, adapt_ratio, check_every, anderson, anderson_guard, blas_threads, tv_scale,
tv_factor (TV only: "auto", "dense", "split" or "spectral"), polish (TV only, default True:
the active-set Newton polish of :mod:`.tv_polish`), reuse_factor (TV only, default False: keep
the last TV factorisations in this module and reuse them when the next TV run has the very
same Q and TV operator objects, as a weight search over ``reweighted`` copies of one problem
has; ``info["factor_reused"]`` says so, and the reused run's time then excludes the
factorisation, so benchmarks leave it off). ``adapt_every`` 0 switches the penalty
adaptation off (the TV default). single ("auto", True, False): float32 x-steps for the first
phase of a wide (compressed) problem (``WideFactorSolver``; "auto": from SINGLE_MIN_N
unknowns).
"""

from __future__ import annotations

import time

import numpy as np
from threadpoolctl import threadpool_limits

from ..problem.constraints import support_function
from ..problem.verdict import GAP_FLOOR
from .admm_parts import NAME, NextState, scaled_setup, start_point
from .admm_linalg import (FACTORS, DataFactorSolver, WideFactorSolver, data_factor, data_gram,
                          gram_times, make_gram_solver)
from .admm_tv import solve_tv
from .base import (Result, SolverOptions, auto_or_positive, check, known_options, solve_with,
                   start_clock)

DEFAULTS = {"rho0": 1e-2, "alpha": 1.6, "factor": "lowrank", "rank_tol": 1e-13,
            "eps_abs": 1e-7, "eps_rel": 1e-7, "adapt_every": 10, "adapt_ratio": 2.0,
            "check_every": 10, "anderson": 5, "anderson_guard": 2.0, "blas_threads": 1,
            "x0": None, "tv_scale": "auto", "reuse_factor": False, "tv_factor": "auto",
            "polish": True, "single": "auto"}
#: a residual-converged run is ``optimal`` only when the factor's share of its certified gap,
#: z^T (Q - Q~) z / f(z), is within this factor of the tolerance; beyond it the iterates
#: converged to the approximate Q~'s optimum (status ``failed``; measured: factor
#: lowrank-panels at 64 x 64 stopped by residuals at certified gap 4.8e-2)
RESIDUAL_GAP_SLACK = 100.0
#: a wide A from this many unknowns runs its first phase with float32 x-steps (``single``
#: "auto"), until the certified gap is within SINGLE_UNTIL x the tolerance or stalls (it has
#: not halved over five checks)
SINGLE_MIN_N = 8000
SINGLE_UNTIL = 1.0
#: defaults of TV runs where they differ: over-relaxation 1.8 and no Anderson (measured on
#: the thesis scene, linear model, noise 1e-3, TV weights 2e-5 / 8e-5 / 3e-4: Anderson costs
#: ~0.4 ms per iteration for no fewer iterations); fixed penalties from the TV weight
#: (``rho0`` and ``tv_scale`` "auto"), no residual balancing (measured against it in
#: :mod:`.admm_tv`'s docstring: 1000x closer to the optimum after 1000 iterations)
TV_DEFAULTS = {"alpha": 1.8, "adapt_every": 0, "anderson": 0, "rho0": "auto"}
#: TV x-step factorisations (:mod:`.admm_tv`); "auto": dense up to admm_tv.DENSE_MAX_N
TV_FACTORS = ("auto", "dense", "split", "spectral")


def supports(problem):
    return True, ""


# --- the solver ---------------------------------------------------------------------------
def _options(options: SolverOptions, tv: bool = False) -> dict:
    o = known_options(options, "admm", DEFAULTS, TV_DEFAULTS if tv else None)
    check(o["factor"] in FACTORS, "factor", f"one of {FACTORS}", repr(o["factor"]))
    check(o["tv_factor"] in TV_FACTORS, "tv_factor", f"one of {TV_FACTORS}", repr(o["tv_factor"]))
    check(0 < o["alpha"] < 2, "alpha", "in (0, 2)", o["alpha"])
    for key in ("rank_tol", "anderson_guard"):
        check(o[key] > 0, key, "> 0", o[key])
    check(o["rho0"] == "auto" and tv or isinstance(o["rho0"], (int, float)) and o["rho0"] > 0,
          "rho0", f"> 0{' or auto' if tv else ''}", repr(o["rho0"]))
    auto_or_positive(o, "tv_scale")
    check(o["adapt_ratio"] >= 1, "adapt_ratio", ">= 1", o["adapt_ratio"])
    for key in ("eps_abs", "eps_rel"):
        check(o[key] >= 0, key, ">= 0", o[key])
    check(int(o["check_every"]) >= 1, "check_every", ">= 1", o["check_every"])
    check(int(o["adapt_every"]) >= 0, "adapt_every", ">= 0 (0: no penalty adaptation)",
          o["adapt_every"])
    check(int(o["anderson"]) >= 0, "anderson", ">= 0", o["anderson"])
    return o


def solve(problem, options: SolverOptions) -> Result:
    o = _options(options, tv=problem.scaled.has_tv)
    if problem.scaled.has_tv:  # Q formed first, as every TV backend's
        return solve_with(solve_tv, problem, options, o)
    t_build = time.perf_counter()
    sc = problem.scaled
    # built with the library's threads (BLAS-3), timed as build; the default Tikhonov path
    # factors A^T A alone and needs no Q
    data_path = o["factor"] in ("lowrank", "lowrank-panels")
    _ = (sc.Aty, sc.yty) if data_path else (sc.gram, sc.Aty, sc.yty)
    wide = sc.op.wide_dense
    AtA = data_gram(sc) if o["factor"] == "lowrank" and data_path and not wide and \
        o["rank_tol"] not in sc.__dict__.get("_admm_data_factor", {}) else None
    build_seconds = time.perf_counter() - t_build
    with threadpool_limits(limits=o["blas_threads"], user_api="blas"):
        return _solve(problem, options, o, build_seconds, AtA)


def _solve(problem, options: SolverOptions, o: dict, build_seconds: float,
           AtA: np.ndarray | None = None) -> Result:
    sc, b, yty, n, K, project = scaled_setup(problem)
    z = start_point(problem, o["x0"], project)

    tracer, t0, deadline = start_clock(options)
    if o["factor"] in ("lowrank", "lowrank-panels"):
        panels = o["factor"] == "lowrank-panels" and AtA is None and "gram" not in sc.__dict__ \
            and not sc.op.sparse
        wide = sc.op.wide_dense
        solver = WideFactorSolver if wide else DataFactorSolver
        gram = solver(*data_factor(sc, o["rank_tol"], AtA, panels=panels), sc.lam * sc.d ** 2,
                      cache=sc.__dict__.get("_admm_data_factor"))
        del AtA
        # a wide (compressed) A: float32 x-steps until the certificate is near the tolerance
        # or stalls, then float64 (WideFactorSolver; measured in admm's docstring)
        gram.single = wide and (o["single"] is True or (o["single"] == "auto"
                                                      and sc.n >= SINGLE_MIN_N))
    else:
        gram = make_gram_solver(sc.gram, o["factor"], o["rank_tol"])
    factor_seconds = time.perf_counter() - t0

    rho, alpha = float(o["rho0"]), float(o["alpha"])
    b2 = 2.0 * b
    floor = max(GAP_FLOOR * yty, np.finfo(float).tiny)
    # (z, w): state of the (possibly accelerated) map; a warm start also sets the dual to its
    # optimality value y = -grad f(z) (exact at the optimum, where -grad f is normal to K)
    w = np.zeros(n) if o["x0"] is None else (b2 - 2.0 * gram_times(sc, z)) / rho
    z_out = z.copy()  # the latest plain ADMM z: always exactly feasible
    status, k = "max_iter", 0
    r_prim = r_dual = gap = float("inf")
    counts = {"rho_changes": 0, "anderson_rejected": 0}
    next_state = NextState(o, 1, counts)
    history, single_gaps, xt_check = [], [], None
    for k in range(1, options.max_iter + 1):
        xt = gram.solve(b2 + rho * (z - w), rho)
        v = alpha * xt + (1 - alpha) * z
        zp = project(v + w)
        wp = w + v - zp
        z_out = zp
        tracer.maybe(k, zp)
        check = k % o["check_every"] == 0 or k == options.max_iter
        adapt = bool(o["adapt_every"]) and k % o["adapt_every"] == 0
        if check or adapt:
            y_hat = rho * (xt - z + w)  # = 2b - 2 Q~ x~
            prim = float(np.max(np.abs(xt - zp)))
            dual = rho * float(np.max(np.abs(z - zp + (alpha - 1) * (xt - z))))
            y_abs = rho * float(np.max(np.abs(wp)))
            scale_p = max(float(np.max(np.abs(xt))), float(np.max(np.abs(zp))), 1e-300)
            scale_d = max(float(np.max(np.abs(b2 - y_hat))), float(np.max(np.abs(b2))), y_abs,
                          1e-300)
            r_prim, r_dual = prim / scale_p, dual / scale_d
        if check and isinstance(gram, WideFactorSolver):
            # y^ = 2b - 2 Q x~ recomputed from x~ (Q~ = Q for a wide A): the bound holds
            # whatever the rounding of the Woodbury x-step
            Qz, Qx = gram.exact_pair(zp, xt)
            y_hat = b2 - 2.0 * Qx
            zQz = float(zp @ Qz)
            f_z = zQz - float(b2 @ zp) + yty
            cert = (max(float((zp - xt) @ (Qz - Qx)), 0.0) + support_function(K, y_hat)
                    - float(y_hat @ zp))
            gap = cert / max(f_z, floor)
            trunc = 0.0  # F = A^T exactly: no factor share
        elif check:
            Qz = gram_times(sc, zp)
            zQz = float(zp @ Qz)
            f_z = zQz - float(b2 @ zp) + yty
            approx = max(zQz - gram.quad(zp), 0.0)  # z^T (Q - Q~) z: the factor's share
            cert = (gram.quad(zp - xt) + approx + support_function(K, y_hat)
                    - float(y_hat @ zp))
            gap = cert / max(f_z, floor)
            trunc = approx / max(f_z, floor)
        if check and getattr(gram, "single", False):
            single_gaps.append(gap)
            if gap <= SINGLE_UNTIL * options.tol or (len(single_gaps) > 5 and
                                                      gap > 0.5 * single_gaps[-6]):
                gram.release_single()  # near the tolerance, or the float32 floor: float64
                counts["single_iterations"] = k
        if check:
            xt_check = xt
            history.append((k, time.perf_counter() - t0, gap, r_prim, r_dual, rho))
            if options.verbose:
                print(f"admm {k:6d} f {f_z:.12e} gap {gap:.2e} r_p {r_prim:.2e} "
                      f"r_d {r_dual:.2e} rho {rho:.2e}")
            if gap <= options.tol:
                status = "optimal"
                break
            if (not getattr(gram, "single", False)  # float32 steps: the certificate decides
                    and prim <= o["eps_abs"] + o["eps_rel"] * scale_p
                    and dual <= o["eps_abs"] + o["eps_rel"] * scale_d):
                # residuals converged: optimal unless the fixed point is another problem's,
                # the factor's approximation z^T (Q - Q~) z alone above the tolerance
                status = "optimal" if trunc <= RESIDUAL_GAP_SLACK * options.tol else "failed"
                break
        if time.perf_counter() > deadline:
            status = "time_limit"
            break

        (z, w), rho = next_state([z, w], [zp, wp], rho,
                                 (prim, dual, y_abs, r_prim) if adapt else None)

    tracer.add(z_out)
    solve_seconds = time.perf_counter() - t0
    info = {"r_prim": r_prim, "r_dual": r_dual, "certified_gap": gap, "rho": rho, **counts,
            "factor": gram.kind, "rank": gram.rank, "factor_seconds": factor_seconds,
            "eps_abs": o["eps_abs"], "eps_rel": o["eps_rel"], "gap_tol": options.tol,
            "anderson": int(o["anderson"]), "history": history,
            #: the point of the certificate's dual bound (problem units): x~ of the last check
            "dual_point": problem.from_scaled(xt_check) if xt_check is not None else None}
    return Result(backend=NAME, x=problem.from_scaled(z_out), status=status, iterations=k,
                  build_seconds=build_seconds, solve_seconds=solve_seconds,
                  trace=tracer.finish(problem),
                  message=f"admm {status} after {k} iterations (certified gap {gap:.2e})"
                  + ("; the residuals converged to the factor's approximate problem: use a "
                     "smaller rank_tol" if status == "failed" else ""),
                  info=info)
