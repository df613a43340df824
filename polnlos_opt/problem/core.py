"""The reconstruction problem and its independent checks: one definition for every backend.

    minimise  f(x) = ||A x - y||^2 + lam ||tikhonov_diag * x||^2   subject to x in K

K is a per-pixel :mod:`polnlos_opt.constraints` set. Everything is stated in the units the
problem is stored in ("physical" units). Backends solve the scaled twin
(:attr:`Problem.scaled`), x = I_max u, A_hat = A I_max / alpha, y_hat = y / alpha with
alpha = ||A||_2 I_max, so u lies in [0, 1]-sized sets, ||A_hat||_2 = 1 and
f(x) = alpha^2 f_hat(u) with lam_hat = lam / ||A||_2^2.

Independent checks (used by the harness, never trusting a backend's own claim):
``objective``, ``gradient``, ``violations`` / ``max_violation`` (relative: divided by I_max),
``optimality`` (projected-gradient step in scaled units, 0 exactly at an optimum),
``relative_gap`` and image metrics ``relative_error`` and ``psnr``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .constraints import ConstraintSet, make_constraints
from .verdict import relative_gap_value



class ProblemError(ValueError):
    """An invalid problem; the message names the offending field."""


@dataclass
class ScaledProblem:
    """The numerically scaled twin: f_hat(u) = ||A u - y||^2 + lam ||d * u||^2, u in K_hat."""

    A: np.ndarray | sp.spmatrix
    y: np.ndarray
    lam: float
    d: np.ndarray
    constraints: ConstraintSet  #: with I_max = 1

    @cached_property
    def gram(self) -> np.ndarray:
        """Q = A^T A + lam diag(d^2), dense (n, n)."""
        AtA = self.A.T @ self.A
        Q = AtA.toarray() if sp.issparse(AtA) else np.array(AtA)
        Q[np.diag_indices_from(Q)] += self.lam * self.d ** 2
        return Q

    @cached_property
    def Aty(self) -> np.ndarray:
        return np.asarray(self.A.T @ self.y).ravel()

    @cached_property
    def yty(self) -> float:
        return float(self.y @ self.y)

    @cached_property
    def lipschitz(self) -> float:
        """Lipschitz constant of grad f_hat: 2 ||Q||_2."""
        return 2.0 * float(np.linalg.eigvalsh(self.gram)[-1]) if self.n <= 6000 else 2.0 * (
            1.0 + self.lam * float(np.max(self.d ** 2)))

    @property
    def n(self) -> int:
        return self.A.shape[1]

    def objective(self, u) -> float:
        r = self.A @ u - self.y
        return float(r @ r + self.lam * np.sum((self.d * u) ** 2))

    def gradient(self, u) -> np.ndarray:
        return 2.0 * (np.asarray(self.A.T @ (self.A @ u - self.y)).ravel() + self.lam * self.d ** 2 * u)


@dataclass
class Problem:
    """A stored reconstruction problem (see the module docstring); x ordered pixel by pixel."""

    A: np.ndarray | sp.spmatrix
    y: np.ndarray
    n_components: int
    I_max: float
    rho_max: float
    lam: float
    tikhonov_diag: np.ndarray
    constraints: str = "exact"
    image_shape: tuple = ()
    x_true: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    #: ||A||_2 when the caller has it (validated > 0); else computed by Lanczos on first use
    a_norm_given: float | None = None
    #: per-entry noise std of y (radiance units), when known from the simulation or camera
    noise_std: np.ndarray | None = None

    def __post_init__(self):
        self.validate()

    def validate(self) -> "Problem":
        """Raise :class:`ProblemError` naming the first invalid field; called on construction."""
        A = self.A
        if not (sp.issparse(A) or isinstance(A, np.ndarray)) or A.ndim != 2:
            raise ProblemError("A: must be a 2-D numpy array or scipy sparse matrix")
        m, n = A.shape
        if m == 0 or n == 0:
            raise ProblemError(f"A: empty matrix of shape {A.shape}")
        data = A.data if sp.issparse(A) else A
        if not np.all(np.isfinite(data)):
            raise ProblemError("A: contains NaN or Inf")
        if (A.nnz == 0 if sp.issparse(A) else not np.any(A)) or not np.any(data):
            raise ProblemError("A: all entries are zero")
        self.y = np.asarray(self.y, dtype=float)
        if self.y.shape != (m,):
            raise ProblemError(f"y: expected shape ({m},) to match A {A.shape}, got {self.y.shape}")
        if not np.all(np.isfinite(self.y)):
            bad = np.flatnonzero(~np.isfinite(self.y))
            raise ProblemError(f"y: contains NaN or Inf at {bad.size} entries (first index {bad[0]})")
        if self.n_components not in (1, 3, 4):
            raise ProblemError(f"n_components: must be 1, 3 or 4, got {self.n_components}")
        if n % self.n_components:
            raise ProblemError(f"A: {n} columns is not a multiple of n_components={self.n_components}")
        if not (np.isfinite(self.I_max) and self.I_max > 0):
            raise ProblemError(f"I_max: must be > 0 and finite, got {self.I_max}")
        if not (0 < self.rho_max <= 1):
            raise ProblemError(f"rho_max: must be in (0, 1], got {self.rho_max}")
        if not (np.isfinite(self.lam) and self.lam >= 0):
            raise ProblemError(f"lam: must be >= 0 and finite, got {self.lam}")
        self.tikhonov_diag = np.asarray(self.tikhonov_diag, dtype=float)
        if self.tikhonov_diag.shape != (n,):
            raise ProblemError(f"tikhonov_diag: expected shape ({n},), got {self.tikhonov_diag.shape}")
        if not np.all(np.isfinite(self.tikhonov_diag)):
            raise ProblemError("tikhonov_diag: contains NaN or Inf")
        if self.constraints not in ("exact", "thesis"):
            raise ProblemError(f"constraints: must be 'exact' or 'thesis', got {self.constraints!r}")
        if self.image_shape and int(np.prod(self.image_shape)) * self.n_components != n:
            raise ProblemError(f"image_shape: {self.image_shape} x {self.n_components} components "
                               f"does not match {n} unknowns")
        if self.a_norm_given is not None and not (np.isfinite(self.a_norm_given)
                                                  and self.a_norm_given > 0):
            raise ProblemError(f"a_norm: must be > 0 and finite, got {self.a_norm_given}")
        if self.noise_std is not None:
            self.noise_std = np.asarray(self.noise_std, dtype=float)
            if self.noise_std.shape != (m,):
                raise ProblemError(f"noise_std: expected shape ({m},), got {self.noise_std.shape}")
            if not np.all(np.isfinite(self.noise_std)) or np.any(self.noise_std < 0):
                raise ProblemError("noise_std: must be finite and >= 0")
        if self.x_true is not None:
            self.x_true = np.asarray(self.x_true, dtype=float)
            if self.x_true.shape != (n,):
                raise ProblemError(f"x_true: expected shape ({n},), got {self.x_true.shape}")
        return self

    # --- sizes and sets -------------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.A.shape[1]

    @property
    def m(self) -> int:
        return self.A.shape[0]

    @property
    def n_pixels(self) -> int:
        return self.n // self.n_components

    @cached_property
    def constraint_set(self) -> ConstraintSet:
        return make_constraints(self.constraints, self.n_components, self.I_max, self.rho_max)

    @cached_property
    def a_norm(self) -> float:
        """Spectral norm ||A||_2: ``a_norm_given``, else :func:`spectral_norm`."""
        return self.a_norm_given if self.a_norm_given is not None else spectral_norm(self.A)

    @property
    def alpha(self) -> float:
        return self.a_norm * self.I_max

    @cached_property
    def scaled(self) -> ScaledProblem:
        a = self.alpha
        A_hat = self.A * (self.I_max / a)
        return ScaledProblem(A=A_hat, y=self.y / a, lam=self.lam / self.a_norm ** 2,
                             d=self.tikhonov_diag,
                             constraints=make_constraints(self.constraints, self.n_components, 1.0,
                                                          self.rho_max))

    def use_precomputed(self, *, a_norm: float | None = None, gram=None, Aty=None,
                        lipschitz: float | None = None) -> "Problem":
        """Install quantities computed earlier for this very problem (e.g. read from a cache
        file): ||A||_2, and the scaled Q = A_hat^T A_hat + lam_hat diag(d^2) (n, n),
        A_hat^T y_hat (n,) and the Lipschitz constant. The one place such caches are set."""
        if a_norm is not None:
            if "a_norm" in self.__dict__ or "scaled" in self.__dict__:
                raise ProblemError("a_norm: must be installed before the scaling is used")
            self.a_norm_given = float(a_norm)
            self.validate()
        if gram is not None or Aty is not None or lipschitz is not None:
            if gram is None or Aty is None or lipschitz is None:
                raise ProblemError("gram, Aty, lipschitz: install all three or none")
            gram, Aty = np.asarray(gram, float), np.asarray(Aty, float)
            if gram.shape != (self.n, self.n) or Aty.shape != (self.n,):
                raise ProblemError(f"gram/Aty: expected shapes ({self.n}, {self.n}) and "
                                   f"({self.n},), got {gram.shape} and {Aty.shape}")
            if not (np.isfinite(lipschitz) and lipschitz > 0):
                raise ProblemError(f"lipschitz: must be > 0 and finite, got {lipschitz}")
            sc = self.scaled
            sc.__dict__.update(gram=gram, Aty=Aty, lipschitz=float(lipschitz))
        return self

    def to_scaled(self, x) -> np.ndarray:
        return np.asarray(x, float) / self.I_max

    def from_scaled(self, u) -> np.ndarray:
        return np.asarray(u, float) * self.I_max

    # --- the one definition of objective, residuals and checks ---------------------------
    def objective(self, x) -> float:
        """f(x) in the problem's units."""
        x = self._check_x(x)
        r = self.A @ x - self.y
        return float(r @ r + self.lam * np.sum((self.tikhonov_diag * x) ** 2))

    def gradient(self, x) -> np.ndarray:
        x = self._check_x(x)
        return 2.0 * (np.asarray(self.A.T @ (self.A @ x - self.y)).ravel()
                      + self.lam * self.tikhonov_diag ** 2 * x)

    def violations(self, x) -> dict:
        """Largest violation of each constraint kind, relative to I_max (dimensionless)."""
        x = self._check_x(x)
        return {k: v / self.I_max for k, v in self.constraint_set.violations(x).items()}

    def max_violation(self, x) -> float:
        return max(self.violations(x).values())

    def project(self, x) -> np.ndarray:
        return self.constraint_set.project(self._check_x(x))

    def optimality(self, x) -> float:
        """||u - P(u - grad f_hat(u) / L)||_inf in scaled units: 0 iff x is optimal."""
        sc = self.scaled
        u = self.to_scaled(self._check_x(x))
        step = u - sc.gradient(u) / sc.lipschitz
        return float(np.max(np.abs(u - sc.constraints.project(step))))

    def relative_gap(self, x, f_ref: float) -> float:
        """(f(x) - f_ref) / max(|f_ref|, GAP_FLOOR ||y||^2) (:mod:`.verdict`); negative means
        better than f_ref."""
        return relative_gap_value(self.objective(x), f_ref, float(self.y @ self.y))

    def image(self, x) -> np.ndarray:
        """The s0 (intensity) image of x, shape image_shape (or (n_pixels,))."""
        s0 = self._check_x(x)[0::self.n_components]
        return s0.reshape(self.image_shape) if self.image_shape else s0

    def relative_error(self, x) -> float:
        """||s0 - s0_true|| / ||s0_true|| (intensity image against the truth); NaN without truth."""
        if self.x_true is None:
            return float("nan")
        t = self.x_true[0::self.n_components]
        return float(np.linalg.norm(self._check_x(x)[0::self.n_components] - t)
                     / max(np.linalg.norm(t), np.finfo(float).tiny))

    def psnr(self, x) -> float:
        """PSNR (dB) of the s0 image against the truth with peak I_max; NaN without truth."""
        if self.x_true is None:
            return float("nan")
        err = self._check_x(x)[0::self.n_components] - self.x_true[0::self.n_components]
        mse = float(np.mean(err ** 2))
        return float("inf") if mse == 0 else 10.0 * np.log10(self.I_max ** 2 / mse)

    def evaluate(self, x, f_ref: float | None = None) -> dict:
        """Every independent check of x in one dict (JSON-serialisable)."""
        x = self._check_x(x)
        out = {"objective": self.objective(x), "max_violation": self.max_violation(x),
               "violations": self.violations(x), "optimality": self.optimality(x),
               "relative_error": self.relative_error(x), "psnr": self.psnr(x)}
        out["relative_gap"] = self.relative_gap(x, f_ref) if f_ref is not None else None
        return out

    def _check_x(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n,):
            raise ProblemError(f"x: expected shape ({self.n},), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ProblemError("x: contains NaN or Inf")
        return x


def spectral_norm(A) -> float:
    """||A||_2 by Lanczos (ARPACK svds, k = 1, fixed start vector: deterministic), rel. tol 1e-12.

    A few dozen products with A and A^T instead of a full SVD; dense SVD for tiny matrices.
    """
    if min(A.shape) <= 2:
        return float(np.linalg.norm(A.toarray() if sp.issparse(A) else A, 2))
    v0 = np.ones(min(A.shape))
    return float(spla.svds(A, k=1, v0=v0, tol=1e-12, return_singular_vectors=False)[0])


def tikhonov_weights(n_pixels: int, n_components: int, kind: str = "s0") -> np.ndarray:
    """The thesis's Gamma (eq 3.13: 1 on every s0 entry, 0 elsewhere) or the identity."""
    if kind == "s0":
        d = np.zeros((n_pixels, n_components))
        d[:, 0] = 1.0
        return d.ravel()
    if kind == "identity":
        return np.ones(n_pixels * n_components)
    raise ProblemError(f"tikhonov: must be 's0' or 'identity', got {kind!r}")
