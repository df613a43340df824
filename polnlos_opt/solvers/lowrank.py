"""A low-rank factor of the data Gram matrix whose truncation follows the accuracy asked for.

The scaled objective f_hat(u) = u^T (A^T A + lam D^2) u - 2 q^T u + y^T y (||A_hat||_2 = 1)
is replaced by f_W(u) with A^T A ~ W^T W, W (r, n) a greedy pivoted Cholesky factor; the
remainder E = A^T A - W^T W is PSD, so for every u

    0 <= f_hat(u) - f_W(u) = u^T E u <= trace(E) ||u||^2.

The minimiser u_W of f_W over K then satisfies f_hat(u_W) - f* <= u_W^T E u_W <=
trace(E) ||u_W||^2 (f_W <= f_hat everywhere and f_W(u_W) <= f_W(u*) <= f_hat(u*)). The
truncation is chosen so that this bound, relative to the objective, is below ``tol``
(:func:`trace_tolerance`: ``TRUNCATION_SHARE`` of it, from a start point's objective and norm),
and the bound at the answer is recorded (:func:`truncation_bound`); a backend refactors
tighter when the a-posteriori bound exceeds ``tol`` (the start's estimate was optimistic).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

#: share of the tolerance the a-priori truncation may use (the rest is the solver's)
TRUNCATION_SHARE = 0.1
#: ||u||^2 of the answer is estimated as this multiple of the start's (a-posteriori checked)
NORM_GROWTH = 4.0
#: the optimum's objective is estimated as this share of the start's (a-posteriori checked)
F_DROP = 0.01
#: the greedy factorisation runs to this rank at most; a higher rank is LAPACK's (dpstrf)
GREEDY_MAX_RANK = 256


def pivoted_cholesky(G: np.ndarray, trace_tol: float,
                     max_rank: int | None = None) -> tuple[np.ndarray, float]:
    """Low-rank factor W (r, n) with G ~ W^T W, greedy diagonal pivoting.

    Stops when the trace of the PSD remainder G - W^T W is <= trace_tol, or at r = max_rank
    (default n); returns (W, remainder trace). Cost O(n r^2).
    """
    n = G.shape[0]
    max_rank = n if max_rank is None else min(n, int(max_rank))
    diag = G.diagonal().astype(float).copy()
    W = np.zeros((max_rank, n))
    r = 0
    remainder = float(np.sum(np.maximum(diag, 0.0)))
    while r < max_rank and remainder > trace_tol:
        j = int(np.argmax(diag))
        if diag[j] <= 0.0:
            break
        row = (G[j] - W[:r, j] @ W[:r]) / np.sqrt(diag[j])
        W[r] = row
        diag -= row ** 2
        diag[j] = 0.0
        r += 1
        remainder = float(np.sum(np.maximum(diag, 0.0)))
    return W[:r].copy(), remainder


def dpstrf(G: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray, int]:
    """(L, piv, rank) of LAPACK's pivoted Cholesky of G (F order, overwritten where LAPACK
    can), stopped when the largest remaining pivot is below ``tol``."""
    L, piv, rank, info = lapack.dpstrf(G, tol=tol, lower=1, overwrite_a=1)
    if info < 0:
        raise RuntimeError(f"dpstrf: illegal argument {-info}")
    return L, piv, int(rank)


def lapack_factor(G: np.ndarray, trace_tol: float) -> tuple[np.ndarray, float]:
    """The same kind of factor by LAPACK's blocked pivoted Cholesky (dpstrf, far faster than
    :func:`pivoted_cholesky` at high rank): stopped once every remaining pivot is below
    trace_tol / n, so the remainder's trace is <= trace_tol; returns (W, a bound on it: the
    smaller of (n - r) trace_tol / n and the computed trace(G) - ||W||_F^2 plus its rounding)."""
    n = G.shape[0]
    pivot_tol = max(trace_tol, 0.0) / n
    L, piv, rank = dpstrf(np.array(G, order="F"), pivot_tol)
    W = np.zeros((rank, n))
    W[:, np.asarray(piv, int) - 1] = np.tril(L)[:, :rank].T
    trace = float(np.trace(G))
    computed = max(trace - float(np.sum(W * W)), 0.0) + 64 * np.finfo(float).eps * abs(trace)
    return W, min((n - rank) * pivot_tol, computed)


def capped_factor(sc, trace_tol: float, max_share: float, *, high_rank: bool = False):
    """(W, remainder trace) of A^T A at ``trace_tol`` if its rank is <= max_share n (and, unless
    ``high_rank``, <= GREEDY_MAX_RANK), else (None, remainder): a factor of higher rank saves
    nothing over Q itself. ``high_rank`` finishes a high rank with LAPACK's blocked code."""
    cap = max(1, int(max_share * sc.n))
    if not high_rank:
        cap = min(cap, GREEDY_MAX_RANK)
    _ = sc.gram  # its callers need Q beside the factor: formed once, the factor's A^T A from it
    G = data_gram(sc)
    W, remainder = pivoted_cholesky(G, trace_tol, min(cap + 1, GREEDY_MAX_RANK))
    if remainder > trace_tol and W.shape[0] < cap + 1:  # a high rank: LAPACK's blocked code
        W, remainder = lapack_factor(G, trace_tol)
    if W.shape[0] > cap or remainder > trace_tol:
        return None, remainder
    return W, remainder


def data_gram(sc) -> np.ndarray:
    """A_hat^T A_hat, dense (n, n), C order, a fresh array (:func:`.admm_linalg.data_factor`
    overwrites it): Q copied with its diagonal removed when the problem already holds Q."""
    if "gram" in sc.__dict__:
        AtA = np.array(sc.gram)
        AtA[np.diag_indices_from(AtA)] -= sc.lam * sc.d ** 2
        return AtA
    return np.ascontiguousarray(sc.op.gram())


def trace_tolerance(sc, u0: np.ndarray, tol: float) -> float:
    """trace(E) allowed so that trace(E) ||u||^2 <= TRUNCATION_SHARE tol f_hat, estimated at
    the start u0 (scaled units): ||u||^2 ~ NORM_GROWTH ||u0||^2 (at least 1), f_hat ~
    F_DROP f_hat(u0) (at least GAP_FLOOR y^T y, the gap's own floor)."""
    from ..problem.verdict import GAP_FLOOR

    f0 = float(sc.objective(u0))
    norm2 = max(NORM_GROWTH * float(u0 @ u0), 1.0)
    return TRUNCATION_SHARE * tol * max(F_DROP * f0, GAP_FLOOR * sc.yty) / norm2


def rank_tolerance(sc, u0: np.ndarray, options) -> float:
    """The trace tolerance of a run: ``options.extra["rank_tol"]`` (>= 0) when set, else
    :func:`trace_tolerance` at the start u0 for ``options.tol``."""
    if "rank_tol" in options.extra:
        tol = float(options.extra["rank_tol"])
        if not tol >= 0:
            raise ValueError(f"extra['rank_tol']: must be >= 0, got {tol}")
        return tol
    return trace_tolerance(sc, u0, float(options.tol))


def truncation_bound(remainder: float, sc, u: np.ndarray) -> dict:
    """The bound on f_hat(u) - f* due to the truncation at the answer u: absolute (scaled
    units) and relative to f_hat(u)."""
    bound = float(remainder) * float(u @ u)
    return {"truncation_bound": bound,
            "truncation_bound_rel": bound / max(float(sc.objective(u)), np.finfo(float).tiny)}


__all__ = ["F_DROP", "NORM_GROWTH", "TRUNCATION_SHARE", "capped_factor", "data_gram", "lapack_factor",
           "dpstrf", "pivoted_cholesky",
           "rank_tolerance", "trace_tolerance", "truncation_bound"]
