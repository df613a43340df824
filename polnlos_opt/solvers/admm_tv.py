"""The ``admm`` backend on total-variation problems (:func:`solve_tv`, called by
:func:`polnlos_opt.solvers.admm.solve` when ``problem.has_tv``; options and their defaults are
``admm``'s, with ``TV_DEFAULTS`` on top).

Total variation (``problem.has_tv``; :func:`solve_tv`): f(u) + tv_hat sum_g ||(op u)_g||, split
as E u = (z1, z2), E = [I; beta op], z1 in K, the TV term on z2 (weight tv_hat / beta):

    x~ = (2Q~ + rho H)^-1 (2b + rho (z1 - w1) + rho beta op^T (z2 - w2)),  H = I + beta^2 op^T op
    v1 = alpha x~ + (1 - alpha) z1,  v2 = alpha beta op x~ + (1 - alpha) z2
    z1 = P_K(v1 + w1),  z2 = shrink(v2 + w2, tv_hat / (beta rho)),  w += v - z

Linear algebra (``tv_factor``): ``"split"`` (default, :class:`TVSplitSolver`) factors A^T A
alone, Q~ = F F^T + lam diag(d^2) with F of rank r (pivoted Cholesky as above; r = 102 on the
thesis-size linear LTM, where Q's Tikhonov diagonal lifts the rank of Q to ~970), and puts the
diagonal into the sparse part: per iteration one sparse solve and 4 n r flops, per new rho
one sparse LU and r sparse solves. ``"spectral"`` (:class:`TVSpectralSolver`) keeps the
low-rank factor M of Q (``factor``) and H sparse (one sparse LU), and Woodbury gives
(2 Q~ + rho H)^-1 v = (H^-1 v - N diag(1 / (S_H + rho / 2)) N^T v) / rho, where
M^T H^-1 M = W diag(S_H) W^T and N = H^-1 M W: a new rho is free, an iteration costs 4 n
rank(Q) flops. ``tv_scale`` = beta (default 4) balances the two blocks once; measured on the
thesis scene (linear model, noise 1e-3, relative TV weight 1e-3, 6 s budget) the certified
gap reached 2e-4 (beta 0.35), 7e-5 (1), 1.4e-5 (2), 1.1e-5 (4); balancing rho on the
scale-normalised dual residual instead was 100x worse. Defaults of TV runs (``TV_DEFAULTS``):
alpha 1.8, adapt_every 50, no Anderson. Measured (thesis scene, linear model, noise 1e-3,
relative TV weight 8.15e-5, 1e-6 certified gap, one loaded machine): spectral with the plain
defaults 1620 iterations, 6.1 s; split 1670, 2.7 s (factor 0.3 s instead of 1.1 s, ~1.3 ms
per iteration instead of 3.3); split with ``TV_DEFAULTS`` 870, 1.6 s. Measured and not
adopted: a warm start from the Tikhonov solution (1310 instead of 1000 iterations on this
problem, 1790 instead of 2020 on a second seed, and the Tikhonov solve costs a rank-970
factorisation), separate residual-balanced penalties for the two blocks (no fewer
iterations on four problems), Anderson memory 3 or 10.

Certificate (the same idea on the full objective): the TV dual
p = beta rho w2 lies in the discs of radius tv_hat after the shrink step, and with
v = -(grad g~(x~) + op^T p)

    f(z1) - min f <= (z1 - x~)^T Q~ (z1 - x~) + z1^T (Q - Q~) z1 + [sigma_K(v) - v^T z1]
                     + [tv_hat TV(z1) - p^T op z1],

every term >= 0; a TV run claims ``optimal`` only when this certified relative gap is
<= ``options.tol`` (no residual-based stop). The checks evaluate it without the term
z1^T (Q - Q~) z1 >= 0 (which needs a dense Q product, ~2 ms at n = 2700) and add it only once
the rest is <= tol, so the gap that stops the run is always the full one; the ``history``
gaps before that are the cheaper lower bound. ``factor="chol"`` is not available with TV.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg import lapack

from ..problem.constraints import support_function
from ..problem.regularisers import group_norms, project_groups, shrink_groups
from ..problem.verdict import GAP_FLOOR
from .admm_linalg import make_gram_solver
from .admm_parts import NAME, Anderson, projector, start_point
from .base import Result, SolverOptions, Tracer


class TVSpectralSolver:
    """(2 M M^T + rho H)^-1 for any rho, H = I + beta^2 op^T op (module docstring)."""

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

    def quad(self, v) -> float:
        """v^T Q~ v."""
        m = self.MT @ v
        return float(m @ m)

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
    n = AtA.shape[0]
    bound = float(np.max(np.sum(np.abs(AtA), axis=1)))
    L, piv, rank, info = lapack.dpstrf(AtA, tol=rank_tol * bound, lower=1, overwrite_a=1)
    if info < 0:
        raise RuntimeError(f"dpstrf: illegal argument {-info}")
    F = np.zeros((n, rank))
    F[piv - 1] = np.tril(L[:, :rank])
    return F


#: the last TV factorisation, kept only for runs with ``reuse_factor`` (module docstring)
_TV_FACTOR_CACHE: dict = {}


def _tv_gram_solver(sc, op, opT, beta: float, o: dict):
    """(TVSpectralSolver for Q and beta, reused?). With ``o["reuse_factor"]`` the last one is
    kept and reused when Q and the TV operator are the very same objects (a TV reweighting of
    one problem, :func:`polnlos_opt.problem.weights.reweighted`) and factor, rank_tol and beta
    agree."""
    Q, tv_op = sc.gram, sc.tv_op
    key = (o["tv_factor"], o["factor"], float(o["rank_tol"]), beta)
    last = _TV_FACTOR_CACHE.get("last")
    if o["reuse_factor"] and last is not None and last[0] is Q and last[1] is tv_op \
            and last[2] == key:
        return last[3], True
    B = beta ** 2 * (opT @ op)
    if o["tv_factor"] == "split":
        gram = TVSplitSolver(lowrank_data_factor(sc, o["rank_tol"]), sc.lam * sc.d ** 2, B)
    else:
        gram0 = make_gram_solver(Q, o["factor"], o["rank_tol"])
        gram = TVSpectralSolver(gram0.M, sp.identity(Q.shape[0], format="csc") + B)
        del gram0
    if o["reuse_factor"]:
        _TV_FACTOR_CACHE["last"] = (Q, tv_op, key, gram)
    return gram, False


def solve_tv(problem, options: SolverOptions, o: dict, build_seconds: float) -> Result:
    sc = problem.scaled
    Q, b, yty = sc.gram, sc.Aty, sc.yty
    n = sc.n
    K = sc.constraints
    project = projector(K)
    op = sp.csr_matrix(sc.tv_op)
    opT = sp.csr_matrix(op.T)
    tv, beta = float(sc.tv_weight), float(o["tv_scale"])
    if o["tv_factor"] == "spectral":
        if o["factor"] == "chol":
            raise ValueError("factor: 'chol' is not available for TV problems with tv_factor "
                             "'spectral'; use 'lowrank' or 'eig'")
    z1 = start_point(problem, o["x0"], project)
    z2 = beta * (op @ z1)
    n1, n2 = n, z2.size

    tracer = Tracer(options.trace)
    tracer.start()
    t0 = tracer.t0
    deadline = t0 + options.time_limit
    gram, reused = _tv_gram_solver(sc, op, opT, beta, o)
    factor_seconds = time.perf_counter() - t0

    rho, alpha = float(o["rho0"]), float(o["alpha"])
    b2 = 2.0 * b
    floor = max(GAP_FLOOR * yty, np.finfo(float).tiny)
    accel = Anderson(int(o["anderson"])) if o["anderson"] else None
    w1, w2 = np.zeros(n1), np.zeros(n2)
    if o["x0"] is not None:
        # dual warm start: p = tv_hat (op x0)_g / ||(op x0)_g|| (0 on flat groups) and the
        # box/cone multiplier from stationarity, rho w1 = 2b - 2Q x0 - op^T p (as in _solve)
        Dz = op @ z1
        norms = np.repeat(group_norms(Dz), 2)
        p0 = np.where(norms > 0, tv * Dz / np.maximum(norms, 1e-300), 0.0)
        w2 = p0 / (beta * rho)
        w1 = (2.0 * b - 2.0 * gram.gram_times(z1) - opT @ p0) / rho
    z_out = z1.copy()
    fallback, res_prev = None, np.inf
    status, k = "max_iter", 0
    r_prim = r_dual = gap = float("inf")
    counts = {"rho_changes": 0, "anderson_rejected": 0, "exact_checks": 0}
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
        adapt = k % o["adapt_every"] == 0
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
            # cheap bound first: z^T (Q - Q~) z >= 0 is left out until the rest certifies
            zQz_low = gram.quad(z1p)
            Dz = op @ z1p
            tv_z = float(np.sum(group_norms(Dz)))
            lin = yty - float(b2 @ z1p) + tv * tv_z
            p = project_groups((beta * rho) * w2p, tv)
            v = b2 - 2.0 * gram.gram_times(xt) - opT @ p
            cert = (gram.quad(z1p - xt) + max(support_function(K, v) - float(v @ z1p), 0.0)
                    + max(tv * tv_z - float(p @ Dz), 0.0))
            gap = cert / max(zQz_low + lin, floor)
            if gap <= options.tol:
                counts["exact_checks"] += 1
                zQz = float(z1p @ (Q @ z1p))
                cert += max(zQz - zQz_low, 0.0)
                gap = cert / max(zQz + lin, floor)
            history.append((k, time.perf_counter() - t0, gap, r_prim, r_dual, rho))
            if options.verbose:
                print(f"admm-tv {k:6d} f {zQz_low + lin:.12e} gap {gap:.2e} r_p {r_prim:.2e} "
                      f"r_d {r_dual:.2e} rho {rho:.2e}")
            if gap <= options.tol:
                status = "optimal"
                break
        if time.perf_counter() > deadline:
            status = "time_limit"
            break

        res = float(np.sqrt(np.sum((z1p - z1) ** 2) + np.sum((z2p - z2) ** 2)
                            + np.sum((w1p - w1) ** 2) + np.sum((w2p - w2) ** 2)))
        if adapt and prim > 0 and dual > 0 and y_abs > 0:
            new = float(np.clip(rho * np.sqrt(r_prim / (dual / y_abs)), 1e-10, 1e10))
            if new > o["adapt_ratio"] * rho or new < rho / o["adapt_ratio"]:
                z1, z2, w1, w2 = z1p, z2p, w1p * (rho / new), w2p * (rho / new)
                rho = new
                counts["rho_changes"] += 1
                fallback, res_prev = None, np.inf
                if accel is not None:
                    accel.reset()
                continue
        if accel is None:
            z1, z2, w1, w2 = z1p, z2p, w1p, w2p
        elif fallback is not None and res > o["anderson_guard"] * res_prev:
            accel.reset()
            counts["anderson_rejected"] += 1
            (z1, z2, w1, w2), fallback, res_prev = fallback, None, np.inf
        else:
            nxt = accel.extrapolate(np.concatenate([z1, z2, w1, w2]),
                                    np.concatenate([z1p, z2p, w1p, w2p]))
            fallback, res_prev = (z1p, z2p, w1p, w2p), res
            z1, z2 = nxt[:n1], nxt[n1:n1 + n2]
            w1, w2 = nxt[n1 + n2:2 * n1 + n2], nxt[2 * n1 + n2:]

    tracer.add(z_out)
    solve_seconds = time.perf_counter() - t0
    tv_dual = project_groups((beta * rho) * w2p, tv) if k > 0 else None
    info = {"r_prim": r_prim, "r_dual": r_dual, "certified_gap": gap, "rho": rho, **counts,
            "tv_dual": tv_dual,  #: the last TV dual (scaled units), for independent certificates
            "factor": "split" if isinstance(gram, TVSplitSolver) else o["factor"],
            "rank": gram.rank,
            "factorisations": getattr(gram, "factorisations", 1),
            "factor_seconds": factor_seconds, "factor_reused": reused, "gap_tol": options.tol,
            "tv_scale": beta, "anderson": int(o["anderson"]),
            "history": history}
    return Result(backend=NAME, x=problem.from_scaled(z_out), status=status, iterations=k,
                  build_seconds=build_seconds, solve_seconds=solve_seconds,
                  trace=tracer.finish(problem),
                  message=f"admm (TV) {status} after {k} iterations (certified gap {gap:.2e})",
                  info=info)

