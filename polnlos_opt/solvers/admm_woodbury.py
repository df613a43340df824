"""(2 Q + rho I)^-1 for a wide A without forming Q: Woodbury on A (k x n, k < n).

With Q = A^T A + diag(t), t = lam d^2 (scaled units) and D = diag(2 t + rho):

    (2 A^T A + D)^-1 v = D^-1 v - D^-1 A^T K^-1 A D^-1 v,   K = I / 2 + A D^-1 A^T  (k x k)

K >= I / 2, so its Cholesky factor is well conditioned for every rho. A new rho costs one
k x k Cholesky: K = I / 2 + sum_g G_g / (2 t_g + rho) over the distinct values t_g of t
(G_g = A_g A_g^T over the columns with t = t_g, formed once; a general t falls back to one
k x n x k product per rho); an iteration costs two products with A (4 k n flops) instead of
the n x n matrix. Used by :mod:`.admm` for a compressed problem (A = S_k V_k^T), where Q
(n x n) would not fit: 19 GB at a 128 x 128 monitor's n = 49,152.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

#: at most this many distinct Tikhonov values get a precomputed A_g A_g^T
MAX_GROUPS = 4


class WoodburySolver:
    """(2 Q + rho I)^-1 and products with Q = A^T A + diag(t) from A (k, n) itself; Q~ = Q."""

    kind = "woodbury"

    def __init__(self, A: np.ndarray, t: np.ndarray):
        self.A = np.ascontiguousarray(A, dtype=float)
        self.t = np.asarray(t, float)
        self.rank = self.A.shape[0]
        self.factorisations = 0
        values = np.unique(self.t)
        self.groups = None
        if values.size <= MAX_GROUPS:
            self.groups = [(float(v), self._gram(self.t == v)) for v in values]
        self._rho, self._factor, self._dinv = None, None, None

    def _gram(self, mask):
        Ag = self.A[:, mask]
        return Ag @ Ag.T

    def _prepare(self, rho: float) -> None:
        dinv = 1.0 / (2.0 * self.t + rho)
        if self.groups is not None:
            K = sum(G / (2.0 * v + rho) for v, G in self.groups)
        else:
            K = (self.A * dinv) @ self.A.T
        K = np.array(K)
        K[np.diag_indices_from(K)] += 0.5
        self._factor = sla.cho_factor(K, lower=True, check_finite=False)
        self._rho, self._dinv = rho, dinv
        self.factorisations += 1

    def solve(self, v, rho):
        """(2 Q + rho I)^-1 v."""
        if rho != self._rho:
            self._prepare(rho)
        dv = self._dinv * v
        return dv - self._dinv * (self.A.T @ sla.cho_solve(self._factor, self.A @ dv,
                                                           check_finite=False))

    def apply(self, v) -> np.ndarray:
        """Q v."""
        return self.A.T @ (self.A @ v) + self.t * v

    def quad(self, v) -> float:
        """v^T Q v."""
        Av = self.A @ v
        return float(Av @ Av + v @ (self.t * v))


def use_woodbury(sc, factor: str) -> bool:
    """True when admm should use :class:`WoodburySolver`: asked for ("woodbury"), or the
    default "lowrank" factor on a wide A (fewer rows than columns) whose n x n Q is not
    formed (a compressed problem: A = S_k V_k^T)."""
    if factor == "woodbury":
        return True
    return factor == "lowrank" and not sc.has_tv and sc.A.shape[0] < sc.A.shape[1]
