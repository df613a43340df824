"""Linear fits of measured data to an LTM, for model selection and localisation on real data.

The data of one measured channel, y (m,), are modelled as ``y = A x + B c + e``: A the LTM
(m, n), B (m, k) a background basis (:func:`background_basis`: nothing, a constant, or an
affine plane over the wall: room light), c its unknown coefficients and e white noise. The
background is eliminated exactly: with Q an orthonormal basis of range(B), A and y are
projected onto its complement (``A~ = A - Q Q^T A``, ``y~ = y - Q Q^T y``), which gives the
same minimiser over x as fitting c as free unknowns; the fitted background is then
``Q Q^T (y - A x)`` (:func:`background_of`).

:class:`Spectrum` holds the eigendecomposition of A~^T A~ (from the Gram A^T A, updated for each
background in O(n^2 k)): Tikhonov fits ``x(lam) = argmin ||A~ x - y~||^2 + lam ||x||^2`` of any
channel and any weight in closed form, with the residual RSS(lam), the effective number of
parameters df(lam) = sum s_i^2 / (s_i^2 + lam) (the trace of the hat matrix) and generalised
cross-validation GCV(lam) = m' RSS / (m' - df)^2 (m' = m - k). :func:`tikhonov_fit` chooses lam
by GCV on a wide grid and reports AIC = m' log(RSS / m') + 2 p and BIC = m' log(RSS / m') +
p log m', p = df + k (+ the model's own fitted parameters, given by the caller): the
information criteria of a penalised linear fit with its effective degrees of freedom
(Hastie, Tibshirani and Friedman, *Elements of Statistical Learning*, 7.6 and 7.7).
These fits are unconstrained (no non-negativity): a linear-Gaussian yardstick for comparing
models and positions, not the reconstruction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import AMBIENT_FITS, Scene

#: relative Tikhonov weights (x sigma_1^2) GCV chooses among
GCV_GRID = np.logspace(-12, 0, 97)
BACKGROUND_PARAMETERS = {"none": 0, "constant": 1, "plane": 3}


def background_basis(scene: Scene, kind: str | None = None, n_out: int = 1) -> np.ndarray:
    """(m, k) basis of the background ``kind`` (default the scene's ``ambient.fit``) over the
    LTM's rows (patch by patch, ``n_out`` components, s0 only): none (k = 0), constant (1), plane
    (3: 1, x, y of the patch centre, centred and scaled to the region of interest)."""
    kind = kind or ("none" if scene.ambient is None else scene.ambient.fit)
    if kind not in AMBIENT_FITS:
        raise ValueError(f"background: must be one of {AMBIENT_FITS}, got {kind!r}")
    ca = scene.camera
    P = ca.patch_centers()
    cols = [np.ones(len(P))]
    if kind == "plane":
        cols += [(P[:, 0] - ca.roi_center[0]) / ca.roi_size[0],
                 (P[:, 1] - ca.roi_center[1]) / ca.roi_size[1]]
    B = np.zeros((len(P) * n_out, 0 if kind == "none" else len(cols)))
    for j, c in enumerate(cols[:B.shape[1]]):
        B[0::n_out, j] = c
    return B


def orthonormal(B: np.ndarray) -> np.ndarray:
    """An orthonormal basis (m, k) of range(B) (QR)."""
    return np.linalg.qr(B)[0] if B.shape[1] else B


def project_out(Q: np.ndarray, M: np.ndarray) -> np.ndarray:
    """M - Q Q^T M for an orthonormal Q (m, k) and M (m,) or (m, n)."""
    return M - Q @ (Q.T @ M) if Q.shape[1] else np.array(M, float, copy=True)


def background_of(Q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The fitted background Q Q^T r of the residual r = y - A x (zeros without a basis)."""
    return Q @ (Q.T @ r) if Q.shape[1] else np.zeros_like(r)


def gram(A: np.ndarray) -> np.ndarray:
    """A^T A (n, n) by the symmetric rank-k update (half of a general product's flops)."""
    from scipy.linalg.blas import dsyrk

    A = np.asarray(A, dtype=np.float64)
    G = dsyrk(1.0, A, trans=1) if A.flags.c_contiguous else dsyrk(1.0, A.T, trans=0)
    return np.triu(G) + np.triu(G, 1).T


@dataclass
class Spectrum:
    """A~^T A~ = V diag(s2) V^T of a background-projected LTM (module docstring)."""

    s2: np.ndarray  #: eigenvalues, descending, >= 0
    V: np.ndarray  #: eigenvectors (n, n)
    m_eff: int  #: rows minus background parameters
    k: int  #: background parameters

    @classmethod
    def of(cls, A: np.ndarray, Q: np.ndarray, G: np.ndarray | None = None) -> "Spectrum":
        """The spectrum of A projected off range(Q); ``G`` = A^T A when already computed."""
        G = gram(A) if G is None else G
        if Q.shape[1]:
            W = A.T @ Q
            G = G - W @ W.T
        s2, V = np.linalg.eigh(G)
        return cls(np.maximum(s2[::-1], 0.0), V[:, ::-1], A.shape[0] - Q.shape[1], Q.shape[1])

    def curve(self, A: np.ndarray, Q: np.ndarray, y: np.ndarray, lams) -> dict:
        """RSS, df and GCV of the Tikhonov fits of data y at absolute weights ``lams``."""
        yp = project_out(Q, y)
        z = self.V.T @ (A.T @ yp)  # = diag(s) U^T y~
        yy = float(yp @ yp)
        lams = np.atleast_1d(np.asarray(lams, float))
        f = self.s2[None, :] / (self.s2[None, :] + lams[:, None])  # filter factors
        with np.errstate(divide="ignore", invalid="ignore"):
            beta2 = np.where(self.s2 > 0, z * z / np.where(self.s2 > 0, self.s2, 1.0), 0.0)
        rss = yy - np.sum((1.0 - (1.0 - f) ** 2) * beta2[None, :], axis=1)
        rss = np.maximum(rss, 0.0)
        df = f.sum(axis=1)
        gcv = self.m_eff * rss / np.maximum(self.m_eff - df, 1e-12) ** 2
        return {"rss": rss, "df": df, "gcv": gcv, "yy": yy, "z": z}

    def solution(self, z: np.ndarray, lam: float) -> np.ndarray:
        """x(lam) from ``curve``'s z."""
        return self.V @ (z / (self.s2 + lam))


def tikhonov_fit(spec: Spectrum, A: np.ndarray, Q: np.ndarray, y: np.ndarray, *,
                 lam_rel: float | None = None, extra_parameters: int = 0) -> dict:
    """The Tikhonov fit of data ``y`` at ``lam_rel`` x sigma_1^2 (default: chosen by GCV over
    :data:`GCV_GRID`): relative weight, RSS, the relative residual ``||r|| / ||y - mean y||``,
    df, GCV, AIC and BIC (module docstring; ``extra_parameters`` counts the model's own fitted
    parameters), the solution x and the fitted background's mean."""
    s1 = float(spec.s2[0]) if spec.s2.size and spec.s2[0] > 0 else 1.0
    grid = GCV_GRID if lam_rel is None else np.array([float(lam_rel)])
    c = spec.curve(A, Q, y, grid * s1)
    i = int(np.argmin(c["gcv"]))
    lam = float(grid[i])
    x = spec.solution(c["z"], lam * s1)
    r = y - A @ x
    bg = background_of(Q, r)
    r = r - bg
    rss = float(r @ r)
    p = float(c["df"][i]) + spec.k + extra_parameters
    m = spec.m_eff
    ll = m * np.log(max(rss, 1e-300) / m)
    yc = y - y.mean()
    return {"lam_rel": lam, "rss": rss, "relative_residual": float(np.sqrt(rss / (yc @ yc))),
            "df": float(c["df"][i]), "gcv": float(c["gcv"][i]), "parameters": p,
            "aic": float(ll + 2 * p), "bic": float(ll + p * np.log(m)), "x": x,
            "background_mean": float(bg.mean()) if bg.size else 0.0,
            "at_grid_end": i in (0, len(grid) - 1) and lam_rel is None}


def truth_fit(A: np.ndarray, y: np.ndarray, x_true: np.ndarray, B: np.ndarray) -> dict:
    """The model's explanation of data y by the true image: y ~ s A x_true + B c with a fitted
    scale s and background c (least squares): s, c, the relative residual
    ``||y - s A x_true - B c|| / ||y - mean y||`` and the residual itself."""
    M = np.column_stack([A @ x_true, B])
    coef, *_ = np.linalg.lstsq(M, y, rcond=None)
    r = y - M @ coef
    yc = y - y.mean()
    return {"scale": float(coef[0]), "background": coef[1:].tolist(),
            "relative_residual": float(np.linalg.norm(r) / np.linalg.norm(yc)), "residual": r}


__all__ = ["BACKGROUND_PARAMETERS", "GCV_GRID", "Spectrum", "background_basis", "background_of",
           "gram", "orthonormal", "project_out", "tikhonov_fit", "truth_fit"]
