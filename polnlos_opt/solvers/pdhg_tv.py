"""``pdhg``: preconditioned primal-dual splitting for total variation (Chambolle & Pock 2011,
with the diagonal preconditioning of Pock & Chambolle, ICCV 2011, and Condat's
over-relaxation), the data term through one cached factorisation.

Scaled problem (:class:`~polnlos_opt.problem.core.ScaledProblem`): minimise f(u) + g(E u),
f(u) = u^T Q u - 2 b^T u + y^T y (the data term with the Tikhonov diagonal), E = [I; beta op]
(op the stacked TV gradient), g(z1, z2) = i_K(z1) + (tv_hat / beta) sum_g ||z2_g||. With the
diagonal steps of Pock-Chambolle for alpha = 1 on E (tau_j = 1 / sum_i |E_ij|, sigma_i =
1 / sum_j |E_ij|, then tau scaled by s and sigma by 1 / s: s the primal-dual balance), one
iteration is

    u~ = (2 Q + T^-1)^-1 (T^-1 u + 2 b - q - beta op^T p)          (prox of f: dense inverse)
    q~ = q + S1 (2 u~ - u) - S1 P_K(S1^-1 q + 2 u~ - u)            (prox of i_K*, Moreau)
    p~ = P_disc(p + S2 beta op (2 u~ - u), tv_hat / beta)          (prox of the TV conjugate)
    (u, q, p) <- (u, q, p) + relax ((u~, q~, p~) - (u, q, p))

(relax in (0, 2), default 1.8), converging since ||S^1/2 E T^1/2|| <= 1 (Pock-Chambolle,
Lemma 2). T is fixed, so 2 Q + T^-1 is inverted once (Cholesky and its inverse, n^3 flops;
an iteration is one dsymv over n^2 / 2 entries, the sparse TV products and the projections;
cached across a weight search's reweighted copies with ``reuse_factor``, as admm's).
``scale`` s (default "auto": 1 / :func:`.admm_tv.rho_auto`, the reciprocal of admm's TV
penalty) and ``tv_scale`` beta balance the blocks; "auto" (default) is 2 beta_admm^2 (:func:`.admm_tv.tv_scale_auto`: here
the TV dual's step is beta / (2 s) where admm's penalty is rho beta_admm^2). Measured on the
default benchmark's glossy-close-tv linear problems (iterations to a certified 1e-7, loaded
machine): bl 0.07 at TV weight 1e-5: scale 1e3 410, 3e2 890, 3e3 930; bl 0 at 1e-6: beta 0.5
(admm's own) 2800, 0.125 (2 beta_admm^2) 780.

Stopping and the answer are admm's (:mod:`.admm_tv`): the certificate of the feasible point
z = P_K(S1^-1 q + 2 u~ - u) of the K block is its Lagrangian bound at u~ and the TV dual
beta p~ (:func:`polnlos_opt.problem.certificate.certify_at`, ``info["dual_point"]`` = u~),
evaluated with Q at every check (:func:`split_bound`); the active-set Newton polish of
:mod:`.tv_polish` joins in below 1e-2, and the run stops when certify_at confirms the best
point's certificate <= ``options.tol``. A problem without TV (E = I) stops on the split's bound itself, the
bound of :func:`polnlos_opt.problem.certificate.certify` at the dual point u~.
Options (``extra``): x0, scale, tv_scale, relax, check_every, polish, reuse_factor,
blas_threads.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
from scipy.linalg import blas

from ..problem.regularisers import group_norms, project_groups
from ..problem.verdict import GAP_FLOOR
from ..problem.constraints import support_function
from .admm_parts import projector, start_point
from .admm_tv import rho_auto, tv_scale_auto
from .base import (Result, SolverOptions, auto_or_positive, check, known_options, solve_with,
                   start_clock)
from .tv_run import (FactorCache, Finisher, check_dense_memory, dense_inverse, dense_supports,
                     tv_result)

NAME = "pdhg"
DEFAULTS = {"x0": None, "scale": "auto", "tv_scale": "auto", "relax": 1.8, "check_every": 10,
            "polish": True, "reuse_factor": False, "blas_threads": 1}
_CACHE = FactorCache()  #: x-step inverses kept for runs with ``reuse_factor``


def supports(problem):
    return dense_supports(problem, "pdhg", "x-step inverse")


def _options(options: SolverOptions) -> dict:
    o = known_options(options, "pdhg", DEFAULTS)
    auto_or_positive(o, "scale")
    auto_or_positive(o, "tv_scale")
    check(isinstance(o["relax"], (int, float)) and 0 < o["relax"] < 2, "relax", "in (0, 2)",
          repr(o["relax"]))
    check(int(o["check_every"]) >= 1, "check_every", ">= 1", o["check_every"])
    return o


def steps(op: sp.spmatrix, n: int, beta: float, s: float):
    """(T (n,), S1 (n,), S2 (rows of op,)): Pock-Chambolle's alpha = 1 steps on
    E = [I; beta op], T scaled by s and S by 1 / s."""
    col = 1.0 + beta * np.asarray(abs(op).sum(axis=0)).ravel()
    row = beta * np.asarray(abs(op).sum(axis=1)).ravel()
    return s / col, np.full(n, 1.0 / s), 1.0 / (s * np.maximum(row, 1e-300))


class _Inverse:
    """(2 Q + diag(1 / T))^-1 as the upper triangle of its dense inverse (dsymv)."""

    def __init__(self, Q: np.ndarray, T: np.ndarray):
        check_dense_memory(Q.shape[0], "pdhg")
        M = 2.0 * Q
        M[np.diag_indices_from(M)] += 1.0 / T
        self.inv = dense_inverse(M, "2Q + T^-1")

    def __call__(self, v):
        return blas.dsymv(1.0, self.inv, v, lower=0)


def split_bound(sc, z, ut, p_tv, Qz=None) -> float:
    """The split's bound at (z feasible, u~ any, p_tv TV dual in its discs), relative: with
    v = 2 b - 2 Q u~ - op^T p_tv (exact Q), f(z) - min f <= (z - u~)^T Q (z - u~)
    + [sigma_K(v) - v^T z] + [tv_hat TV(z) - p_tv^T op z] (each term >= 0)."""
    Q, b2, tv, op = sc.gram, 2.0 * sc.Aty, sc.tv_weight, _tv_operator(sc)
    d = z - ut
    Qz = Q @ z if Qz is None else Qz
    Qd = Qz - Q @ ut
    v = b2 - 2.0 * (Qz - Qd) - np.asarray(op.T @ p_tv).ravel()
    Dz = op @ z
    tv_z = float(np.sum(group_norms(Dz)))
    f = float(z @ Qz) - float(b2 @ z) + sc.yty + tv * tv_z
    cert = max(float(d @ Qd), 0.0) + max(support_function(sc.constraints, v) - float(v @ z), 0.0) \
        + max(tv * tv_z - float(p_tv @ Dz), 0.0)
    return cert / max(f, GAP_FLOOR * sc.yty, np.finfo(float).tiny)


def _tv_operator(sc) -> sp.csr_matrix:
    """The TV operator, or an empty (0, n) one without TV (E = I)."""
    return sp.csr_matrix(sc.tv_op) if sc.has_tv else sp.csr_matrix((0, sc.n))


def solve(problem, options: SolverOptions) -> Result:
    return solve_with(_solve, problem, options, _options(options))


def _solve(problem, options, o, build_seconds) -> Result:
    sc = problem.scaled
    n, K, tv = sc.n, sc.constraints, float(sc.tv_weight) if sc.has_tv else 0.0
    project = projector(K)
    op = _tv_operator(sc)
    opT = sp.csr_matrix(op.T)
    beta = 2.0 * tv_scale_auto(tv) ** 2 if o["tv_scale"] == "auto" else float(o["tv_scale"])
    s = 1.0 / rho_auto(tv) if o["scale"] == "auto" else float(o["scale"])
    relax = float(o["relax"])
    tracer, t0, deadline = start_clock(options)
    T, S1, S2 = steps(op, n, beta, s)
    inv, reused = _CACHE.get((sc.gram,), (beta, s), lambda: _Inverse(sc.gram, T),
                             bool(o["reuse_factor"]))
    factor_seconds = time.perf_counter() - t0
    b2 = 2.0 * sc.Aty
    radius = tv / beta
    if not sc.has_tv:
        o = {**o, "polish": False}
    u = start_point(problem, o["x0"], project)
    q = np.zeros(n)
    p = np.zeros(op.shape[0])
    if o["x0"] is not None:  # the duals of a warm start from stationarity, as admm's
        Du = op @ u
        norms = np.repeat(group_norms(Du), 2)
        p = np.where(norms > 0, radius * Du / np.maximum(norms, 1e-300), 0.0)
        q = b2 - 2.0 * (sc.gram @ u) - beta * (opT @ p)
    finish = Finisher(problem, options.tol, deadline, enabled=bool(o["polish"]))
    z = u.copy()
    status, k, own = "max_iter", 0, float("inf")
    history = []
    for k in range(1, options.max_iter + 1):
        ut = inv(u / T + b2 - q - beta * (opT @ p))
        ubar = 2.0 * ut - u
        w = q / S1 + ubar
        z = project(w)
        qt = S1 * (w - z)
        pt = project_groups(p + S2 * (beta * (op @ ubar)), radius)
        u += relax * (ut - u)
        q += relax * (qt - q)
        p += relax * (pt - p)
        tracer.maybe(k, z)
        if k % o["check_every"] == 0 or k == options.max_iter:
            p_tv = project_groups(beta * pt, tv)
            own = split_bound(sc, z, ut, p_tv)
            history.append((k, time.perf_counter() - t0, own))
            if options.verbose:
                print(f"pdhg {k:6d} split bound {own:.2e}")
            if sc.has_tv and finish.offer(z, p_tv, ut, group_norms(pt) < radius * (1 - 1e-12),
                                          own) or not sc.has_tv and own <= options.tol:
                status = "optimal"
                break
        if time.perf_counter() > deadline:
            status = "time_limit"
            break
    p_tv = project_groups(beta * pt, tv) if k > 0 else project_groups(beta * p, tv)
    ut_last = ut if k > 0 else None
    if sc.has_tv:
        own = split_bound(sc, z, ut, p_tv) if k > 0 else float("inf")
        u_best, p_best, v_best, gap = finish.final(z, p_tv, ut_last, own)
    else:  # the split's bound at the last iterate is the answer's certificate
        u_best, p_best, v_best = z, None, ut_last
        gap = own = split_bound(sc, z, ut, np.zeros(0)) if k > 0 else float("inf")
    info = {"certified_gap": gap, "split_bound": own, "tv_dual": p_best,
            "dual_point": None if v_best is None else problem.from_scaled(v_best), "scale": s,
            "tv_scale": beta, "relax": relax, "factor_seconds": factor_seconds,
            "factor_reused": reused, "gap_tol": options.tol, **finish.info(),
            "history": history}
    return tv_result(NAME, "pdhg", problem, (status, k, u_best, z, gap), tracer, finish,
                     build_seconds, info)
