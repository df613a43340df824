"""admm's x-step linear algebra: (2 Q + rho I)^-1 for a changing penalty rho.

The factorisations of :mod:`.admm` (``FACTORS``): the eigendecomposition and Cholesky of Q,
the low-rank pivoted Cholesky of Q, and the default, the factor of A^T A alone with the
Tikhonov diagonal by Woodbury (:class:`DataFactorSolver`; for a wide compressed A the exact
factor A^T, :class:`WideFactorSolver`). Shapes: Q (n, n), factors (n, r).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from scipy.linalg import blas

from forward.memory import require_memory

from .lowrank import data_gram, dpstrf
from .tv_run import dense_inverse

#: admm's factorisations (``extra={"factor": ...}``)
FACTORS = ("lowrank", "lowrank-panels", "lowrank-q", "eig", "chol")
# --- linear algebra: (2 Q + rho I)^-1 for changing rho -----------------------------------
class SpectralSolver:
    """Q~ = M M^T with M (n x r) of orthogonal columns, |M_j|^2 = S_j; any rho at no cost."""

    def __init__(self, M: np.ndarray, S: np.ndarray, kind: str):
        self.M, self.S, self.kind = M, S, kind
        self.MT = M.T  # a view: one copy of M serves both products
        self.rank = S.size
        self._rho, self._coef = None, None

    def solve(self, v, rho):
        """(2 Q~ + rho I)^-1 v."""
        if rho != self._rho:
            self._rho, self._coef = rho, 1.0 / (self.S + 0.5 * rho)
        return (v - self.M @ (self._coef * (self.MT @ v))) / rho

    def quad(self, v) -> float:
        """v^T Q~ v."""
        m = self.MT @ v
        return float(m @ m)


class CholeskySolver:
    """Cached Cholesky factor of 2Q + rho I, refactorised when rho changes (Q~ = Q)."""

    kind = "chol"

    def __init__(self, Q: np.ndarray):
        self.Q = Q
        self.rank = Q.shape[0]
        self.factorisations = 0
        self._rho, self._factor = None, None

    def solve(self, v, rho):
        if rho != self._rho:
            M = 2.0 * self.Q
            M[np.diag_indices_from(M)] += rho
            self._factor = sla.cho_factor(M, overwrite_a=True, check_finite=False)
            self._rho = rho
            self.factorisations += 1
        return sla.cho_solve(self._factor, v, check_finite=False)

    def quad(self, v) -> float:
        return float(v @ (self.Q @ v))


def lowrank_factor(Q: np.ndarray, rank_tol: float):
    """(M, S) with Q ~ M M^T = F F^T, F the pivoted Cholesky factor, M = F V (module docstring).

    Q - F F^T is PSD; ``rank_tol`` is relative to the largest row 1-norm of Q (>= ||Q||_2).
    """
    F = pivoted_factor(np.array(Q, order="F"), rank_tol * max_row_sum(Q))
    S, V = np.linalg.eigh(F.T @ F)
    return F @ V, np.maximum(S, 0.0)


def pivoted_factor(G: np.ndarray, tol: float) -> np.ndarray:
    """F (n, r) with G ~ F F^T, the remainder G - F F^T PSD (:func:`dpstrf`; G overwritten)."""
    L, piv, rank = dpstrf(G, tol)
    F = np.zeros((G.shape[0], rank))
    F[piv - 1] = np.tril(L[:, :rank])
    return F


def max_row_sum(Q: np.ndarray, block: int = 256) -> float:
    """max_i sum_j |Q_ij| (>= ||Q||_2 for a symmetric Q), by blocks of rows: no n x n
    temporary."""
    return float(max(np.max(np.sum(np.abs(Q[i:i + block]), axis=1))
                     for i in range(0, Q.shape[0], block)))


def data_factor(sc, rank_tol: float, AtA: np.ndarray | None = None, *,
                panels: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(Fp, perm) with A^T A ~ F F^T, F = Fp[inverse perm] (rows permuted: F[perm] = Fp), Fp
    (n, r) the pivoted Cholesky factor of A_hat^T A_hat (dpstrf, stopped when the largest
    remaining pivot is below ``rank_tol`` times its largest row 1-norm; the remainder is a
    Schur complement, so PSD). Memory: one n x n array (A^T A formed, or Q copied when the
    problem already holds it), factorised in place and shrunk to its first r columns, which
    hold Fp (F-order): the peak is 8 n^2 bytes, after it 8 n r. Cached on ``sc`` per
    ``rank_tol`` (the reference's admm runs reuse it). ``AtA``: :func:`data_gram`'s result
    when the caller formed it already (it is overwritten). ``panels``: factor from panels of A
    instead (:func:`data_factor_panels`: no n x n array at all)."""
    cache = sc.__dict__.setdefault("_admm_data_factor", {})
    if rank_tol in cache:
        return cache[rank_tol]
    if sc.op.wide_dense:
        # a wide A (a compressed problem's S_k V_k^T, k < n): F = A^T is an exact factor of
        # A^T A, so nothing is factorised and no n x n array is formed
        cache[rank_tol] = (np.asfortranarray(sc.A.T), np.arange(sc.n))
        return cache[rank_tol]
    if panels:  # ``panels``: :func:`data_factor_panels`, A^T A never formed
        cache[rank_tol] = data_factor_panels(sc.A, rank_tol)
        return cache[rank_tol]
    n = sc.n
    if AtA is None:
        AtA = data_gram(sc)
    bound = max_row_sum(AtA)
    # AtA is symmetric and C-ordered: its transpose is the same matrix in F order, which
    # dpstrf overwrites with L (lower) without a copy
    L, piv, rank = dpstrf(AtA.T, rank_tol * bound)
    if not np.shares_memory(L, AtA):
        AtA = L.T.copy()  # a LAPACK wrapper that copied: keep its result
    del L
    # columns 0..r-1 of the F-ordered L are the first r n entries of AtA's buffer: keep
    # those (a shrinking realloc returns the rest to the system)
    AtA.resize((rank * n,), refcheck=False)
    Fp = AtA.reshape(rank, n).T  # (n, r), F order
    for j in range(1, rank):  # L's upper triangle still holds A^T A's entries
        Fp[:j, j] = 0.0
    cache[rank_tol] = (Fp, np.asarray(piv, np.int64) - 1)
    return cache[rank_tol]


def data_factor_panels(A: np.ndarray, rank_tol: float, block: int = 256):
    """(Fp, perm) as :func:`data_factor`, without forming A^T A (dense A, ||A||_2 = 1 as the
    scaled problem's): a blocked pivoted Cholesky whose panels are computed from A. Each step
    takes the ``block`` columns with the largest remaining diagonal of E = A^T A - F F^T
    (column norms of A minus F's row norms), forms E[:, P] = A^T A[:, P] - F F[P]^T (one m n k
    product), factorises E[P, P] by pivoted Cholesky (dpstrf, absolute tolerance
    ``rank_tol`` x ||A^T A||_2) and appends E[:, P'] L_P'^-T for the s kept pivots P'; it
    stops when no remaining diagonal exceeds the tolerance. F F^T is the Nystrom
    approximation of A^T A on the chosen pivots, so the remainder is their Schur complement,
    PSD, as with dpstrf on A^T A. Flops r m n + n r^2 (against m n^2 for A^T A, then n r^2);
    memory the factor (8 n r bytes, written into a buffer whose untouched columns are never
    resident, then shrunk) and one panel (m k + 2 n k)."""
    m, n = A.shape
    tol = rank_tol * 1.0
    res = np.einsum("ij,ij->j", A, A)  # diag of A^T A
    r_max = min(m, n)
    flat = np.zeros(n * r_max)  # calloc: pages become resident only when written
    F = flat.reshape(r_max, n).T  # (n, r_max), F order
    cols: list[int] = []
    r = 0
    while r < r_max:
        cand = np.flatnonzero(res > tol)
        if cand.size == 0:
            break
        P = cand[np.argsort(res[cand])[::-1][:min(block, r_max - r)]]
        G = A.T @ A[:, P]  # (n, k)
        if r:
            G -= F[:, :r] @ F[P, :r].T
        S = np.array(G[P], order="F")
        S += S.T
        S *= 0.5
        L, piv, s = dpstrf(S, tol)
        if s == 0:
            break
        keep = np.asarray(piv[:s], np.int64) - 1
        new = sla.solve_triangular(np.tril(L[:s, :s]), G[:, keep].T, lower=True,
                                   check_finite=False).T
        F[:, r:r + s] = new
        res -= np.einsum("ij,ij->i", new, new)
        res[P[keep]] = 0.0  # a pivot's remainder is exactly zero
        cols.extend(P[keep].tolist())
        r += s
        del G, S, L, new
    del F
    flat.resize(n * r, refcheck=False)
    return flat.reshape(r, n).T, np.arange(n)


class DataFactorSolver:
    """(2 Q~ + rho I)^-1 for any rho with Q~ = F F^T + lam diag(d^2), F the low-rank factor of
    A^T A alone (:func:`data_factor`; its rank is that of the data, not lifted by the
    Tikhonov diagonal). With h = rho + 2 lam d^2 (a diagonal) and Woodbury

        (2 F F^T + diag(h))^-1 v = (v - F C^-1 F^T (v / h)) / h,  C = I / 2 + F^T diag(1/h) F,

    an iteration costs 4 n r + 2 r^2 flops; a new rho one r x r Cholesky of C, assembled from
    the r x r Grams F_k^T F_k of the rows sharing one value of d^2 (two values for the s0
    Tikhonov: computed once, by dsyrk over blocks of rows), or, with more than
    ``MAX_GROUPS`` values, one n r^2 product per rho. Memory: F (8 n r bytes) and (groups + 1)
    r x r matrices (the Grams' upper triangles and C, factorised and inverted in place),
    nothing else of that size."""

    kind = "lowrank"
    MAX_GROUPS = 4
    BLOCK = 1024  #: rows of F per dsyrk update

    def __init__(self, Fp: np.ndarray, perm: np.ndarray, diag: np.ndarray,
                 cache: dict | None = None):
        self.Fp, self.perm = Fp, perm
        self.FpT = Fp.T
        self.diag = np.asarray(diag, float)[perm]  #: lam d^2 in the factor's row order
        self.rank = r = Fp.shape[1]
        self.factorisations = 0
        values, groups = np.unique(self.diag, return_inverse=True)
        self.values = values
        self.grams = None
        n_mats = (values.size if values.size <= self.MAX_GROUPS else 0) + 1
        require_memory(8.0 * n_mats * r * r, f"admm's {n_mats} {r} x {r} matrices of its "
                       f"rank-{r} factor of A^T A", "problem",
                       hint="use factor 'chol' or a smaller grid")
        # the Grams depend on F and the row groups, not on lam: ``cache`` (admm's data-factor
        # cache, shared by a weight search's reweightings) keeps them for the next weight
        key = ("grams", id(Fp), groups.tobytes())
        if cache is not None and key in cache and values.size <= self.MAX_GROUPS:
            self.grams = cache[key]
        elif values.size <= self.MAX_GROUPS and r:
            self.grams = [np.zeros((r, r), order="F") for _ in values]
            for i0 in range(0, Fp.shape[0], self.BLOCK):
                block, g = Fp[i0:i0 + self.BLOCK], groups[i0:i0 + self.BLOCK]
                for k, G in enumerate(self.grams):
                    rows = block[g == k]
                    if rows.shape[0]:  # G += rows^T rows, upper triangle, in place
                        blas.dsyrk(1.0, rows.T, beta=1.0, c=G, trans=0, lower=0,
                                   overwrite_c=1)
            if cache is not None:
                cache[key] = self.grams
        self._C = np.empty((r, r), order="F")
        self._rho = None

    def _factor(self, rho):
        C, r = self._C, self.rank
        self._h = rho + 2.0 * self.diag
        if self.grams is not None:
            coef = 1.0 / (rho + 2.0 * self.values)
            for j0 in range(0, r, 256):  # C = sum_k coef_k G_k, by column blocks
                cols = slice(j0, min(r, j0 + 256))
                C[:, cols] = coef[0] * self.grams[0][:, cols]
                for c_k, G in zip(coef[1:], self.grams[1:]):
                    C[:, cols] += c_k * G[:, cols]
        else:
            C[...] = self.FpT @ (self.Fp / self._h[:, None])
        C[np.diag_indices_from(C)] += 0.5
        # C^-1 in place (upper triangle), applied by dsymv: 5x faster per iteration than two
        # triangular solves (measured at r = 1899: 1.1 ms against 5.6 ms); C >= I / 2
        self._Cinv = dense_inverse(C, "C")
        self._rho = rho
        self.factorisations += 1

    def solve(self, v, rho):
        """(2 Q~ + rho I)^-1 v."""
        if rho != self._rho:
            self._factor(rho)
        vp = v[self.perm]
        if self.rank:
            t = self.FpT @ (vp / self._h)
            xp = (vp - self.Fp @ blas.dsymv(1.0, self._Cinv, t, lower=0)) / self._h
        else:
            xp = vp / self._h
        x = np.empty_like(xp)
        x[self.perm] = xp
        return x

    def quad(self, v) -> float:
        """v^T Q~ v."""
        vp = v[self.perm]
        m = self.FpT @ vp
        return float(m @ m + vp @ (self.diag * vp))


class WideFactorSolver(DataFactorSolver):
    """:class:`DataFactorSolver` for a wide A (a compressed problem's S_k V_k^T: F = A^T
    exact, r = k, Q~ = Q): :meth:`exact_pair` gives Q z and Q x~ from one two-column product
    each way with F (F is read twice per check instead of four times: the products are
    memory-bound), and the certificate's dual point y^ = 2b - 2 Q x~ is recomputed from x~
    exactly. With ``single`` True the x-step runs on a float32 copy of F (half the memory
    traffic of its two memory-bound products) without losing the solve's accuracy: the
    Woodbury step cancels ~||F||^2 / h, so float32 rounding of the solve itself is amplified
    ~1 / rho (measured at 32 x 32: admm's certified gap grew from 3.6 to 75 in 600 float32
    iterations), but the map v -> x is linear, so x = x_prev + solve32(v - v_prev) rounds
    only the increment, which shrinks as admm converges; every ``REFRESH`` steps (and at a
    new rho) x is solved afresh in float64, so the increments' rounding cannot accumulate."""

    kind = "lowrank-wide"
    single = False
    REFRESH = 10  #: float64 solves every this many x-steps while ``single``

    def solve(self, v, rho):
        """(2 Q~ + rho I)^-1 v; float32 increments while :attr:`single` (class docstring)."""
        if not self.single:
            return super().solve(v, rho)
        fresh = rho != self._rho or getattr(self, "_last", None) is None \
            or self._steps % self.REFRESH == 0
        self._steps = getattr(self, "_steps", 0) + 1
        if fresh:
            x = super().solve(v, rho)
        else:
            v_prev, x_prev = self._last
            x = x_prev + self._solve32(v - v_prev)
        self._last = (v.copy(), x)
        return x

    def _solve32(self, v):
        if getattr(self, "_Fp32", None) is None:
            self._Fp32 = np.asarray(self.Fp, np.float32)
        vp = v[self.perm]
        t = (self._Fp32.T @ (vp / self._h).astype(np.float32)).astype(np.float64)
        corr = self._Fp32 @ blas.dsymv(1.0, self._Cinv, t, lower=0).astype(np.float32)
        xp = (vp - corr.astype(np.float64)) / self._h
        x = np.empty_like(xp)
        x[self.perm] = xp
        return x

    def release_single(self) -> None:
        """Back to float64 x-steps; the float32 copy is freed."""
        self.single = False
        self._Fp32 = self._last = None

    def exact_pair(self, z, xt) -> tuple[np.ndarray, np.ndarray]:
        """(Q z, Q x~) in float64 (Q = F F^T + lam diag(d^2) exactly for a wide A), from one
        two-column product each way with F."""
        Z = np.column_stack([z[self.perm], xt[self.perm]])
        M = self.FpT @ Z
        QZ = self.Fp @ M + self.diag[:, None] * Z
        out = np.empty_like(QZ)
        out[self.perm] = QZ
        return out[:, 0], out[:, 1]


def gram_times(sc, v) -> np.ndarray:
    """Q v: with the dense Q when the problem holds it, else A^T (A v) + lam d^2 v (Q is
    then never formed)."""
    if "gram" in sc.__dict__:
        return sc.gram @ v
    return sc.op.rmatvec(sc.A @ v) + sc.lam * sc.d ** 2 * v


def make_gram_solver(Q: np.ndarray, factor: str, rank_tol: float):
    if factor in ("lowrank", "lowrank-q"):
        M, S = lowrank_factor(Q, rank_tol)
        return SpectralSolver(M, S, "lowrank")
    if factor == "eig":
        w, U = np.linalg.eigh(Q)
        w = np.maximum(w, 0.0)
        return SpectralSolver(U * np.sqrt(w), w, "eig")
    if factor == "chol":
        return CholeskySolver(Q)
    raise ValueError(f"factor: must be one of {FACTORS}, got {factor!r}")


# --- constraint pieces (scaled units) -----------------------------------------------------
