"""The ``admm`` backend on total-variation problems (:func:`solve_tv`, called by
:func:`polnlos_opt.solvers.admm.solve` when ``problem.has_tv``; options and their defaults are
``admm``'s, with ``TV_DEFAULTS`` on top).

Total variation (``problem.has_tv``; :func:`solve_tv`): f(u) + tv_hat sum_g ||(op u)_g||, split
as E u = (z1, z2), E = [I; beta op], z1 in K, the TV term on z2 (weight tv_hat / beta):

    x~ = (2Q + rho H)^-1 (2b + rho (z1 - w1) + rho beta op^T (z2 - w2)),  H = I + beta^2 op^T op
    v1 = alpha x~ + (1 - alpha) z1,  v2 = alpha beta op x~ + (1 - alpha) z2
    z1 = P_K(v1 + w1),  z2 = shrink(v2 + w2, tv_hat / (beta rho)),  w += v - z

Penalties: the K block's rho and the TV block's rho beta^2 are fixed, from the TV weight
(``rho0`` "auto" for TV: :func:`rho_auto`, 1e-3 (tv_hat / 1e-5)^0.25; ``tv_scale`` "auto":
:func:`tv_scale_auto`, beta = 0.5 (tv_hat / 1e-5)^0.11; both on coarse grids so a weight
search reuses factorisations), and ``adapt_every`` 0 (no residual balancing: a new rho
costs a new factorisation). Measured on the default benchmark's glossy-close-tv linear
problem at black level 0.07 reweighted over 1e-7..1e-4 (relative objective above the
certified optimum after 300 / 1000 iterations): the former defaults (rho0 1e-2, beta 4,
residual balancing every 50) 1.2e-2 / 2.3e-3 at weight 1e-5 (balancing settled at rho 6e-5);
rho 1e-3, beta 0.5: 2.5e-6 / optimal there, but at 1e-7 1.6e-3 / 2.1e-4 (rho 3e-4, beta 0.5:
3.0e-3 / 8.4e-6) and at 1e-4 5.7e-5 / 6.6e-6 (3e-3, 0.5: 7.7e-6 / 3.9e-8); iterations to a
certified 1e-4 at 1e-7: rho 1e-3 with beta 0.125 3080, the fitted rule (3.2e-4, 0.30) 620.

Linear algebra (``tv_factor``): ``"dense"`` (default up to ``DENSE_MAX_N`` unknowns,
:class:`TVDenseSolver`) inverts 2Q + rho H once (Cholesky, then its inverse: n^3 flops, and
an iteration is one symmetric matrix-vector product, BLAS dsymv over n^2 / 2 entries);
measured at n = 1200 (one core, loaded): setup 0.22 s and 0.62 ms per iteration, against
0.76 s and 2.2 ms for ``"split"`` (:class:`TVSplitSolver`: the low-rank factor F of A^T A and
the diagonal in the sparse part, per iteration one sparse solve and 4 n r flops, per new rho
one sparse LU, r sparse solves and n r^2 flops) and 0.09 s and 4.0 ms for two triangular
solves with the Cholesky factor. ``"spectral"`` (:class:`TVSpectralSolver`) keeps the
low-rank factor M of Q and H sparse (one sparse LU), and Woodbury gives
(2 Q~ + rho H)^-1 v = (H^-1 v - N diag(1 / (S_H + rho / 2)) N^T v) / rho, where
M^T H^-1 M = W diag(S_H) W^T and N = H^-1 M W: a new rho is free, an iteration costs 4 n
rank(Q) flops. With ``reuse_factor`` (a weight search over ``reweighted`` copies of one
problem) the last factorisations are kept in this module and reused when Q, the TV operator,
rho and beta are the same objects and values: the TV weight does not enter 2Q + rho H.

Stopping and the answer: the certificate is the Lagrangian bound of the feasible iterate
z1 at the split's point x~ and the TV dual p = P_disc(beta rho w2): with
v = -(grad g(x~) + op^T p)

    f(z1) - min f <= (z1 - x~)^T Q (z1 - x~) + [sigma_K(v) - v^T z1] + [tv_hat TV(z1) - p^T op z1],

every term >= 0 (:func:`polnlos_opt.problem.certificate.certify_at`, which the verdict
computes from the answer's ``info["dual_point"]`` and ``info["tv_dual"]``). admm evaluates
it with Q at every check (``info["admm_gap"]``; with a low-rank factor on Q~, the term
z1^T (Q - Q~) z1 >= 0 left out) and stops when certify_at confirms it <= ``options.tol``.
Where it is not yet within the tolerance but below 1e-2, the run also hands (z1, p, the
groups where z2 = 0) to the active-set Newton polish (:mod:`.tv_polish`, ``polish`` True by
default), which identifies the faces and flat groups and solves the problem restricted to
them (its certificate: the bound at v = the polished point itself); a polish that does not
certify leaves the run going (retried after the bound fell 3x, at most about half the time
polishing). The answer is the best-certified point of the run with ``info["tv_dual"]``,
``info["dual_point"]`` (None: the answer itself) and ``info["certified_gap"]``.
``factor="chol"`` is not available with TV.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg import blas

from ..problem.constraints import support_function
from ..problem.regularisers import group_norms, project_groups, shrink_groups
from ..problem.verdict import GAP_FLOOR
from .admm_linalg import SpectralSolver, make_gram_solver, pivoted_factor
from .admm_parts import NAME, NextState, scaled_setup, start_point
from .base import Result, SolverOptions, start_clock
from .tv_run import FactorCache, Finisher, check_dense_memory, dense_inverse, tv_result


class TVSpectralSolver(SpectralSolver):
    """(2 M M^T + rho H)^-1 for any rho, H = I + beta^2 op^T op (module docstring); v^T Q~ v
    as :class:`.admm_linalg.SpectralSolver`'s."""

    def __init__(self, M: np.ndarray, H: sp.spmatrix):
        self.M, self.MT = M, M.T
        self.H_solve = spla.factorized(sp.csc_matrix(H))
        N0 = self.H_solve(M) if M.shape[1] else np.zeros_like(M)
        S, W = np.linalg.eigh(M.T @ N0)
        self.N, self.S = N0 @ W, np.maximum(S, 0.0)
        self.NT = self.N.T
        self.rank = S.size
        self._rho, self._coef = None, None

    def solve(self, v, rho):
        if rho != self._rho:
            self._rho, self._coef = rho, 1.0 / (self.S + 0.5 * rho)
        return (self.H_solve(v) - self.N @ (self._coef * (self.NT @ v))) / rho

    def gram_times(self, v) -> np.ndarray:
        """Q~ v."""
        return self.M @ (self.MT @ v)


class TVSplitSolver:
    """(2 Q~ + rho (I + B))^-1 with B = beta^2 op^T op and Q~ = F F^T + lam diag(d^2):
    the low-rank factor F of A^T A alone (pivoted Cholesky; r ~ 100 on the thesis-size linear
    LTM instead of ~970 for Q, whose Tikhonov diagonal lifts the rank) and the diagonal moved
    into the sparse part, H = rho (I + B) + 2 lam diag(d^2). By Woodbury

        (2 F F^T + H)^-1 v = H^-1 v - G (G^T v),  G = H^-1 F L^-T,  L L^T = I / 2 + F^T H^-1 F,

    so an iteration costs one sparse solve and 4 n r flops; a new rho costs one sparse LU,
    r sparse solves and r^2 n flops for L (``factorisations`` counts them)."""

    kind = "split"

    def __init__(self, F: np.ndarray, diag: np.ndarray, B: sp.spmatrix):
        self.F, self.FT, self.diag = F, F.T, np.asarray(diag, float)
        self.B = sp.csc_matrix(B)
        self.I = sp.identity(F.shape[0], format="csc")
        self.rank = F.shape[1]
        self.factorisations = 0
        self._rho = None

    def _factor(self, rho):
        H = (rho * (self.I + self.B) + sp.diags(2.0 * self.diag)).tocsc()
        self._H_solve = spla.factorized(H)
        G = self._H_solve(self.F) if self.rank else np.zeros_like(self.F)
        C = self.FT @ G
        C[np.diag_indices_from(C)] += 0.5
        L = sla.cholesky(0.5 * (C + C.T), lower=True, check_finite=False)
        self.G = sla.solve_triangular(L, G.T, lower=True, check_finite=False).T
        self.GT = self.G.T
        self._rho = rho
        self.factorisations += 1

    def solve(self, v, rho):
        if rho != self._rho:
            self._factor(rho)
        return self._H_solve(v) - self.G @ (self.GT @ v)

    def quad(self, v) -> float:
        """v^T Q~ v."""
        m = self.FT @ v
        return float(m @ m + v @ (self.diag * v))

    def gram_times(self, v) -> np.ndarray:
        """Q~ v."""
        return self.F @ (self.FT @ v) + self.diag * v


def lowrank_data_factor(sc, rank_tol: float) -> np.ndarray:
    """F (n, r) with A^T A ~ F F^T (pivoted Cholesky of Q - lam diag(d^2), remainder PSD;
    ``rank_tol`` relative to its largest row 1-norm)."""
    AtA = np.array(sc.gram, order="F")
    AtA[np.diag_indices_from(AtA)] -= sc.lam * sc.d ** 2
    return pivoted_factor(AtA, rank_tol * float(np.max(np.sum(np.abs(AtA), axis=1))))


_TV_FACTOR_CACHE = FactorCache()  #: kept for runs with ``reuse_factor`` (module docstring)
#: largest n factorised densely by default (an n x n inverse: 288 MB at n = 6000)
DENSE_MAX_N = 6000


class TVDenseSolver:
    """(2 Q + rho H)^-1, H = I + B, for one rho: the dense inverse (upper triangle) of the
    Cholesky factor, applied by dsymv (module docstring); Q~ = Q exactly."""

    kind = "dense"

    def __init__(self, Q: np.ndarray, B: sp.spmatrix, rho: float):
        n = Q.shape[0]
        check_dense_memory(n, "admm")
        M = 2.0 * Q
        M[np.diag_indices_from(M)] += rho
        Bc = sp.coo_matrix(rho * B)
        np.add.at(M, (Bc.row, Bc.col), Bc.data)
        self._inv = dense_inverse(M, "2Q + rho H")
        self.Q, self.rho, self.rank = Q, rho, n
        self.factorisations = 1

    def solve(self, v, rho):
        if rho != self.rho:
            raise ValueError("TVDenseSolver: factorised for one rho (adapt_every must be 0)")
        return blas.dsymv(1.0, self._inv, v, lower=0)

    def quad(self, v) -> float:
        return float(v @ (self.Q @ v))

    def gram_times(self, v) -> np.ndarray:
        return self.Q @ v


def tv_scale_auto(tv_hat: float) -> float:
    """beta of ``tv_scale="auto"``: 0.5 (tv_hat / 1e-5)^0.11, on a grid of 2^(1/2) steps in
    [1/8, 2] (module docstring; the grid lets a weight search reuse factorisations)."""
    if not tv_hat > 0:
        return 0.5
    e = round(2.0 * np.log2(0.5 * (tv_hat / 1e-5) ** 0.11))
    return float(2.0 ** (min(max(e, -6), 2) / 2.0))


def rho_auto(tv_hat: float) -> float:
    """rho of ``rho0="auto"`` on TV problems: 1e-3 (tv_hat / 1e-5)^0.25, on a grid of
    quarter decades in [1e-4, 1e-2] (module docstring)."""
    if not tv_hat > 0:
        return 1e-3
    e = round(4.0 * (np.log10(1e-3) + 0.25 * np.log10(tv_hat / 1e-5)))
    return float(10.0 ** (min(max(e, -16), -8) / 4.0))


def _tv_gram_solver(sc, op, opT, beta: float, rho: float, o: dict):
    """(x-step solver for Q, rho and beta, reused?), reused with ``o["reuse_factor"]`` when
    Q and the TV operator are the very same objects (a TV reweighting of one problem,
    :func:`polnlos_opt.problem.weights.reweighted`) and the rest of the key agrees."""
    Q, kind = sc.gram, o["tv_factor"]
    key = (kind, o["factor"], float(o["rank_tol"]), beta, rho if kind == "dense" else None)

    def build():
        B = beta ** 2 * (opT @ op)
        if kind == "dense":
            return TVDenseSolver(Q, B, rho)
        if kind == "split":
            return TVSplitSolver(lowrank_data_factor(sc, o["rank_tol"]), sc.lam * sc.d ** 2, B)
        gram0 = make_gram_solver(Q, o["factor"], o["rank_tol"])
        return TVSpectralSolver(gram0.M, sp.identity(Q.shape[0], format="csc") + B)

    return _TV_FACTOR_CACHE.get((Q, sc.tv_op), key, build, o["reuse_factor"])


def solve_tv(problem, options: SolverOptions, o: dict, build_seconds: float) -> Result:
    sc, b, yty, n, K, project = scaled_setup(problem)
    op = sp.csr_matrix(sc.tv_op)
    opT = sp.csr_matrix(op.T)
    tv = float(sc.tv_weight)
    beta = tv_scale_auto(tv) if o["tv_scale"] == "auto" else float(o["tv_scale"])
    if o["tv_factor"] == "auto":
        o = {**o, "tv_factor": "dense" if n <= DENSE_MAX_N else "split"}
    if o["tv_factor"] == "spectral" and o["factor"] == "chol":
        raise ValueError("factor: 'chol' is not available for TV problems with tv_factor "
                         "'spectral'; use 'lowrank' or 'eig'")
    if o["tv_factor"] == "dense" and o["adapt_every"]:
        raise ValueError("adapt_every: the dense TV factorisation is for one rho; use 0 or "
                         "tv_factor 'split'")
    z1 = start_point(problem, o["x0"], project)
    z2 = beta * (op @ z1)
    n1, n2 = n, z2.size

    tracer, t0, deadline = start_clock(options)
    rho = rho_auto(tv) if o["rho0"] == "auto" else float(o["rho0"])
    alpha = float(o["alpha"])
    gram, reused = _tv_gram_solver(sc, op, opT, beta, rho, o)
    factor_seconds = time.perf_counter() - t0

    b2 = 2.0 * b
    floor = max(GAP_FLOOR * yty, np.finfo(float).tiny)
    w1, w2 = np.zeros(n1), np.zeros(n2)
    if o["x0"] is not None:
        # dual warm start: p = tv_hat (op x0)_g / ||(op x0)_g|| (0 on flat groups) and the
        # box/cone multiplier from stationarity, rho w1 = 2b - 2Q x0 - op^T p (as in _solve)
        Dz = op @ z1
        norms = np.repeat(group_norms(Dz), 2)
        p0 = np.where(norms > 0, tv * Dz / np.maximum(norms, 1e-300), 0.0)
        w2 = p0 / (beta * rho)
        w1 = (2.0 * b - 2.0 * gram.gram_times(z1) - opT @ p0) / rho
    finish = Finisher(problem, options.tol, deadline, enabled=bool(o["polish"]))
    z_out, p_out = z1.copy(), project_groups((beta * rho) * w2, tv)
    status, k = "max_iter", 0
    r_prim = r_dual = own = float("inf")
    counts = {"rho_changes": 0, "anderson_rejected": 0}
    next_state = NextState(o, 2, counts)
    history = []
    for k in range(1, options.max_iter + 1):
        xt = gram.solve(b2 + rho * (z1 - w1) + (rho * beta) * (opT @ (z2 - w2)), rho)
        e2 = beta * (op @ xt)
        v1 = alpha * xt + (1 - alpha) * z1
        v2 = alpha * e2 + (1 - alpha) * z2
        z1p = project(v1 + w1)
        z2p = shrink_groups(v2 + w2, tv / (beta * rho))
        w1p, w2p = w1 + v1 - z1p, w2 + v2 - z2p
        z_out = z1p
        tracer.maybe(k, z1p)
        check = k % o["check_every"] == 0 or k == options.max_iter
        adapt = bool(o["adapt_every"]) and k % o["adapt_every"] == 0
        if check or adapt:
            prim = max(float(np.max(np.abs(xt - z1p))), float(np.max(np.abs(e2 - z2p))))
            d1 = z1 - z1p + (alpha - 1) * (xt - z1)
            d2 = z2 - z2p + (alpha - 1) * (e2 - z2)
            dual = rho * float(np.max(np.abs(d1 + beta * (opT @ d2))))
            y_abs = rho * float(np.max(np.abs(w1p + beta * (opT @ w2p))))
            scale_p = max(float(np.max(np.abs(xt))), float(np.max(np.abs(z1p))),
                          float(np.max(np.abs(e2))), float(np.max(np.abs(z2p))), 1e-300)
            scale_d = max(float(np.max(np.abs(b2))), y_abs, 1e-300)
            r_prim, r_dual = prim / scale_p, dual / scale_d
        if check:
            # admm's own bound, the Lagrangian bound at (x~, p) on the factor's Q~ (module
            # docstring; exact for the dense factor, else the term z^T (Q - Q~) z >= 0 is
            # left out here and the verdict's computation decides)
            zQz_low = gram.quad(z1p)
            Dz = op @ z1p
            tv_z = float(np.sum(group_norms(Dz)))
            lin = yty - float(b2 @ z1p) + tv * tv_z
            p_out = project_groups((beta * rho) * w2p, tv)
            v = b2 - 2.0 * gram.gram_times(xt) - opT @ p_out
            cert = (gram.quad(z1p - xt) + max(support_function(K, v) - float(v @ z1p), 0.0)
                    + max(tv * tv_z - float(p_out @ Dz), 0.0))
            own = cert / max(zQz_low + lin, floor)
            flat = group_norms(z2p) == 0.0
            done = finish.offer(z1p, p_out, xt, flat, own)
            history.append((k, time.perf_counter() - t0, own, r_prim, r_dual, rho))
            if options.verbose:
                best = finish.best[3] if finish.best is not None else float("inf")
                print(f"admm-tv {k:6d} f {zQz_low + lin:.12e} own gap {own:.2e} certified "
                      f"{best:.2e} r_p {r_prim:.2e} r_d {r_dual:.2e} rho {rho:.2e}")
            if done:
                status = "optimal"
                break
        if time.perf_counter() > deadline:
            status = "time_limit"
            break

        (z1, z2, w1, w2), rho = next_state([z1, z2, w1, w2], [z1p, z2p, w1p, w2p], rho,
                                           (prim, dual, y_abs, r_prim) if adapt else None)

    if k > 0:
        p_out = project_groups((beta * rho) * w2p, tv)
    checked = k > 0 and history and history[-1][0] == k  # own belongs to the last iterate
    u_best, p_best, v_best, gap = finish.final(z_out, p_out, xt if k > 0 else None,
                                               own if checked else float("inf"))
    info = {"r_prim": r_prim, "r_dual": r_dual, "certified_gap": gap, "admm_gap": own,
            "rho": rho, **counts,
            "tv_dual": p_best,  #: the answer's TV dual (scaled units), for the certificate
            #: the point of its Lagrangian bound (problem units; None: the answer itself)
            "dual_point": None if v_best is None else problem.from_scaled(v_best),
            "factor": gram.kind if hasattr(gram, "kind") else o["factor"],
            "rank": gram.rank, "factorisations": getattr(gram, "factorisations", 1),
            "factor_seconds": factor_seconds, "factor_reused": reused, "gap_tol": options.tol,
            "tv_scale": beta, "anderson": int(o["anderson"]), **finish.info(),
            "history": history}
    return tv_result(NAME, "admm (TV)", problem, (status, k, u_best, z_out, gap), tracer, finish,
                     build_seconds, info)
