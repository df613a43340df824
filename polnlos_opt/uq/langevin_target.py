"""The posterior as proximal Langevin samplers see it: a smooth Gaussian part in low-rank form,
the Stokes set and a TV prior through their proximal maps, and the preconditioner.

Posterior (physical units, x (n,) pixel by pixel; the model of :mod:`.posterior`)::

    pi(x) ∝ exp(-U(x) - beta TV(x)) 1_K(x),
    U(x) = ||A x - y||^2 / (2 sigma^2) + x^T diag(prior) x / 2,    beta = tv_weight / (2 sigma^2)

``prior`` is the Tikhonov precision lam d^2 / sigma^2 plus the weak prior 1 / (w I_max)^2 on
the components the Tikhonov term leaves free (:func:`.posterior.prior_precision`). The Gram A^T
A enters only through its eigendecomposition V diag(s) V^T (V (n, k) orthonormal): computed
densely here (eigenvalues below ``GRAM_FLOOR`` x delta, directions the data measure a hundred
times more weakly than the Stokes set's own scale bounds them, are dropped), or given by the
caller (a compressed operator's low-rank form), so every product costs O(n k).

Samplers target the Moreau-Yosida (MY) regularised posterior (Durmus, Moulines & Pereyra 2018)

    pi_lam(x) ∝ exp(-U(x) - beta TV^{lam_tv}(x) - d_K(x)^2 / (2 lam)),

with d_K the Euclidean distance to K (its gradient (x - proj_K x) / lam uses the exact
Stokes-cone projection of :mod:`polnlos_opt.problem.constraints`) and TV^{lam_tv} the MY
envelope of TV (gradient (x - prox_{lam_tv beta TV} x) / lam_tv, the TV proximal map by
:func:`tv_prox`). pi_lam -> pi as lam, lam_tv -> 0; its bias at the default lam is measured
(results/uq/samplers.md), never assumed.

Preconditioner: M = V diag(1 / (s / sigma^2 + delta)) V^T + (I - V V^T) / delta, i.e.
(A^T A / sigma^2 + delta I)^-1 from the same eigendecomposition. ``delta`` is the precision of
the set's own scale (``PRECOND_WIDTH`` I_max: the spread of s0 and |s| the cone allows): in the
M-metric the measured directions (std sigma / sqrt(s), down to 0.006 I_max on glossy-close)
and the ones only the set and prior bound (std about 0.3 I_max) are both of unit size, which
an unpreconditioned step, limited by the stiffest direction, is not. In that metric the
Gaussian part has curvature <= max(1, prior / delta) and the MY term 1 / (delta lam): the
samplers' step sizes are set from these (``lipschitz``).
"""

from __future__ import annotations

import numpy as np

from ..problem import Problem, ProblemError
from .posterior import WEAK_PRIOR_STD, noise_sigma, prior_precision

#: eigenvalues s / sigma^2 below GRAM_FLOOR x delta are dropped: directions the data measure
#: a hundred times more weakly than the set's own scale bounds them (their posterior variance
#: changes by about 1%, the price of a rank 1030 instead of 2700 Gram on glossy-close)
GRAM_FLOOR = 1e-2
PRECOND_WIDTH = 0.3  #: delta = 1 / (PRECOND_WIDTH I_max)^2
#: default lam = (MY_WIDTH I_max)^2 (and lam_tv the same): the MY term's curvature in the
#: M-metric is then 1 / (delta lam) ~ 100, i.e. SK-ROCK with 6 stages at its default step;
#: measured on glossy-close: 0.02 needed 9 stages for a 10% shorter tau (results/uq/samplers.md)
MY_WIDTH = 0.03
#: accelerated dual projected-gradient iterations per TV proximal map, warm-started from the
#: previous call (successive Langevin states differ little, so few are needed)
TV_PROX_ITERS = 10


def gram_floor_precision(I_max: float, precond_width: float = PRECOND_WIDTH) -> float:
    """The likelihood precision (1 / radiance^2 per unit of x^2) below which a Gram direction
    is dropped: GRAM_FLOOR x delta, delta = 1 / (precond_width I_max)^2."""
    return GRAM_FLOOR / (precond_width * float(I_max)) ** 2


#: a compressed posterior keeps the directions down to this share of the samplers' Gram floor
#: (in precision; a third of it in singular value): the samplers drop those directions'
#: precision but keep the data's pull A^T y along them, which a compression stopping at the
#: floor would lose (measured on tiny: the drift within 0.4% of the dense target's at 0.1,
#: 1.0% at 1, 0.1% at 0.01)
COMPRESSION_FLOOR_SHARE = 0.1


def posterior_compression(scene) -> dict:
    """The compressed operator's options when its rank follows the posterior: ``noise_floor``
    = COMPRESSION_FLOOR_SHARE x the Langevin samplers' Gram floor
    (:func:`~.langevin_target.gram_floor_precision`) of the scene's I_max (``polnlos uq``'s
    default; a ProblemSpec's ``compression``)."""
    return {"noise_floor": COMPRESSION_FLOOR_SHARE * gram_floor_precision(scene.monitor.I_max)}


def posterior_sigma(problem: Problem, sigma: float | None) -> tuple[float, str]:
    """(sigma, where it came from): the argument, else the problem's known noise std
    (:func:`~.posterior.noise_sigma`); ProblemError when neither (it is not estimated here)."""
    if sigma is None:
        known = noise_sigma(problem)
        if known is None:
            raise ProblemError("sigma: the noise std is not known from the problem; give "
                               "sigma (the Langevin samplers and the MAP region do not "
                               "estimate it)")
        sigma, source = known
    else:
        source = "argument"
    if not (np.isfinite(sigma) and sigma > 0):
        raise ProblemError(f"sigma: must be > 0 and finite, got {sigma}")
    return float(sigma), source


class LangevinTarget:
    """pi_lam of the module docstring with its gradient, energy and preconditioner.

    Batched over chains: every method takes X (C, n), one chain per row."""

    def __init__(self, problem: Problem, sigma: float | None = None, *,
                 weak_prior_std: float | None = WEAK_PRIOR_STD, gram=None,
                 my_width: float = MY_WIDTH, precond_width: float = PRECOND_WIDTH):
        sigma, self.sigma_source = posterior_sigma(problem, sigma)
        if not (my_width > 0 and precond_width > 0):
            raise ProblemError("my_width and precond_width: must be > 0")
        self.problem, self.sigma = problem, float(sigma)
        self.weak_prior_std = weak_prior_std
        self.n, self.I = problem.n, float(problem.I_max)
        self.prior = prior_precision(problem, self.sigma, weak_prior_std)
        if np.any(self.prior <= 0):
            raise ProblemError("prior: some components have no prior precision (lam = 0 "
                               "without a weak prior): the Gaussian part is improper")
        self.delta = 1.0 / (precond_width * self.I) ** 2
        if gram is None:
            # A^T A = V diag(s) V^T above the floor (a wide A never forms the n x n Gram)
            V, s = problem.op.gram_eigen(gram_floor_precision(self.I, precond_width)
                                         * self.sigma ** 2)
        else:
            V, s = (np.ascontiguousarray(gram[0], float), np.asarray(gram[1], float))
            if V.shape[0] != self.n or V.shape[1] != s.shape[0]:
                raise ProblemError(f"gram: V {V.shape} and s {s.shape} do not match n = {self.n}")
        self.V, self.s = V, s / self.sigma ** 2  #: likelihood precision per eigendirection
        self.k = V.shape[1]
        self.b = problem.op.rmatvec(problem.y).astype(float, copy=False) / self.sigma ** 2
        self.m = 1.0 / (self.s + self.delta)  #: M's eigenvalues on span(V)
        self.lam = (my_width * self.I) ** 2
        self.cset = problem.constraint_set
        self.beta = problem.tv_weight / (2 * self.sigma ** 2) if problem.has_tv else 0.0
        self.tv_op = problem.tv_op if self.beta > 0 else None
        self._tv_opT = None if self.tv_op is None else self.tv_op.T.tocsr()
        self.lam_tv = self.lam
        self._tv_dual = None
        self.fast = False  #: float32 drift products (unadjusted samplers)
        self._VT = self._V32 = self._VT32 = None

    # --- metric ------------------------------------------------------------------------------
    def sqrt_precondition(self, Z: np.ndarray) -> np.ndarray:
        """M^(1/2) Z: standard normal rows Z become N(0, M) rows (float32 products when
        ``fast``, as the drift's: the noise needs no more)."""
        c = np.sqrt(self.m) - 1.0 / np.sqrt(self.delta)
        V, VT = self._factors(False)
        W = (Z.astype(V.dtype, copy=False) @ V) * c.astype(V.dtype, copy=False)
        return Z / np.sqrt(self.delta) + (W @ VT).astype(float)

    def metric_norm2(self, D: np.ndarray) -> np.ndarray:
        """||d||^2 in M^-1 per row: delta |d|^2 + sum_k s_k (V^T d)_k^2."""
        W = D @ self.V
        return self.delta * np.einsum("ij,ij->i", D, D) + (W * W) @ self.s

    @property
    def lipschitz(self) -> float:
        """Curvature bound of -log pi_lam in the M-metric: Gaussian + MY set + MY TV."""
        gauss = max(1.0, float(np.max(self.prior)) / self.delta)
        tv = 1.0 / (self.delta * self.lam_tv) if self.beta > 0 else 0.0
        return gauss + 1.0 / (self.delta * self.lam) + tv

    # --- TV ------------------------------------------------------------------------------------
    def tv_prox(self, X: np.ndarray, gamma: float) -> np.ndarray:
        """prox_{gamma TV}(x) per row (TV of :mod:`polnlos_opt.problem.regularisers`):
        x - gamma op^T p with p the dual maximiser over per-group discs of radius 1, by
        accelerated projected gradient, warm-started from the previous call's dual."""
        op = self.tv_op
        if self._tv_dual is None or self._tv_dual.shape != (X.shape[0], op.shape[0]):
            self._tv_dual = np.zeros((X.shape[0], op.shape[0]))
        p = self._tv_dual
        step = 1.0 / (8.0 * gamma)  # ||op||^2 <= 8 per component block
        q, t = p.copy(), 1.0
        opT = self._tv_opT
        for _ in range(TV_PROX_ITERS):
            grad = (op @ (X - gamma * (opT @ q.T).T).T).T
            p_new = q + step * grad
            norms = np.repeat(np.hypot(p_new[:, 0::2], p_new[:, 1::2]), 2, axis=1)
            p_new /= np.maximum(norms, 1.0)
            t_new = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
            q = p_new + ((t - 1) / t_new) * (p_new - p)
            p, t = p_new, t_new
        self._tv_dual = p
        return X - gamma * (opT @ p.T).T

    def tv_value(self, X: np.ndarray) -> np.ndarray:
        D = (self.tv_op @ X.T).T
        return np.sum(np.hypot(D[:, 0::2], D[:, 1::2]), axis=1)

    # --- density -------------------------------------------------------------------------------
    def project(self, X: np.ndarray) -> np.ndarray:
        return self.cset.project(X.ravel()).reshape(X.shape)

    def drift(self, X: np.ndarray, with_energy: bool = False):
        """(M grad log pi_lam (C, n), energy -log pi_lam + const (C,) or None).

        Two passes over V per call (memory-bound for a few chains): [X; U] V and coef V^T."""
        R = (X - self.project(X)) / self.lam
        U = self.prior * X + R - self.b
        if self.beta > 0:
            gamma = self.lam_tv * self.beta
            Xp = self.tv_prox(X, gamma)
            Rt = (X - Xp) / self.lam_tv
            U = U + Rt
        C = X.shape[0]
        V, VT = self._factors(with_energy)
        WU = np.vstack([X, U]).astype(V.dtype, copy=False) @ V
        W, VU = WU[:C].astype(float), WU[C:].astype(float)
        # G = -(V (s W) + U); M G = -[U / delta + V (s W / delta + (m - 1/delta)(s W + V^T U))]
        SW = W * self.s
        coef = SW / self.delta + (self.m - 1.0 / self.delta) * (SW + VU)
        MG = -(U / self.delta + (coef.astype(V.dtype) @ VT).astype(float))
        energy = None
        if with_energy:
            energy = (0.5 * (W * W) @ self.s + 0.5 * (X * X) @ self.prior - X @ self.b
                      + np.einsum("ij,ij->i", R, R) * self.lam / 2)
            if self.beta > 0:
                energy = energy + self.beta * self.tv_value(Xp) + np.einsum(
                    "ij,ij->i", Rt, Rt) * self.lam_tv / 2
        return MG, energy

    def _factors(self, exact: bool):
        """(V, V^T contiguous): float64 when ``exact`` (energies for Metropolis-Hastings) or
        ``self.fast`` is off, else float32 copies (half the memory traffic of the drift)."""
        if exact or not self.fast:
            if self._VT is None:
                self._VT = np.ascontiguousarray(self.V.T)
            return self.V, self._VT
        if self._V32 is None:
            self._V32 = self.V.astype(np.float32)
            self._VT32 = np.ascontiguousarray(self._V32.T)
        return self._V32, self._VT32

    def dispersed_starts(self, rng: np.random.Generator, n_chains: int) -> np.ndarray:
        """Feasible, dispersed starts (C, n): per pixel s0 uniform in [0, I_max] and the
        polarisation uniform in its disc (or the thesis set's, by projection)."""
        p = self.problem
        c = p.n_components
        X = np.zeros((n_chains, p.n_pixels, c))
        X[..., 0] = rng.uniform(0, self.I, (n_chains, p.n_pixels))
        if c > 1:
            d = rng.standard_normal((n_chains, p.n_pixels, c - 1))
            d /= np.linalg.norm(d, axis=-1, keepdims=True)
            r = p.rho_max * X[..., 0] * rng.uniform(0, 1, (n_chains, p.n_pixels)) ** (1 / (c - 1))
            X[..., 1:] = d * r[..., None]
        X = X.reshape(n_chains, -1)
        return self.project(X)
