"""A compressed LTM, A ~ U_k S_k V_k^T, built chunk by chunk without ever holding A, at a given
sketch size (the entry point, with the automatic size, is :func:`forward.compress.compress_ltm`).

Randomised range finder (Halko, Martinsson & Tropp, SIAM Review 53, 2011, "HMT") over the
rows of A, computed a few wall patches at a time with the LTM kernel
(:meth:`forward.ltm._Geometry.fill`) into a bounded scratch block and discarded:

``method="single-pass"`` (default; Tropp, Yurtsever, Udell & Cevher, SIMAX 38, 2017, Alg. 4)
    one pass over A computes the range sketch Y = A Omega (m x l) and the co-range sketch
    W = Psi A (l2 x n, l2 = 2 l by default) with *sparse sign* test matrices (zeta = 8
    nonzeros of +-1 per row of Omega / column of Psi), so a pass costs the kernel plus
    2 zeta m n additions instead of a dense product with an n x l Gaussian matrix; then
    Q = orth(Y), X = (Psi Q)^+ W (least squares), SVD X = U_x S V^T, U = Q U_x.
``method="two-pass"`` (HMT Alg. 4.3 / 4.4)
    pass 1: Y = A Omega (sparse sign); ``power_iterations`` q >= 0 extra pairs of passes
    Y <- A (A^T Q) (dense products, re-orthonormalised); last pass: B = Q^T A (dense
    product) and SVD B = U_b S V^T, U = Q U_b. Slower (a dense m x n x l product per pass)
    but U_k S_k V_k^T = U_k U_k^T A exactly: the projection of A on a k-dimensional range.

The rank k: given (``rank``), or the number of singular values of the sketch above
``rank_tol * sigma_1`` (default 1e-3 here; a compressed problem's default comes from its
objective tolerance, :func:`polnlos_opt.problem.assemble.default_rank_tol`). ``sketch_size``
l must exceed k, by OVERSAMPLING (1.5) for the single-pass error to approach the best rank-k
error: a sketch whose smallest singular value is still above the threshold has not resolved
the rank, and :func:`compress_ltm` says so (``info["rank_resolved"]`` False);
``sketch_size="auto"`` takes a second, larger pass when the first holds less than 1.5 k.

The a-posteriori bound (HMT Lemma 4.1 and eq. 4.3): for r independent standard Gaussian
vectors w_i drawn before the pass (their products A w_i are computed in the same pass, so
they are independent of the approximation),

    ||A - U_k S_k V_k^T||_2 <= error_bound = 10 sqrt(2/pi) max_i ||(A - U_k S_k V_k^T) w_i||

holds with probability at least 1 - 10^-r (r = ``n_test``, default 10). What it guarantees
for the least-squares term, with E = A - U_k S_k V_k^T, for every x:

    | ||A x - y|| - ||U_k S_k V_k^T x - y|| | <= ||E x|| <= error_bound ||x||,

so the objective of the compressed problem differs from the full one by at most
``objective_bound(x) = error_bound ||x|| (2 sqrt(f_ls_c(x)) + error_bound ||x||)``
(:func:`objective_change_bound`), and ``||x||`` is at most ``x_norm_max`` on the constraint
set. ``error_estimate`` = sqrt(mean_i ||E w_i||^2) is the unbiased Frobenius-norm estimate
(||E||_F^2 = E ||E w||^2), reported beside it.

Precision: float64 throughout (the sketches are additions, not BLAS products: float32 would
save no time; the certificate works on the factor in float64). Memory: the scratch block
(``chunk_bytes``), Y, W and the factors; :func:`compression_memory` estimates it and
:func:`compress_ltm` refuses, before the pass, a sketch that would not fit.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .compress_stream import _corange_sketch, _range_sketch, _sparse_matrix, _sparse_sign, _Stream
from .ltm import LTMLayout, ambient_offset, model_shape
from .memory import require_memory
from .models import FRAMES
from .scene import Scene

__all__ = ["CompressedLTM", "compression_memory", "objective_change_bound", "compress_fixed",
           "compress_matrix_free", "blas_limits", "METHODS", "ZETA"]

METHODS = ("single-pass", "two-pass")
#: nonzeros per row of Omega / per column of Psi of the sparse sign test matrices
ZETA = 8
#: smallest rank_tol: the sketch's SVD (from X X^T) resolves singular values down to ~1e-8 S_1
MIN_RANK_TOL = 1e-7
#: HMT eq. 4.3: ||E|| <= BOUND_FACTOR max_i ||E w_i|| with probability >= 1 - 10^-r
BOUND_FACTOR = 10.0 * math.sqrt(2.0 / math.pi)


@dataclass
class CompressedLTM(LTMLayout):
    """A ~ U diag(S) Vt of an LTM (shape (m, n)), with its a-posteriori error bound.

    ``U`` (m, k) orthonormal columns is held as ``basis`` Q (m, l: the sketch's range,
    orthonormal here, A P in :mod:`forward.compress_auto`) times ``coefficients`` U_x (l, k):
    U = Q U_x is never formed unless asked for
    (:attr:`U`; U^T y = U_x^T (Q^T y) costs m l). ``S`` (k,) descending, ``Vt`` (k, n)
    orthonormal rows, all float64; model, sizes, frames and offset as
    :class:`forward.ltm.LTMLayout`. ``products`` holds A @ v for the ``extra_vectors`` passed to
    :func:`compress_ltm` (exact: computed from A's blocks during the pass, not from the
    factors). ``test_vectors`` (n, r) and ``test_products`` = A @ test_vectors (exact) are
    the Gaussian probes of the error bound, kept so a truncation (:meth:`truncate`) gets its
    own bound.
    """

    basis: np.ndarray
    coefficients: np.ndarray
    S: np.ndarray
    Vt: np.ndarray
    scene_hash: str
    error_bound: float  #: ||A - U S Vt||_2 <= error_bound with probability >= 1 - 10^-n_test
    error_estimate: float  #: sqrt(mean ||E w||^2), the Frobenius-norm estimate of E
    n_test: int
    sketch_singular_values: np.ndarray  #: every singular value of the sketch (length l)
    products: np.ndarray | None = None  #: (m, p) A @ extra_vectors, exact
    test_vectors: np.ndarray | None = None  #: (n, n_test) the bound's Gaussian probes
    test_products: np.ndarray | None = None  #: (m, n_test) A @ test_vectors, exact
    info: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.basis.shape[0], self.Vt.shape[1])

    @property
    def rank(self) -> int:
        return int(self.S.size)

    @property
    def U(self) -> np.ndarray:
        """Q U_x (m, k), formed on demand (m l k flops, 8 m k bytes)."""
        return self.basis @ self.coefficients

    @property
    def factor(self) -> np.ndarray:
        """diag(S) Vt (k, n): the matrix of the compressed least-squares term."""
        return self.S[:, None] * self.Vt

    @property
    def a_norm(self) -> float:
        """sigma_1 of the approximation (within error_bound of ||A||_2)."""
        return float(self.S[0])

    def project_data(self, y: np.ndarray) -> tuple[np.ndarray, float]:
        """(U^T y, ||y||^2 - ||U^T y||^2): the compressed data and the objective's constant.

        The constant is computed as ||y - U U^T y||^2 (a sum of squares, no cancellation)."""
        y = np.asarray(y, float)
        if y.shape != (self.shape[0],):
            raise ValueError(f"y: expected shape ({self.shape[0]},), got {y.shape}")
        z = self.coefficients.T @ (self.basis.T @ y)
        r = y - self.basis @ (self.coefficients @ z)
        return z, float(r @ r)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """U S Vt x (m,) or (m, p)."""
        return self.basis @ (self.coefficients @ (self.S[:, None] * (self.Vt @ x))
                             if np.ndim(x) == 2 else self.coefficients @ (self.S * (self.Vt @ x)))

    def truncate(self, k: int) -> "CompressedLTM":
        """The rank-k leading part (k <= rank), with its own a-posteriori bound from the kept
        test products (shares the basis; the rank-k approximation of the same sketch)."""
        k = int(k)
        if not 1 <= k <= self.rank:
            raise ValueError(f"k: must be in [1, {self.rank}], got {k}")
        if self.test_products is None:
            raise ValueError("truncate: this compression kept no test products")
        S, Vt, Ux = self.S[:k].copy(), np.ascontiguousarray(self.Vt[:k]), self.coefficients[:, :k]
        norms = np.linalg.norm(self.test_products - self.basis @ (Ux @ (S[:, None] * (
            Vt @ self.test_vectors))), axis=0)
        info = {**self.info, "truncated_from": self.rank}
        return dataclasses.replace(self, coefficients=np.ascontiguousarray(Ux), S=S, Vt=Vt,
                                   error_bound=float(BOUND_FACTOR * norms.max()),
                                   error_estimate=float(np.sqrt(np.mean(norms ** 2))),
                                   info=info)


def compression_memory(scene: Scene, model: str, sketch_size: int, *, method: str = "single-pass",
                       corange_factor: float = 2.0, chunk_bytes: int = 256 * 2**20) -> dict:
    """Bytes the compression needs at its peak (float64), the largest of its phases: the pass
    (scratch block, the sketches Y m x l and, single-pass, W l2 x n), the orthonormalisation
    (in Y's memory, beside W) and the co-range solve (Q, W, X l x n, Psi Q), then the small
    SVD (Q, X, Vt <= l x n) and the l x l matrices."""
    n_in, n_out = model_shape(scene, model)
    m, n = scene.camera.n_patches * n_out, scene.monitor.n_pixels * n_in
    l = int(min(sketch_size, m, n))
    l2 = int(min(m, math.ceil(corange_factor * l))) if method == "single-pass" else 0
    scratch = min(scene.camera.n_patches, max(1, chunk_bytes // (n_out * n * 8))) * n_out * n * 8
    sketches = 8 * (m * l + l2 * n)
    phases = (scratch + sketches, sketches + 8 * (l * n + l2 * l), 8 * (m * l + 2 * l * n))
    total = max(phases) + 8 * 3 * l * l
    return {"m": m, "n": n, "sketch_size": l, "corange_size": l2, "scratch_bytes": scratch,
            "sketch_bytes": sketches, "total_bytes": total}


def _check_int(name: str, value, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name}: must be an integer >= {low}, got {value!r}")
    return int(value)


def _orth(Y: np.ndarray) -> np.ndarray:
    """Orthonormal basis of range(Y), computed in Y's own memory (Y is overwritten; no
    second m x l array): Cholesky-QR passes (a Gram product and a triangular solve each,
    BLAS-3) until the Gram matrix of the pass's input is within 1e-3 of I (two passes for
    cond(Y) < 1e7, as a sketch of a decaying spectrum has); a pass whose Gram matrix does
    not factor is shifted (Fukaya et al., SISC 2020: shifted Cholesky-QR3, for a numerically
    rank-deficient Y). Householder QR (a copy) if five passes do not orthonormalise."""
    import scipy.linalg as sla

    m, l = Y.shape
    Y = np.ascontiguousarray(Y)
    shift = 11 * (m * l + l * (l + 1)) * np.finfo(float).eps
    Zt = Y.T  # (l, m), F order: the triangular solves write into Y's memory
    for _ in range(5):
        G = Zt @ Zt.T
        done = np.linalg.norm(G - np.eye(l), "fro") < 1e-3
        try:
            R = sla.cholesky(G, lower=False, check_finite=False)
        except np.linalg.LinAlgError:
            G[np.diag_indices_from(G)] += shift * max(float(np.trace(G)), np.finfo(float).tiny)
            R = sla.cholesky(G, lower=False, check_finite=False)
        Zt = sla.solve_triangular(R, Zt, trans="T", lower=False, check_finite=False,
                                  overwrite_b=True)
        if done:  # the input was orthonormal to ||G - I||: the output to ~eps (1 + that)^2
            return np.ascontiguousarray(Zt.T)
    return sla.qr(Zt.T, mode="economic", check_finite=False)[0]


def _gram_eig(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(U, S) of the wide X (l, n) = U diag(S) Vt from the eigendecomposition of X X^T
    (BLAS-3): exact singular values down to ~1e-7 S_1; Vt = U^T X / S for the rows kept."""
    w, U = np.linalg.eigh(X @ X.T)
    order = np.argsort(w)[::-1]
    return U[:, order], np.sqrt(np.maximum(w[order], 0.0))


def blas_limits(blas_threads):
    """A context with ``blas_threads`` BLAS threads (None: the library's default)."""
    import contextlib

    from threadpoolctl import threadpool_limits

    if blas_threads is None:
        return contextlib.nullcontext()
    return threadpool_limits(limits=_check_int("blas_threads", blas_threads, 1), user_api="blas")


def error_probes(rng, n: int, n_test: int, extra_vectors):
    """(test, extra, probes) of a compression: ``n_test`` Gaussian test vectors (n, n_test)
    of the error bound from ``rng``, the caller's ``extra_vectors`` (n, e) or None, and both
    side by side (the columns every pass multiplies by A)."""
    test = rng.standard_normal((n, n_test))
    extra = None if extra_vectors is None else np.asarray(extra_vectors, float).reshape(n, -1)
    return test, extra, test if extra is None else np.hstack([test, extra])


def sketch_draws(scene: Scene, nbytes: int, what: str, seed: int, sign_shape: tuple, n: int,
                 n_test: int, extra_vectors):
    """Refuse a compression of ``scene`` needing ``nbytes`` beyond the available memory
    (``what`` it builds), then draw from ``seed``, in this order: the sparse sign sketch of
    ``sign_shape`` (rows, columns) and :func:`error_probes` for A's ``n`` columns.
    Returns (rng, hashes, signs, test, extra, probes)."""
    require_memory(nbytes, what, f"scene {scene.name!r} (monitor.rows x monitor.cols, "
                   f"camera.patches, sketch_size)", hint="use a smaller grid or sketch_size")
    rng = np.random.default_rng(seed)
    hashes, signs = _sparse_sign(rng, *sign_shape, ZETA)
    return (rng, hashes, signs, *error_probes(rng, n, n_test, extra_vectors))


def compress_fixed(scene: Scene, model: str = "linear", *, blas_threads: int | None = 1,
                   **options) -> CompressedLTM:
    """:func:`compress_matrix_free` (a given sketch size) with ``blas_threads`` BLAS threads."""
    with blas_limits(blas_threads):
        return compress_matrix_free(scene, model, **options)


def compress_matrix_free(scene: Scene, model: str = "linear", *, rank: int | None = None,
                 rank_tol: float | None = None, rank_atol: float | None = None,
                 sketch_size: int = 2000,
                 method: str = "single-pass", power_iterations: int = 0,
                 corange_factor: float = 2.0, n_test: int = 10, seed: int = 0,
                 frames: str = "exact", extra_vectors: np.ndarray | None = None,
                 chunk_bytes: int = 256 * 2**20) -> CompressedLTM:
    """Compress the LTM of ``scene`` and ``model`` without storing it (module docstring).

    ``rank`` k, or ``rank_tol`` (k = #{S_i > rank_tol S_1}; default 1e-3, at least
    :data:`MIN_RANK_TOL`; a given rank is capped at the count above it); ``rank_atol`` an
    absolute floor beside it (k = #{S_i > max(rank_tol S_1, rank_atol)}); ``sketch_size`` l
    (capped at min(m, n); l >= min(m, n) with method "two-pass" is exact up to rounding);
    ``power_iterations`` (two-pass only); ``corange_factor`` l2 / l (single-pass);
    ``n_test`` Gaussian test vectors of the error bound; ``seed`` for every random draw;
    ``extra_vectors`` (n,) or (n, p): their exact products with A are returned in
    ``products`` (e.g. A x_true for the model mismatch). ``chunk_bytes`` bounds the scratch.
    """
    if method not in METHODS:
        raise ValueError(f"method: must be one of {METHODS}, got {method!r}")
    if frames not in FRAMES:
        raise ValueError(f"frames: must be one of {FRAMES}, got {frames!r}")
    sketch_size = _check_int("sketch_size", sketch_size, 2)
    power_iterations = _check_int("power_iterations", power_iterations, 0)
    n_test = _check_int("n_test", n_test, 1)
    chunk_bytes = _check_int("chunk_bytes", chunk_bytes, 1)
    if power_iterations and method != "two-pass":
        raise ValueError("power_iterations: needs method='two-pass' (a single pass cannot iterate)")
    if rank is not None:
        rank = _check_int("rank", rank, 1)
    if rank_tol is None:
        rank_tol = 1e-3
    if isinstance(rank_tol, bool) or not isinstance(rank_tol, (int, float, np.floating)) \
            or not (MIN_RANK_TOL <= rank_tol < 1):
        raise ValueError(f"rank_tol: must be a number in [{MIN_RANK_TOL:g}, 1), got {rank_tol!r}")
    if rank_atol is not None and (isinstance(rank_atol, bool) or not isinstance(
            rank_atol, (int, float)) or not 0 <= rank_atol < math.inf):
        raise ValueError(f"rank_atol: must be a finite number >= 0, got {rank_atol!r}")
    if not (isinstance(corange_factor, (int, float)) and corange_factor >= 1):
        raise ValueError(f"corange_factor: must be >= 1, got {corange_factor!r}")
    t_start = time.perf_counter()
    st = _Stream(scene, model, frames, chunk_bytes)
    n_in, n_out, m, n = st.n_in, st.n_out, st.m, st.n
    l = min(sketch_size, m, n)
    if rank is not None and rank > l:
        raise ValueError(f"rank: {rank} exceeds the sketch size {l} (sketch_size, capped at "
                         f"min(m, n) = {min(m, n)}); raise sketch_size")
    mem = compression_memory(scene, model, l, method=method, corange_factor=corange_factor,
                             chunk_bytes=chunk_bytes)
    rng, col_hash, col_sign, test, extra, probes = sketch_draws(
        scene, mem["total_bytes"], f"the compressed {model} LTM (A {m} x {n}, sketch size {l}"
        + (f", co-range {mem['corange_size']}" if mem["corange_size"] else "") + ")",
        seed, (n, l), n, n_test, extra_vectors)
    times = {}
    Y = np.zeros((m, l))
    AP = np.empty((m, probes.shape[1]))
    W = row_hash = row_sign = None
    if method == "single-pass":
        l2 = mem["corange_size"]
        row_hash, row_sign = _sparse_sign(rng, m, l2, ZETA)
        W = np.zeros((l2, n))
    t0 = time.perf_counter()
    for r0, r1, block in st.chunks():
        _range_sketch(block, col_hash, col_sign, Y[r0:r1])
        AP[r0:r1] = block @ probes
        if W is not None:
            _corange_sketch(block, row_hash[r0:r1], row_sign[r0:r1], W, 8)
    times["sketch_pass"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    Q = _orth(Y)
    del Y
    times["orthonormalise"] = time.perf_counter() - t0
    if method == "single-pass":
        import scipy.linalg as sla

        t0 = time.perf_counter()
        PsiQ = _sparse_matrix(row_hash, row_sign, (W.shape[0], m), transpose=True) @ Q
        X = sla.cho_solve(sla.cho_factor(PsiQ.T @ PsiQ, check_finite=False), PsiQ.T @ W,
                          check_finite=False, overwrite_b=True)  # Psi Q: an embedding
        del W
        times["corange_solve"] = time.perf_counter() - t0
    else:
        for _ in range(power_iterations):
            t0 = time.perf_counter()
            Z = np.zeros((n, l))
            for r0, r1, block in st.chunks():
                Z += block.T @ Q[r0:r1]
            Z = _orth(Z)
            for r0, r1, block in st.chunks():
                Q[r0:r1] = block @ Z
            Q = _orth(Q)
            times.setdefault("power_passes", 0.0)
            times["power_passes"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        X = np.zeros((l, n))
        for r0, r1, block in st.chunks():
            X += Q[r0:r1].T @ block
        times["projection_pass"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    Ux, S = _gram_eig(X)
    sketch_sv = S.copy()
    k_max = max(1, int(np.count_nonzero(S > MIN_RANK_TOL * S[0])))
    floor = max(rank_tol * S[0], float(rank_atol or 0.0))
    k = rank if rank is not None else max(1, int(np.count_nonzero(S > floor)))
    k = min(k, k_max)
    resolved = rank is not None or k < S.size
    Vt = (Ux[:, :k].T @ X) / S[:k, None]  # only the k rows kept: k l n flops
    del X
    times["small_svd"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    Ux = np.ascontiguousarray(Ux[:, :k])
    S, Vt = S[:k].copy(), np.ascontiguousarray(Vt[:k])
    test_products = np.ascontiguousarray(AP[:, :n_test])
    residual = test_products - Q @ (Ux @ (S[:, None] * (Vt @ test)))
    norms = np.linalg.norm(residual, axis=0)
    times["factors"] = time.perf_counter() - t0
    info = {"method": method, "sketch_size": l, "corange_size": mem["corange_size"],
            "power_iterations": power_iterations, "zeta": ZETA, "seed": seed,
            "rank_tol": None if rank is not None else float(rank_tol),
            "rank_atol": None if rank is not None or rank_atol is None else float(rank_atol),
            "rank_resolved": bool(resolved), "passes": st.passes,
            "kernel_seconds": st.seconds, "seconds": times, "scratch_bytes": st.scratch_bytes,
            "estimated_bytes": mem["total_bytes"],
            "total_seconds": time.perf_counter() - t_start}
    if resolved and l < 1.5 * k and l < min(m, n):
        info["warning"] = (f"sketch size {l} is less than 1.5 x the rank {k}: the single-pass "
                           f"error can be several times sigma_(k+1) (measured at 64 x 64 "
                           f"glossy-close: objective 3e-4 from the dense one with l = 2000, "
                           f"k = 1759); raise sketch_size")
    if not resolved:
        info["warning"] = (f"every one of the sketch's {l} singular values is above rank_tol "
                           f"{rank_tol:g} x sigma_1: the rank is not resolved; raise sketch_size")
    return CompressedLTM(basis=Q, coefficients=Ux, S=S, Vt=Vt, model=model, n_in=n_in,
                         n_out=n_out, n_patches=scene.camera.n_patches,
                         n_pixels=scene.monitor.n_pixels, frames=frames,
                         offset=ambient_offset(scene, m, n_out), scene_hash=scene.ltm_hash(),
                         error_bound=float(BOUND_FACTOR * norms.max()),
                         error_estimate=float(np.sqrt(np.mean(norms ** 2))), n_test=n_test,
                         sketch_singular_values=sketch_sv,
                         products=None if extra is None else AP[:, n_test:],
                         test_vectors=test, test_products=test_products, info=info)


def objective_change_bound(error_bound: float, x_norm: float, ls_residual: float) -> float:
    """Bound on |f(x) - f_c(x)| for one x, f and f_c the full and compressed least-squares
    terms: with e = error_bound ||x|| >= ||E x|| and r = ||U S Vt x - y|| (``ls_residual``,
    i.e. sqrt of the compressed least-squares term), |f - f_c| <= e (2 r + e)."""
    e = float(error_bound) * float(x_norm)
    return e * (2.0 * float(ls_residual) + e)
