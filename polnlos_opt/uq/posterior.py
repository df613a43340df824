"""The Bayesian posterior of a reconstruction problem: a Gaussian truncated to the Stokes set.

Model (physical units, x ordered pixel by pixel as in :class:`~polnlos_opt.problem.Problem`)::

    likelihood   y = A x + e,  e ~ N(0, sigma^2 I)
    prior        p(x) ∝ exp(-lam ||d * x||^2 / (2 sigma^2)) * exp(-|x_w|^2 / (2 (w I_max)^2)) * 1_K(x)
    posterior    p(x | y) ∝ exp(-f(x) / (2 sigma^2) - |x_w|^2 / (2 (w I_max)^2)) * 1_K(x)

f is the problem's own objective ||A x - y||^2 + lam ||d x||^2, so the MAP is the problem's
minimiser. K is the per-pixel box + cone set of ``problem.constraints``. The posterior is a
truncated Gaussian N(mu, Sigma) restricted to K with

    P = (A^T A + lam diag(d^2)) / sigma^2 + W,   Sigma = P^-1,   mu = Sigma A^T y / sigma^2.

x_w are the components the Tikhonov term leaves unpenalised (d = 0: s1, s2, s3 under the
thesis's Gamma; every component when lam = 0). They get a weak Gaussian prior of standard
deviation ``weak_prior_std * I_max`` (default 10), W = diag of its precision, so that the
Gaussian part is proper and Sigma exists; on the bounded set K (|s| <= rho s0 <= I_max) it
changes any one component's density by less than exp(-1/200). ``weak_prior_std=None`` leaves
it out (then P must be positive definite).

Per-entry noise (the camera's shot and read noise: ``Problem.noise_std`` differs between
measurement entries): the likelihood is then e ~ N(0, diag(std^2)), not sigma^2 I, and
:func:`build_posterior` (without a ``sigma`` argument) states it by whitening the problem
(:func:`whitened`): A_w = A / std_i, y_w = y / std_i (row i), sigma = 1. The Tikhonov prior
keeps its meaning in physical units: its precision lam d^2 / sigma_rms^2 with sigma_rms =
sqrt(mean(std^2)) (``meta["noise_sigma"]``, the scalar sigma of the unwhitened posterior)
becomes lam_w d^2 / 1 with lam_w = lam / sigma_rms^2, the same prior; a TV prior's
beta = tv_weight / (2 sigma^2) likewise (tv_w = tv_weight / sigma_rms^2). The whitened
problem's objective is the weighted least squares ||(A x - y) / std||^2 + lam_w ||d x||^2,
whose minimiser (the posterior's MAP) is not the unweighted problem's. A compressed problem
(A = S_k V_k^T, y = U_k^T y_full) mixes the measurement rows and keeps no per-entry std: it
keeps the scalar sigma_rms, and ``Posterior.likelihood`` says so. :func:`likelihood_problem`
is the one rule (whiten, or why not), used by the posterior and by the sampler backends
(:func:`polnlos_opt.backends.run`), so every sampler sees the same likelihood.

sigma comes from, in order: the ``sigma`` argument; ``problem.meta["noise_sigma"]``
(absolute; the problem's build stores it whenever the data are noisy); the relative
``meta["noise"]`` of
:func:`~polnlos_opt.problem.assemble.make_problem` when the scene it names can be loaded and its
hash matches; otherwise it is estimated from the MAP's residual,
sigma^2 = ||A x_map - y||^2 / (m - edf), edf = trace(Q^-1 A^T A) (the ridge's effective
degrees of freedom; an approximation when constraints are active).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from ..problem import Problem, ProblemError

WEAK_PRIOR_STD = 10.0  #: weak prior std of unpenalised components, in units of I_max


@dataclass
class TruncatedGaussian:
    """N(mean, cov) restricted to {F x + g >= 0} ∩ {sum_j w_j x[index[l, j]]^2 >= 0 for all l}.

    ``F`` (k, n) CSR, ``g`` (k,); ``quad_index`` (L, c) int and ``quad_weights`` (c,) or None.
    ``cov_factor`` R with R R^T = cov (upper triangular, R = L_P^-T for P = L_P L_P^T).
    ``scale`` is the size of the set (I_max): feasibility tolerances are relative to it.
    """

    mean: np.ndarray
    precision: np.ndarray
    cov: np.ndarray
    cov_factor: np.ndarray
    F: sp.csr_matrix
    g: np.ndarray
    quad_index: np.ndarray | None = None
    quad_weights: np.ndarray | None = None
    scale: float = 1.0
    interior: np.ndarray | None = None  #: a strictly feasible point

    @property
    def n(self) -> int:
        return self.mean.shape[0]

    @classmethod
    def from_precision(cls, mean, precision, F, g, quad_index=None, quad_weights=None,
                       scale: float = 1.0, interior=None) -> "TruncatedGaussian":
        """Factorise ``precision`` (must be symmetric positive definite)."""
        precision = np.asarray(precision, float)
        precision = 0.5 * (precision + precision.T)
        try:
            L = np.linalg.cholesky(precision)
        except np.linalg.LinAlgError:
            raise ProblemError("posterior precision is not positive definite: A has a null space "
                               "that neither the Tikhonov prior nor a weak prior covers") from None
        L_inv = sla.solve_triangular(L, np.eye(L.shape[0]), lower=True)
        R = np.ascontiguousarray(L_inv.T)
        cov = R @ R.T
        return cls(mean=np.asarray(mean, float), precision=precision, cov=0.5 * (cov + cov.T),
                   cov_factor=R, F=sp.csr_matrix(F), g=np.asarray(g, float),
                   quad_index=quad_index, quad_weights=None if quad_weights is None
                   else np.asarray(quad_weights, float), scale=float(scale),
                   interior=None if interior is None else np.asarray(interior, float))

    def constraint_values(self, X) -> tuple[np.ndarray, np.ndarray | None]:
        """(linear (N, k), quadratic (N, L) or None) values; >= 0 means satisfied."""
        X = np.atleast_2d(np.asarray(X, float))
        lin = (self.F @ X.T).T + self.g
        quad = None
        if self.quad_index is not None:
            quad = np.einsum("nlc,c->nl", X[:, self.quad_index] ** 2, self.quad_weights)
        return lin, quad

    def violation(self, X) -> np.ndarray:
        """Largest violation per row of X (N,), relative to ``scale`` (quadratics to scale^2)."""
        lin, quad = self.constraint_values(X)
        v = np.max(-lin, axis=1, initial=0.0) / self.scale
        if quad is not None:
            v = np.maximum(v, np.max(-quad, axis=1, initial=0.0) / self.scale ** 2)
        return v

    def feasible(self, X, tol: float = 1e-9) -> np.ndarray:
        return self.violation(X) <= tol

    def starts(self, x0, n_chains: int) -> np.ndarray:
        """A new (n_chains, n) array of feasible chain starts: ``x0`` (None: the interior point
        for every chain), its shape and feasibility checked."""
        x0 = np.tile(self.interior, (n_chains, 1)) if x0 is None else x0
        x0 = np.array(np.atleast_2d(x0), float)
        if x0.shape != (n_chains, self.n):
            raise ValueError(f"x0: expected shape ({n_chains}, {self.n}), got {x0.shape}")
        if not np.all(self.feasible(x0, tol=0.0)):
            raise ValueError("x0: every start must be feasible")
        return x0

    def log_density(self, X) -> np.ndarray:
        """Unnormalised log density per row of X (N, n): -(x-mu)^T P (x-mu)/2, -inf outside."""
        X = np.atleast_2d(np.asarray(X, float))
        D = X - self.mean
        out = -0.5 * np.einsum("ij,ij->i", D @ self.precision, D)
        return np.where(self.feasible(X, tol=0.0), out, -np.inf)

    def sample_unconstrained(self, rng, size: int) -> np.ndarray:
        return self.mean + rng.standard_normal((size, self.n)) @ self.cov_factor.T


def constraint_rows(problem: Problem):
    """(F, g, quad_index, quad_weights, interior) for ``problem``'s set, physical units.

    Per pixel: s0 >= 0 and I_max - s0 >= 0; exact cone: rho^2 s0^2 - |s|^2 >= 0 (with s0 >= 0
    this is |s| <= rho s0); thesis set: rho s0 -+ s1 >= 0 and s0^2 - |s|^2 >= 0.
    """
    c, L, n = problem.n_components, problem.n_pixels, problem.n
    s0 = np.arange(L) * c
    rho = problem.rho_max
    # one block of L rows per linear constraint kind: ([(column, coefficient)], constant)
    blocks = [([(s0, 1.0)], 0.0), ([(s0, -1.0)], problem.I_max)]
    quad_index = quad_weights = None
    if c > 1:
        if problem.constraints == "thesis":
            blocks += [([(s0, rho), (s0 + 1, -1.0)], 0.0), ([(s0, rho), (s0 + 1, 1.0)], 0.0)]
            lead = 1.0
        else:
            lead = rho ** 2
        quad_index = s0[:, None] + np.arange(c)[None, :]
        quad_weights = np.array([lead] + [-1.0] * (c - 1))
    rows, cols, vals, g = [], [], [], []
    for b, (terms, const) in enumerate(blocks):
        for col, coef in terms:
            rows.append(b * L + np.arange(L))
            cols.append(col)
            vals.append(np.full(L, coef))
        g.append(np.full(L, const, dtype=float))
    F = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(len(blocks) * L, n))
    interior = np.zeros((L, c))
    interior[:, 0] = 0.5 * problem.I_max
    return F, np.concatenate(g), quad_index, quad_weights, interior.ravel()


@dataclass
class Posterior:
    """The posterior of ``problem`` (see the module docstring); ``target`` is what samplers use.
    ``problem`` is the one whose likelihood is stated with ``sigma``: the whitened twin of the
    given problem when its noise is per entry (``likelihood`` says which)."""

    problem: Problem
    sigma: float
    sigma_source: str
    target: TruncatedGaussian
    weak_prior_std: float | None
    weak_components: int  #: how many components carry the weak prior
    info: dict = field(default_factory=dict)
    likelihood: str = "scalar"  #: "per-entry camera noise, whitened", or "scalar ..." and why

    @property
    def n(self) -> int:
        return self.problem.n

    def log_density(self, X) -> np.ndarray:
        return self.target.log_density(X)

    def initial_points(self, rng, size: int, shrink: float = 1e-3) -> np.ndarray:
        """Dispersed strictly feasible points (size, n): draws of the untruncated Gaussian;
        infeasible ones are projected onto the set and pulled a fraction ``shrink`` towards
        its centre (strictly inside by convexity). Pulling every draw instead would move the
        walkers many standard deviations off a narrow posterior."""
        X = self.target.sample_unconstrained(rng, size)
        outside = self.target.violation(X) > 0
        for i in np.flatnonzero(outside):
            X[i] = (1.0 - shrink) * self.problem.project(X[i]) + shrink * self.target.interior
        return X


#: ``Posterior.likelihood`` / ``meta["likelihood"]`` of a whitened problem
WHITENED = "per-entry camera noise, whitened"
#: the likelihood when the caller fixes one sigma
SIGMA_GIVEN = "scalar (sigma given)"
#: relative spread of the per-entry std below which the noise counts as one scalar sigma
UNIFORM_RTOL = 1e-9


def likelihood_problem(problem: Problem, sigma: float | None = None) -> tuple[Problem, str]:
    """(the problem whose likelihood has one sigma, what that likelihood is): the problem
    itself with "scalar ..." when a ``sigma`` is given, when its noise is one sigma or when
    it cannot be whitened (the reason said), else :func:`whitened` with :data:`WHITENED`.
    Idempotent."""
    if sigma is not None:
        return problem, SIGMA_GIVEN
    meta = problem.meta or {}
    if meta.get("likelihood") == WHITENED:
        return problem, WHITENED
    std = problem.noise_std
    if problem.compressed:
        if meta.get("noise_std_min") is not None and not np.isclose(
                meta["noise_std_min"], meta.get("noise_std_max"), rtol=UNIFORM_RTOL, atol=0):
            return problem, ("scalar sigma = rms of the per-entry camera noise std (not "
                             "whitened: the compressed operator A = S_k V_k^T mixes the "
                             "measurement rows, so they cannot be weighted one by one)")
        return problem, "scalar"
    if std is None:
        return problem, "scalar"
    if np.ptp(std) <= UNIFORM_RTOL * np.max(std):
        return problem, "scalar (the noise std is the same for every entry)"
    if np.min(std) <= 0:
        return problem, (f"scalar sigma = rms of the per-entry noise std (not whitened: "
                         f"{int(np.sum(std <= 0))} entries are noise-free, of infinite "
                         f"precision)")
    return whitened(problem), WHITENED


def whitened(problem: Problem) -> Problem:
    """The whitened twin of a dense ``problem`` with per-entry noise std (module docstring):
    A / std_i and y / std_i row by row, noise std 1, lam and tv_weight divided by
    sigma_rms^2 = mean(std^2) so that the Tikhonov (and TV) prior is the same in physical
    units. x, its set, x_true and the image are unchanged. ProblemError for a compressed
    problem or one without a positive per-entry std."""
    import dataclasses

    if problem.compressed:
        raise ProblemError("whitened: a compressed problem (A = S_k V_k^T, y = U_k^T y_full) "
                           "mixes the measurement rows; per-entry whitening needs the full A")
    std = problem.noise_std
    if std is None or not np.all(std > 0):
        raise ProblemError("noise_std: whitening needs a positive noise std for every entry")
    sigma_rms = float(np.sqrt(np.mean(std ** 2)))
    w = 1.0 / std
    A = problem.op.row_scaled(w)
    meta = {**problem.meta, "noise_sigma": 1.0, "likelihood": WHITENED,
            "whitening": {"sigma_rms": sigma_rms, "std_min": float(np.min(std)),
                          "std_max": float(np.max(std)),
                          "prior": "lam and tv_weight divided by sigma_rms^2: the same "
                                   "prior precision lam d^2 / sigma_rms^2 in physical units"}}
    return dataclasses.replace(problem, A=A, y=problem.y * w, lam=problem.lam / sigma_rms ** 2,
                               tv_weight=problem.tv_weight / sigma_rms ** 2,
                               noise_std=np.ones_like(std), meta=meta, a_norm_given=None)


def noise_sigma(problem: Problem) -> tuple[float, str] | None:
    """The measurement noise std from the problem's metadata, or None (see module docstring)."""
    meta = problem.meta or {}
    if meta.get("likelihood") == WHITENED:
        return 1.0, WHITENED + " (sigma = 1)"
    if meta.get("noise_sigma") is not None:
        return float(meta["noise_sigma"]), "meta.noise_sigma"
    rel = meta.get("noise")
    if rel and meta.get("scene") and meta.get("model") and problem.x_true is not None:
        import forward

        try:
            scene = forward.load_scene(meta["scene"])
        except (forward.SceneError, OSError, ValueError):
            return None
        if meta.get("scene_hash") and scene.content_hash() != meta["scene_hash"]:
            return None
        _, n_out = forward.model_shape(scene, meta["model"])
        y_clean = problem.A @ problem.x_true
        return float(rel) * float(np.max(y_clean[0::n_out])), "meta.noise (relative, scene)"
    return None


def estimate_sigma(problem: Problem, x_map: np.ndarray) -> float:
    """sigma from the MAP's residual: ||A x_map - y||^2 / (m - edf), edf of the ridge."""
    A = problem.op.dense()
    AtA = A.T @ A
    Q = AtA + problem.lam * np.diag(problem.tikhonov_diag ** 2)
    edf = float(np.trace(np.linalg.lstsq(Q, AtA, rcond=None)[0]))
    r = A @ x_map - problem.y
    m = int(problem.meta["compression"]["m"]) if problem.compressed else problem.m
    dof = max(m - edf, 1.0)  # a compressed problem: the full data's rows and residual
    return float(np.sqrt((r @ r + problem.ls_offset) / dof))


def map_estimate(problem: Problem) -> np.ndarray:
    """The constrained MAP (the problem's minimiser) from the certified Clarabel backend."""
    from ..solvers import run

    res = run(problem, "clarabel")
    if res.status != "optimal":
        raise RuntimeError(f"MAP for the sigma estimate failed: {res.status} {res.message}")
    return res.x


def weak_precision(problem: Problem, weak_prior_std: float | None) -> np.ndarray:
    """The weak prior's diagonal precision (n,): 1 / (w I_max)^2 where the Tikhonov term
    leaves a component free (lam d^2 = 0), else 0 (w = ``weak_prior_std``; None: zeros)."""
    if weak_prior_std is None:
        return np.zeros(problem.n)
    if not weak_prior_std > 0:
        raise ProblemError(f"weak_prior_std: must be > 0 or None, got {weak_prior_std}")
    free = problem.lam * problem.tikhonov_diag ** 2 == 0
    return np.where(free, 1.0 / (weak_prior_std * problem.I_max) ** 2, 0.0)


def prior_precision(problem: Problem, sigma: float, weak_prior_std: float | None) -> np.ndarray:
    """The Gaussian prior's diagonal precision (n,): lam d^2 / sigma^2 plus
    :func:`weak_precision` (one definition for the posterior, the Langevin targets, the MAP
    region and SBC's prior draws)."""
    prec = problem.lam * np.asarray(problem.tikhonov_diag, float) ** 2 / sigma ** 2
    return prec + weak_precision(problem, weak_prior_std)


def build_posterior(problem: Problem, sigma: float | None = None, *,
                    weak_prior_std: float | None = WEAK_PRIOR_STD,
                    x_map: np.ndarray | None = None) -> Posterior:
    """The truncated-Gaussian posterior of ``problem`` (module docstring); sigma absolute."""
    info = {}
    if sigma is not None:
        if not (np.isfinite(sigma) and sigma > 0):
            raise ProblemError(f"sigma: must be > 0 and finite, got {sigma}")
        source, likelihood = "argument", SIGMA_GIVEN
    else:
        problem, likelihood = likelihood_problem(problem)
        known = noise_sigma(problem)
        if known is not None and known[0] > 0:
            sigma, source = known
        else:
            x_map = map_estimate(problem) if x_map is None else x_map
            sigma = estimate_sigma(problem, x_map)
            source = "estimated from the MAP residual"
            if not sigma > 1e-12 * max(np.linalg.norm(problem.y), np.finfo(float).tiny):
                raise ProblemError("sigma: the MAP fits y exactly (noise-free data?): give sigma")
    A = problem.op.dense()
    pen = problem.lam * problem.tikhonov_diag ** 2
    P = (A.T @ A + np.diag(pen)) / sigma ** 2
    weak = pen == 0
    P[np.diag_indices_from(P)] += weak_precision(problem, weak_prior_std)
    F, g, qi, qw, interior = constraint_rows(problem)
    target = TruncatedGaussian.from_precision(np.zeros(problem.n), P, F, g, qi, qw,
                                              scale=problem.I_max, interior=interior)
    target.mean = sla.cho_solve(sla.cho_factor(target.precision, lower=True),
                                A.T @ problem.y / sigma ** 2)
    info["sigma"] = sigma
    if likelihood == WHITENED:
        info["whitening"] = problem.meta["whitening"]
    return Posterior(problem=problem, sigma=float(sigma), sigma_source=source, target=target,
                     weak_prior_std=weak_prior_std, weak_components=int(np.sum(weak)
                                                                         if weak_prior_std else 0),
                     info=info, likelihood=likelihood)
