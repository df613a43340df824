"""The reconstruction problem and its independent checks: one definition for every backend.

    minimise  f(x) = ||A x - y||^2 + ls_offset + lam ||tikhonov_diag * x||^2 + tv_weight TV(x)
              subject to x in K

``ls_offset`` (>= 0, default 0) is a known constant of the least-squares term: a compressed
problem (``operator="compressed"``) stores A = S_k V_k^T (k x n) and y = U_k^T y_full of the
compressed LTM U_k S_k V_k^T (:mod:`forward.compress`), and ls_offset = ||y_full||^2 -
||U_k^T y_full||^2, so that ||A x - y||^2 + ls_offset = ||U_k S_k V_k^T x - y_full||^2
exactly, y^T y of the full data in every gap normalisation (:attr:`Problem.yty`); its
truncation bound is ``meta["compression"]``.

K is a per-pixel :mod:`.constraints` set. TV(x) = sum over the ``tv_components`` (default s0)
and pixels of ||(D x_k)_p||_2, isotropic total variation with forward differences on the
``image_shape`` grid (:mod:`.regularisers`); ``tv_weight`` = 0 (default) is the plain Tikhonov
problem. Everything is in the units the problem is stored in. Backends solve the scaled twin
(:attr:`Problem.scaled`), x = I_max u, A_hat = A I_max / alpha, y_hat = y / alpha with
alpha = ||A||_2 I_max, so u lies in [0, 1]-sized sets, ||A_hat||_2 = 1 and
f(x) = alpha^2 f_hat(u) with lam_hat = lam / ||A||_2^2 and tv_hat = tv_weight / (||A||_2^2 I_max).

Independent checks (never trusting a backend's own claim): ``objective``, ``gradient``,
``violations`` / ``max_violation`` (relative to I_max), ``optimality`` (projected-gradient
step in scaled units, 0 exactly at an optimum; for TV problems the certified relative gap of
:meth:`Problem.certified_gap`), ``relative_gap``, ``relative_error`` and ``psnr``.

The certificate (any problem; scaled units, g the smooth part, G = grad g(u), p the TV dual
with ||p_g|| <= tv_hat per group, op the stacked gradient): for u in K

    f(u) - min f <= f(u) - L(u, p),  L(u, p) = g(u) - G^T u - sigma_K(-(G + op^T p)),

and f(u) - L(u, p) = [sigma_K(v) - v^T u] + [tv_hat TV(u) - p^T op u] with v = -(G + op^T p),
both brackets >= 0 (:func:`dual_gap`). It is 0 exactly at an optimum with its optimal p.
``certified_gap`` chooses the p with the smallest bound by a sparse conic program (Clarabel,
no dense matrix: min h^T lam s.t. C^T lam + op^T p = -G, lam in K*, ||p_g|| <= tv_hat, the
conic dual of sigma_K written with :func:`.constraints.conic_constraints`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from .constraints import ConstraintSet, conic_constraints, make_constraints, support_function
from .regularisers import (group_norms, parse_components, project_groups, total_variation,
                           tv_operator, tv_subgradient)
from .operator import DataOperator
from .verdict import GAP_FLOOR, relative_gap_value


class ProblemError(ValueError):
    """An invalid problem; the message names the offending field."""


def _number(name: str, value, *, positive: bool = False) -> float:
    """``value`` as a finite float, >= 0 (> 0 with ``positive``); else a ProblemError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ProblemError(f"{name}: must be a number, got {value!r}") from None
    if not (np.isfinite(v) and (v > 0 if positive else v >= 0)):
        raise ProblemError(f"{name}: must be {'> 0' if positive else '>= 0'} and finite, got {v}")
    return v


def _vector(name: str, value, size: int, *, finite: bool = False) -> np.ndarray:
    """``value`` as a float array (size,), ``finite``: no NaN or Inf; else a ProblemError."""
    a = np.asarray(value, dtype=float)
    if a.shape != (size,):
        raise ProblemError(f"{name}: expected shape ({size},), got {a.shape}")
    if finite and not np.all(np.isfinite(a)):
        raise ProblemError(f"{name}: contains NaN or Inf")
    return a


class _HasOperator:
    """What a problem and its scaled twin share: A behind one operator, and n."""

    @cached_property
    def op(self) -> DataOperator:
        """A (A_hat of the scaled twin) behind the one :class:`~.operator.DataOperator`
        interface (dense, sparse or compressed)."""
        return DataOperator(self.A, compressed=self.compressed)

    @property
    def n(self) -> int:
        return self.A.shape[1]


@dataclass
class ScaledProblem(_HasOperator):
    """The numerically scaled twin: f_hat(u) = ||A u - y||^2 + lam ||d * u||^2
    + tv_weight sum_g ||(tv_op u)_g||_2, u in K_hat."""

    A: np.ndarray | sp.spmatrix
    y: np.ndarray
    lam: float
    d: np.ndarray
    constraints: ConstraintSet  #: with I_max = 1
    tv_weight: float = 0.0  #: tv_hat (dimensionless)
    tv_op: sp.spmatrix | None = None  #: stacked gradient (2 P k, n), None without TV
    offset: float = 0.0  #: ls_offset / alpha^2, the constant of the least-squares term
    compressed: bool = False  #: A is a compressed problem's scaled S_k V_k^T

    @cached_property
    def gram(self) -> np.ndarray:
        """Q = A^T A + lam diag(d^2), dense (n, n): one n x n array (the product's own
        result, the diagonal added in place; no second copy)."""
        Q = self.op.gram()
        Q[np.diag_indices_from(Q)] += self.lam * self.d ** 2
        return Q

    @cached_property
    def Aty(self) -> np.ndarray:
        return self.op.rmatvec(self.y)

    @cached_property
    def yty(self) -> float:
        """||y||^2 of the full data: y^T y plus the least-squares offset."""
        return float(self.y @ self.y) + self.offset

    @cached_property
    def lipschitz(self) -> float:
        """Lipschitz constant of grad f_hat: 2 ||Q||_2."""
        return 2.0 * float(np.linalg.eigvalsh(self.gram)[-1]) if self.n <= 6000 else 2.0 * (
            1.0 + self.lam * float(np.max(self.d ** 2)))

    @property
    def has_tv(self) -> bool:
        return self.tv_op is not None and self.tv_weight > 0

    def smooth_objective(self, u) -> float:
        """g(u) = ||A u - y||^2 + offset + lam ||d * u||^2 (the objective without TV)."""
        r = self.A @ u - self.y
        return float(r @ r + self.offset + self.lam * np.sum((self.d * u) ** 2))

    def smooth_gradient(self, u) -> np.ndarray:
        return 2.0 * (self.op.rmatvec(self.A @ u - self.y) + self.lam * self.d ** 2 * u)

    def tv_value(self, u) -> float:
        """sum_g ||(tv_op u)_g||_2 (0 without TV)."""
        return total_variation(u, self.tv_op) if self.tv_op is not None else 0.0

    def objective(self, u) -> float:
        f = self.smooth_objective(u)
        return f + self.tv_weight * self.tv_value(u) if self.has_tv else f

    def gradient(self, u) -> np.ndarray:
        """grad f_hat where it exists; on flat TV groups the TV part contributes 0."""
        g = self.smooth_gradient(u)
        return g + self.tv_weight * tv_subgradient(u, self.tv_op) if self.has_tv else g


@dataclass
class Problem(_HasOperator):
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
    #: weight of the TV term (units of f per unit of x: radiance^2 / I_max), >= 0; 0 = no TV
    tv_weight: float = 0.0
    #: Stokes components carrying TV (0 = s0, 1 = s1, 2 = s2; names accepted), sorted tuple
    tv_components: tuple = (0,)
    #: known constant of the least-squares term (radiance^2), >= 0: a compressed problem's
    #: ||y_full||^2 - ||U_k^T y_full||^2 (module docstring); 0 for a full problem
    ls_offset: float = 0.0

    def __post_init__(self):
        self.validate()

    def validate(self) -> "Problem":
        """Raise :class:`ProblemError` naming the first invalid field; called on construction."""
        A = self.A
        try:
            op = DataOperator(A)
        except TypeError:
            raise ProblemError("A: must be a 2-D numpy array or scipy sparse matrix") from None
        m, n = A.shape
        if m == 0 or n == 0:
            raise ProblemError(f"A: empty matrix of shape {A.shape}")
        data = A.data if op.sparse else A
        if not np.all(np.isfinite(data)):
            raise ProblemError("A: contains NaN or Inf")
        if not np.any(data):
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
        self.I_max = _number("I_max", self.I_max, positive=True)
        if not (0 < self.rho_max <= 1):
            raise ProblemError(f"rho_max: must be in (0, 1], got {self.rho_max}")
        self.lam = _number("lam", self.lam)
        self.tikhonov_diag = _vector("tikhonov_diag", self.tikhonov_diag, n, finite=True)
        if self.constraints not in ("exact", "thesis"):
            raise ProblemError(f"constraints: must be 'exact' or 'thesis', got {self.constraints!r}")
        if self.image_shape and int(np.prod(self.image_shape)) * self.n_components != n:
            raise ProblemError(f"image_shape: {self.image_shape} x {self.n_components} components "
                               f"does not match {n} unknowns")
        if self.a_norm_given is not None:
            self.a_norm_given = _number("a_norm", self.a_norm_given, positive=True)
        if self.noise_std is not None:
            self.noise_std = _vector("noise_std", self.noise_std, m, finite=True)
            if np.any(self.noise_std < 0):
                raise ProblemError("noise_std: must be finite and >= 0")
        if self.x_true is not None:
            self.x_true = _vector("x_true", self.x_true, n)
        self.ls_offset = _number("ls_offset", self.ls_offset)
        self.tv_weight = _number("tv_weight", self.tv_weight)
        try:
            self.tv_components = parse_components(self.tv_components, self.n_components)
        except (TypeError, ValueError) as e:
            raise ProblemError(str(e) if str(e).startswith("tv_components") else
                               f"tv_components: {e}") from None
        if self.tv_weight > 0:
            if len(self.image_shape) != 2 or min(self.image_shape) < 1:
                raise ProblemError(f"image_shape: a TV problem (tv_weight > 0) needs the "
                                   f"(rows, cols) of the monitor, got {self.image_shape!r}")
            if int(np.prod(self.image_shape)) < 2:
                raise ProblemError(f"image_shape: TV needs at least 2 pixels, got "
                                   f"{self.image_shape}")
        return self

    # --- sizes and sets -------------------------------------------------------------------
    @property
    def m(self) -> int:
        return self.A.shape[0]

    @property
    def n_pixels(self) -> int:
        return self.n // self.n_components

    @property
    def yty(self) -> float:
        """||y||^2 of the full data (y^T y + ls_offset), the gaps' normalisation."""
        return float(self.y @ self.y) + self.ls_offset

    @property
    def compressed(self) -> bool:
        """True for a compressed problem (A = S_k V_k^T of a compressed LTM)."""
        return "compression" in self.meta

    @property
    def has_tv(self) -> bool:
        """True when the objective has a TV term (tv_weight > 0)."""
        return self.tv_weight > 0

    @cached_property
    def tv_op(self) -> sp.csr_matrix | None:
        """The stacked gradient (2 P k, n) of the TV components (None without TV)."""
        if not self.has_tv:
            return None
        return tv_operator(self.image_shape, self.n_components, self.tv_components)

    def total_variation(self, x) -> float:
        """TV(x) = sum over TV components and pixels of ||(D x_k)_p||_2 (units of x)."""
        op = tv_operator(self.image_shape, self.n_components, self.tv_components)  # = tv_op
        return total_variation(self._check_x(x), op)

    @cached_property
    def constraint_set(self) -> ConstraintSet:
        return make_constraints(self.constraints, self.n_components, self.I_max, self.rho_max)

    @cached_property
    def a_norm(self) -> float:
        """Spectral norm ||A||_2: ``a_norm_given``, else the operator's norm estimate."""
        return self.a_norm_given if self.a_norm_given is not None else self.op.norm_estimate()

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
                                                          self.rho_max),
                             tv_weight=self.tv_weight / (self.a_norm ** 2 * self.I_max),
                             tv_op=self.tv_op, offset=self.ls_offset / a ** 2,
                             compressed=self.compressed)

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
        """f(x) in the problem's units (TV term included when tv_weight > 0)."""
        x = self._check_x(x)
        r = self.A @ x - self.y
        f = float(r @ r + self.ls_offset + self.lam * np.sum((self.tikhonov_diag * x) ** 2))
        return f + self.tv_weight * total_variation(x, self.tv_op) if self.has_tv else f

    def gradient(self, x) -> np.ndarray:
        """grad f(x); with TV only where it exists: flat TV groups contribute 0 (a subgradient
        choice; use :meth:`certified_gap` to judge optimality of a TV problem)."""
        x = self._check_x(x)
        g = 2.0 * (np.asarray(self.A.T @ (self.A @ x - self.y)).ravel()
                   + self.lam * self.tikhonov_diag ** 2 * x)
        return g + self.tv_weight * tv_subgradient(x, self.tv_op) if self.has_tv else g

    def violations(self, x) -> dict:
        """Largest violation of each constraint kind, relative to I_max (dimensionless)."""
        x = self._check_x(x)
        return {k: v / self.I_max for k, v in self.constraint_set.violations(x).items()}

    def max_violation(self, x) -> float:
        return max(self.violations(x).values())

    def project(self, x) -> np.ndarray:
        return self.constraint_set.project(self._check_x(x))

    def optimality(self, x) -> float:
        """0 iff x is optimal. Without TV: ||u - P(u - grad f_hat(u) / L)||_inf in scaled
        units. With TV: the certified relative gap :meth:`certified_gap` (dimensionless)."""
        if self.has_tv:
            return self.certified_gap(x)
        sc = self.scaled
        u = self.to_scaled(self._check_x(x))
        step = u - sc.gradient(u) / sc.lipschitz
        return float(np.max(np.abs(u - sc.constraints.project(step))))

    def certified_gap(self, x) -> float:
        """(f(x) - L) / max(f(x), GAP_FLOOR ||y||^2), L the best dual bound at x (module
        docstring): an upper bound on the relative gap to the optimum for a feasible x,
        computed from x alone (a sparse conic program, Clarabel). NaN if that fails."""
        sc = self.scaled
        u = self.to_scaled(self._check_x(x))
        p = best_tv_dual(sc, u)
        if p is None:
            return float("nan")
        cert, f = dual_gap(sc, u, p)
        return cert / max(f, GAP_FLOOR * sc.yty, np.finfo(float).tiny)

    def relative_gap(self, x, f_ref: float) -> float:
        """(f(x) - f_ref) / max(|f_ref|, GAP_FLOOR ||y||^2) (:mod:`.verdict`); negative means
        better than f_ref."""
        return relative_gap_value(self.objective(x), f_ref, self.yty)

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


def dual_gap(sc: ScaledProblem, u: np.ndarray, p: np.ndarray | None) -> tuple[float, float]:
    """(f_hat(u) - L(u, p), f_hat(u)) in scaled units, as the sum of the two nonnegative
    brackets of the module docstring (no cancellation). ``p`` (2 P k,) is the TV dual,
    projected onto the discs of radius tv_hat; None or ignored without TV."""
    G = sc.smooth_gradient(u)
    f = sc.smooth_objective(u)
    v = -G
    tv_bracket = 0.0
    if sc.has_tv:
        p = project_groups(np.asarray(p, float), sc.tv_weight)
        Du = sc.tv_op @ u
        tv_val = float(np.sum(group_norms(Du)))
        f += sc.tv_weight * tv_val
        v = v - np.asarray(sc.tv_op.T @ p).ravel()
        tv_bracket = max(sc.tv_weight * tv_val - float(p @ Du), 0.0)
    return support_function(sc.constraints, v) - float(v @ u) + tv_bracket, f


def best_tv_dual(sc: ScaledProblem, u: np.ndarray, tol: float = 1e-12) -> np.ndarray | None:
    """The TV dual p (2 P k,) minimising the bound sigma_K(-(grad g(u) + op^T p)) over
    ||p_g|| <= tv_hat (module docstring), by Clarabel on the sparse conic program; an empty
    array without TV; None when Clarabel does not solve it."""
    if not sc.has_tv:
        return np.zeros(0)
    import clarabel

    K = sc.constraints
    n = u.size
    C, h, cones = conic_constraints(K.c, n // K.c, K.rho, K.name)
    op = sp.csc_matrix(sc.tv_op)
    n_lam, n_p = C.shape[0], op.shape[0]
    n_groups = n_p // 2
    # variables (lam, p): lam in K* (K*'s cones equal K's: nonnegative and SOC are
    # self-dual); (tv_hat, p_g) in SOC(3) per group
    eq = sp.hstack([C.T, op.T], format="csc")
    lam_cone_rows = sp.hstack([-sp.identity(n_lam), sp.csc_matrix((n_lam, n_p))], format="csc")
    groups = np.arange(n_groups)
    sel = sp.csc_matrix((-np.ones(n_p), (np.column_stack([3 * groups + 1, 3 * groups + 2]).ravel(),
                                         np.arange(n_p))), shape=(3 * n_groups, n_p))
    p_rows = sp.hstack([sp.csc_matrix((3 * n_groups, n_lam)), sel], format="csc")
    A_con = sp.vstack([eq, lam_cone_rows, p_rows], format="csc")
    b_con = np.concatenate([-sc.smooth_gradient(u), np.zeros(n_lam),
                            np.tile([sc.tv_weight, 0.0, 0.0], n_groups)])
    all_cones = [clarabel.ZeroConeT(n)] + list(cones) + [clarabel.SecondOrderConeT(3)] * n_groups
    q = np.concatenate([h, np.zeros(n_p)])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tol
    settings.max_iter = 200
    solver = clarabel.DefaultSolver(sp.csc_matrix((n_lam + n_p, n_lam + n_p)), q, A_con, b_con,
                                    all_cones, settings)
    sol = solver.solve()
    if str(sol.status) not in ("Solved", "AlmostSolved"):
        return None
    return np.asarray(sol.x, float)[n_lam:]


def tikhonov_weights(n_pixels: int, n_components: int, kind: str = "s0") -> np.ndarray:
    """The thesis's Gamma (eq 3.13: 1 on every s0 entry, 0 elsewhere) or the identity."""
    if kind == "s0":
        d = np.zeros((n_pixels, n_components))
        d[:, 0] = 1.0
        return d.ravel()
    if kind == "identity":
        return np.ones(n_pixels * n_components)
    raise ProblemError(f"tikhonov: must be 's0' or 'identity', got {kind!r}")
