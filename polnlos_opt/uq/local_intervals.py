"""Pereyra's HPD threshold and the local credible intervals of s0 on it (Pereyra 2017), for
:mod:`.map_region` (whose docstring defines U, C~_alpha and gamma~_alpha).

Local credible intervals (Pereyra's Section 4.2), per pixel or per b x b superpixel J: the
s0 values xi in [0, I_max] for which the point x(xi) stays in C~_alpha, where x(xi) is x^
with every pixel p of J set to (xi, xi t_p), t_p = s_p / s0_p its MAP's normalised
polarisation (0 at s0 = 0). Both Stokes sets are cones cut at s0 = I_max, so x(xi) is
feasible for every xi in [0, I_max] and the path is a line: U(x(xi)) is a quadratic in xi
for a Tikhonov prior (closed-form roots, then the bounds), and a quadratic plus the TV of the
few difference groups J touches for a TV prior (convex: vectorised bisection on U). For a
single pixel x(s0_p) = x^, so its interval always contains the MAP; a superpixel's constant
value may be excluded at every xi (interval NaN, counted).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.sparse as sp

from ..problem import Problem, ProblemError
from ..problem.regularisers import group_norms

BISECTION_STEPS = 60  #: halvings of each interval end (TV): 2^-60 of I_max
COLUMN_BLOCK = 512  #: superpixels per block of the A D products (memory m x block)


def validity_floor(n: int) -> float:
    """4 exp(-n / 3): Pereyra's bound holds for alpha in (validity_floor(n), 1)."""
    return 4.0 * math.exp(-n / 3.0)


def tau_alpha(alpha: float, n: int) -> float:
    """sqrt(16 log(3 / alpha) / n); ValueError outside alpha in (4 exp(-n/3), 1)."""
    if not (n >= 1 and 0 < alpha < 1):
        raise ValueError(f"alpha: must be in (0, 1) with n >= 1, got alpha={alpha}, n={n}")
    if not alpha > validity_floor(n):
        raise ValueError(f"alpha {alpha:g}: Pereyra's bound holds only for alpha > "
                         f"4 exp(-n/3) = {validity_floor(n):.3g} at n = {n} unknowns")
    return math.sqrt(16.0 * math.log(3.0 / alpha) / n)


def threshold(u_map: float, alpha: float, n: int) -> float:
    """gamma~_alpha = U(x_MAP) + n tau_alpha + n (module docstring)."""
    return float(u_map) + n * tau_alpha(alpha, n) + n


def superpixel_labels(problem: Problem, size: int) -> np.ndarray:
    """Superpixel index (n_pixels,) of every pixel: size x size blocks of the image grid
    (a 1-D image: runs of ``size``); 1 = every pixel its own."""
    if not (isinstance(size, (int, np.integer)) and size >= 1):
        raise ValueError(f"superpixel: must be an integer >= 1, got {size!r}")
    P = problem.n_pixels
    shape = tuple(problem.image_shape) if problem.image_shape else (1, P)
    if len(shape) == 1:
        shape = (1, shape[0])
    if shape[0] * shape[1] != P:
        raise ProblemError(f"image_shape {shape}: does not hold the {P} pixels")
    r, c = np.divmod(np.arange(P), shape[1])
    cols = -(-shape[1] // size)
    lab = (r // size) * cols + c // size
    _, lab = np.unique(lab, return_inverse=True)
    return lab


class LocalIntervals:
    """The local credible intervals of s0 on the line x(xi) of every superpixel (module
    docstring), from one set of per-superpixel coefficients; :meth:`interval` per alpha."""

    def __init__(self, post: Problem, sigma: float, x_map: np.ndarray, labels: np.ndarray):
        self.post, self.sigma = post, float(sigma)
        self.x = np.asarray(x_map, float)
        c, P, I = post.n_components, post.n_pixels, float(post.I_max)
        self.labels = np.asarray(labels)
        self.n_super = int(self.labels.max()) + 1
        X = self.x.reshape(P, c)
        s0 = X[:, 0]
        with np.errstate(invalid="ignore", divide="ignore"):
            dirs = np.where(s0[:, None] > 0, X / np.where(s0 > 0, s0, 1.0)[:, None], 0.0)
        dirs[:, 0] = 1.0  # (1, t_p): the pixel's block per unit of xi
        count = np.bincount(self.labels, minlength=self.n_super)
        self.xi0 = np.bincount(self.labels, weights=s0, minlength=self.n_super) / count
        self.t_lo, self.t_hi = -self.xi0, I - self.xi0  # xi in [0, I_max]
        rows = np.arange(P * c)
        cols = np.repeat(self.labels, c)
        D = sp.csc_matrix((dirs.ravel(), (rows, cols)), shape=(P * c, self.n_super))
        # w = x(xi0) - x^: the superpixel at its mean s0 (0 for single pixels)
        W = sp.csc_matrix(((self.xi0[self.labels][:, None] * dirs - X).ravel(), (rows, cols)),
                          shape=(P * c, self.n_super))
        W.eliminate_zeros()
        self.D, self.W = D, W
        smooth = dataclasses.replace(post, tv_weight=0.0) if post.has_tv else post
        g = smooth.gradient(self.x) / (2 * self.sigma ** 2)  # grad of U's smooth part
        pen = post.lam * np.asarray(post.tikhonov_diag, float) ** 2
        dHd, wHd, wHw = (np.zeros(self.n_super) for _ in range(3))
        for j0 in range(0, self.n_super, COLUMN_BLOCK):
            blk = slice(j0, min(j0 + COLUMN_BLOCK, self.n_super))
            AD, AW = post.op.matmat(D[:, blk]), post.op.matmat(W[:, blk])
            dHd[blk] = np.einsum("ij,ij->j", AD, AD)
            wHd[blk] = np.einsum("ij,ij->j", AW, AD)
            wHw[blk] = np.einsum("ij,ij->j", AW, AW)
        dHd += np.asarray(D.multiply(D).T @ pen).ravel()
        wHd += np.asarray(W.multiply(D).T @ pen).ravel()
        wHw += np.asarray(W.multiply(W).T @ pen).ravel()
        s2 = self.sigma ** 2
        # U_smooth(x(xi0 + t)) - U_smooth(x^) = qa t^2 + qb t + qc (exact: U_smooth quadratic)
        self.qa = 0.5 * dHd / s2
        self.qb = np.asarray(D.T @ g).ravel() + wHd / s2
        self.qc = np.asarray(W.T @ g).ravel() + 0.5 * wHw / s2
        self.beta = post.tv_weight / (2 * s2) if post.has_tv else 0.0
        if self.beta > 0:
            self._tv_pairs()

    def _tv_pairs(self):
        """The TV difference groups each superpixel's line touches: base and direction of
        every (group, superpixel) pair, and the group's norm at the MAP."""
        op = self.post.tv_op
        OD, OW = (op @ self.D).tocsc(), (op @ self.W).tocsc()
        # every group a superpixel's entries enter (also those inside it, where op D = 0)
        touch = (abs(op) @ (abs(self.D) + abs(self.W))).tocoo()
        pat = sp.coo_matrix((np.ones(touch.nnz), (touch.row // 2, touch.col)),
                            shape=(op.shape[0] // 2, self.n_super)).tocsr()
        pat.sum_duplicates()
        pat = pat.tocoo()
        g, J = pat.row, pat.col
        G0 = op @ self.x
        self.pair_J = J
        self.pair_base = np.stack([G0[2 * g] + _entries(OW, 2 * g, J),
                                   G0[2 * g + 1] + _entries(OW, 2 * g + 1, J)], axis=1)
        self.pair_dir = np.stack([_entries(OD, 2 * g, J), _entries(OD, 2 * g + 1, J)], axis=1)
        self.pair_ref = group_norms(G0)[g]

    def excess(self, t: np.ndarray, margin: float, which=None) -> np.ndarray:
        """U(x(xi0 + t)) - U(x^) - margin per superpixel (``which``: those indices, t per
        index); negative inside the region."""
        idx = np.arange(self.n_super) if which is None else np.asarray(which)
        t = np.asarray(t, float)
        h = self.qa[idx] * t * t + self.qb[idx] * t + self.qc[idx] - margin
        if self.beta > 0:
            pos = np.full(self.n_super, -1)
            pos[idx] = np.arange(idx.size)
            k = pos[self.pair_J]
            sel = k >= 0
            v = self.pair_base[sel] + t[k[sel], None] * self.pair_dir[sel]
            dtv = np.hypot(v[:, 0], v[:, 1]) - self.pair_ref[sel]
            h = h + self.beta * np.bincount(k[sel], weights=dtv, minlength=idx.size)
        return h

    def interval(self, alpha: float, u_map: float) -> tuple[np.ndarray, np.ndarray, dict]:
        """(lower, upper) of s0 per superpixel (NaN where no xi stays in the region) and the
        threshold's parts, for the region at level 1 - alpha."""
        n = self.post.n
        tau = tau_alpha(alpha, n)
        margin = n * tau + n
        lo_t, hi_t = (self._closed_form(margin) if self.beta == 0
                      else self._bisection(margin))
        lo, hi = self.xi0 + lo_t, self.xi0 + hi_t
        parts = {"alpha": float(alpha), "level": 1.0 - float(alpha), "tau_alpha": tau,
                 "margin": margin, "gamma": float(u_map) + margin, "u_map": float(u_map),
                 "empty": int(np.sum(np.isnan(lo)))}
        return lo, hi, parts

    def _closed_form(self, margin):
        a, b, c = self.qa, self.qb, self.qc - margin
        disc = b * b - 4 * a * c
        ok = (a > 0) & (disc >= 0)
        root = np.sqrt(np.where(ok, disc, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            q = -0.5 * (b + np.copysign(root, b))  # stable roots q / a and c / q
            r1 = np.where(ok, q / np.where(a > 0, a, 1.0), np.nan)
            r2 = np.where(ok & (q != 0), c / np.where(q != 0, q, 1.0), r1)
        lo, hi = np.minimum(r1, r2), np.maximum(r1, r2)
        flat = (a <= 0) & (np.abs(b) == 0) & (c <= 0)  # U does not change along the line
        lo, hi = np.where(flat, self.t_lo, lo), np.where(flat, self.t_hi, hi)
        lo, hi = np.maximum(lo, self.t_lo), np.minimum(hi, self.t_hi)
        empty = ~(lo <= hi)
        return np.where(empty, np.nan, lo), np.where(empty, np.nan, hi)

    def _bisection(self, margin):
        """Convex excess along each line: find a point inside (t = 0, else the minimiser by
        golden-section search), then bisect towards each end."""
        S = self.n_super
        inside = np.zeros(S)
        h0 = self.excess(inside, margin)
        bad = np.flatnonzero(h0 > 0)
        if bad.size:
            a, b = self.t_lo[bad].copy(), self.t_hi[bad].copy()
            phi = (math.sqrt(5) - 1) / 2
            for _ in range(BISECTION_STEPS + 20):
                c1, c2 = b - phi * (b - a), a + phi * (b - a)
                left = self.excess(c1, margin, bad) <= self.excess(c2, margin, bad)
                b, a = np.where(left, c2, b), np.where(left, a, c1)
            inside[bad] = 0.5 * (a + b)
        h_in = self.excess(inside, margin)
        ends = []
        for bound in (self.t_lo, self.t_hi):
            end = bound.copy()
            out = np.flatnonzero((self.excess(bound, margin) > 0) & (h_in <= 0))
            a, b = inside[out].copy(), bound[out].copy()  # a inside, b outside
            for _ in range(BISECTION_STEPS):
                mid = 0.5 * (a + b)
                ins = self.excess(mid, margin, out) <= 0
                a, b = np.where(ins, mid, a), np.where(ins, b, mid)
            end[out] = a
            ends.append(np.where(h_in <= 0, end, np.nan))
        return ends[0], ends[1]

    def point(self, j: int, xi: float) -> np.ndarray:
        """x(xi) of superpixel j (n,): x^ with its pixels at (xi, xi t_p)."""
        d = self.D[:, j].toarray().ravel()
        w = self.W[:, j].toarray().ravel()
        return self.x + w + (xi - self.xi0[j]) * d


def _entries(M: sp.csc_matrix, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """M[rows[k], cols[k]] for every k (0 where not stored)."""
    return np.asarray(M[rows, cols]).ravel()


__all__ = ["LocalIntervals", "superpixel_labels", "tau_alpha", "threshold", "validity_floor"]
