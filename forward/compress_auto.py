"""The automatic sketch of :func:`forward.compress.compress_ltm` (``sketch_size="auto"``): a
two-pass range finder sized from the rank at which the grid saturates.

``method="two-pass"`` (the automatic default; HMT 2011, Alg. 4.1 on A^T, with the sparse sign
sketch of :mod:`forward.compress`): pass 1 computes the co-range sketch W = Psi A (l0 x n,
sparse sign, additions only) and the exact products with the error bound's Gaussian probes;
the eigendecomposition of W W^T (l0 x l0; 2 l0^2 n flops) gives the sketch's spectrum and
its count k_w at ``rank_tol``, and its leading l1 = 1.3 k_w + ``OVERSAMPLING_COLUMNS`` right
singular directions P = W^T U_w / S (n x l1: no orthonormalisation of an m x l sketch; W's
count falls short of A's rank, :data:`SKETCH_COUNT_BIAS`); pass 2 computes B = A P (m x l1,
one GEMM per block of rows, in single precision above ``SINGLE_FLOPS``: its rounding,
~1e-7 ||A||, lies far below the truncation sigma_k >= MIN_RANK_TOL sigma_1 and inside the
a-posteriori bound, which is computed exactly; half the time of the double GEMM), and the SVD
of B (from B^T B, double) gives the rank k from A P's exact spectrum and
A ~ (B V_k S_k^-1) S_k (P V_k)^T (U = B V_k / S_k kept as B and V_k / S_k, not formed). With a
second pass the oversampling needs only ~100 columns (HMT sec. 4.2): the single-pass sketch
needs l >= 1.5 k for its error to approach the best rank-k error (measured: l = 2000,
k = 1759 left the objective 3e-4 from the dense one).

The first sketch l0: 10% above the rank the grid saturates at (:func:`saturation_rank`: the
information a scene carries does not grow with the grid, the README's rank-vs-grid table;
measured on glossy-close, linear model: 1,400 singular values above 1e-3 sigma_1 from 64 x 64
on, 2,321 above 4.1e-5 at 64 x 64), capped by min(m, n) and the memory; a first sketch whose
rank is not resolved (A P's count within :data:`EDGE_COLUMNS` of the basis) is followed by a
larger pass, extrapolated from its decay (:func:`auto_sketch_size`, at least 1.5 x; up to
four sketches). Formerly the basis was k_w + 100: at 64 x 64 W counted 2,122 of A's 2,321,
A P's count hit that basis and a second, 4,113-column sketch followed (~70 s of the 158 s
compression).
``method="single-pass"`` keeps the former automatic rule.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .compress_fixed import (BOUND_FACTOR, MIN_RANK_TOL, ZETA, CompressedLTM, compress_fixed,
                             compression_memory, sketch_draws)
from .compress_stream import _corange_sketch, _Stream
from .ltm import ambient_offset, model_shape
from .memory import format_bytes
from .scene import Scene

#: columns beyond the rank in the second pass's basis (HMT's oversampling p)
OVERSAMPLING_COLUMNS = 100
#: W's count of singular values above the threshold falls short of A's: W = Psi A damps
#: A's i-th direction by the embedding's distortion on the leading i, which grows as i nears
#: l0 (measured, glossy-close: 1,866 of A's 1,981 at 40 x 40, 2,122 of 2,321 at 64 x 64, first
#: sketch 2,742); the basis takes (1 + this) x W's count + OVERSAMPLING_COLUMNS
SKETCH_COUNT_BIAS = 0.3
#: A P's last directions under-resolve A's (40 x 40: a basis of 1,966 counted 1,958 of
#: A's 1,981): a rank within this many columns of the basis is not resolved
EDGE_COLUMNS = OVERSAMPLING_COLUMNS // 2
#: the projection pass runs in single precision above this m n l1 (multiply-adds; below it
#: the pass is seconds in double and the factors are exact to rounding)
SINGLE_FLOPS = 5e10
#: measured saturation ranks (glossy-close, linear model): (rank_tol, rank)
SATURATION = ((1e-3, 1400), (4.1e-5, 2400))


def saturation_rank(rank_tol: float) -> int:
    """The rank the grid saturates at for ``rank_tol`` (log-linear in rank_tol through
    :data:`SATURATION`), the first sketch's target."""
    (t0, k0), (t1, k1) = SATURATION
    slope = (k1 - k0) / (math.log10(t1) - math.log10(t0))
    return int(max(k0, k0 + slope * (math.log10(rank_tol) - math.log10(t0))))


def two_pass_memory(m: int, n: int, l0: int, scratch: int) -> int:
    """Peak bytes of :func:`compress_two_pass`: the scratch block and W (l0 x n), then W
    beside P (n x l1 <= l0), then B (m x l1, single precision, and its double copy for the
    SVD) with P and the factors U (m x k), Vt (k x n)."""
    return int(max(scratch + 8 * l0 * n, 16 * l0 * n, scratch + 12 * m * l0 + 8 * n * l0,
                   20 * m * l0 + 16 * n * l0) + 24 * l0 * l0)


def compress_two_pass(scene: Scene, model: str, *, sketch_size: int, rank: int | None = None,
                      rank_tol: float | None = 1e-3, rank_atol: float | None = None, n_test: int = 10,
                      seed: int = 0, frames: str = "exact", extra_vectors=None,
                      chunk_bytes: int = 256 * 2**20):
    """The co-range two-pass compression of the module docstring, first sketch
    ``sketch_size`` columns; options as :func:`forward.compress.compress_matrix_free`."""
    t_start = time.perf_counter()
    rank_tol = 1e-3 if rank_tol is None else rank_tol  # with ``rank`` given, it only sizes W
    st = _Stream(scene, model, frames, chunk_bytes)
    n_in, n_out, m, n = st.n_in, st.n_out, st.m, st.n
    l0 = int(min(sketch_size, m, n))
    _, row_hash, row_sign, test, extra, probes = sketch_draws(
        scene, two_pass_memory(m, n, l0, st.scratch_bytes),
        f"the compressed {model} LTM (A {m} x {n}, two-pass sketch of {l0})", seed, (m, l0), n,
        n_test, extra_vectors)
    times = {}
    W = np.zeros((l0, n))
    AP = np.empty((m, probes.shape[1]))
    t0 = time.perf_counter()
    for r0, r1, block in st.chunks():
        _corange_sketch(block, row_hash[r0:r1], row_sign[r0:r1], W, 8)
        AP[r0:r1] = block @ probes
    times["sketch_pass"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    # the sketch's SVD from W W^T (l0 x l0): W = U_w S V_w^T, and its leading right
    # singular directions P = W^T U_w / S (no orthonormalisation of W^T needed)
    w_g, U_w = np.linalg.eigh(W @ W.T)
    order = np.argsort(w_g)[::-1]
    sketch_sv = np.sqrt(np.maximum(w_g[order], 0.0))
    floor = max(rank_tol * sketch_sv[0], float(rank_atol or 0.0))
    k_est = int(np.count_nonzero(sketch_sv > floor))
    resolved = rank is not None or k_est < l0 - 10 or l0 == min(m, n)
    present = int(np.count_nonzero(sketch_sv > 1e-12 * sketch_sv[0]))  # W's numerical rank
    wide = rank + OVERSAMPLING_COLUMNS if rank is not None else \
        math.ceil((1 + SKETCH_COUNT_BIAS) * k_est) + OVERSAMPLING_COLUMNS
    l1 = int(min(l0, present, wide))
    keep = order[:l1]
    P = (W.T @ U_w[:, keep]) / sketch_sv[:l1]
    del W, U_w
    times["sketch_svd"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    single = float(m) * n * l1 > SINGLE_FLOPS  # below it the pass is cheap: exact products
    dtype = np.float32 if single else np.float64
    Pd = P.astype(dtype)
    B = np.empty((m, l1), dtype)
    for r0, r1, block in st.chunks():
        B[r0:r1] = block.astype(dtype, copy=False) @ Pd
    del Pd
    times["projection_pass"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    B = B.astype(np.float64)
    w_b, V_b = np.linalg.eigh(B.T @ B)
    order = np.argsort(w_b)[::-1]
    S_all = np.sqrt(np.maximum(w_b[order], 0.0))
    k_max = max(1, int(np.count_nonzero(S_all > MIN_RANK_TOL * S_all[0])))
    floor = max(rank_tol * S_all[0], float(rank_atol or 0.0))
    k = rank if rank is not None else max(1, int(np.count_nonzero(S_all > floor)))
    k = min(k, k_max, l1)
    if rank is None and k > l1 - EDGE_COLUMNS and l1 < min(m, n):  # basis too narrow for k
        resolved = False
    V_b = V_b[:, order[:k]]
    S = S_all[:k].copy()
    coefficients = V_b / S  # U = B V_b / S (m, k, orthonormal), never formed: m l1 k flops
    Vt = np.ascontiguousarray((P @ V_b).T)  # (k, n)
    del P
    times["small_svd"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    test_products = np.ascontiguousarray(AP[:, :n_test])
    residual = test_products - B @ (coefficients @ (S[:, None] * (Vt @ test)))
    norms = np.linalg.norm(residual, axis=0)
    times["factors"] = time.perf_counter() - t0
    info = {"method": "two-pass", "sketch_size": l0, "basis_size": l1, "corange_size": 0,
            "projection_precision": "single" if single else "double",
            "power_iterations": 0, "zeta": ZETA, "seed": seed,
            "rank_tol": None if rank is not None else float(rank_tol),
            "rank_atol": None if rank is not None or rank_atol is None else float(rank_atol),
            "rank_resolved": bool(resolved), "passes": st.passes, "kernel_seconds": st.seconds,
            "seconds": times, "scratch_bytes": st.scratch_bytes,
            "estimated_bytes": two_pass_memory(m, n, l0, st.scratch_bytes),
            "total_seconds": time.perf_counter() - t_start}
    if not resolved:
        info["warning"] = (f"{k_est} of the first sketch's {l0} singular values are above "
                           f"rank_tol {rank_tol:g} x sigma_1: the rank is not resolved; raise "
                           f"sketch_size")
    return CompressedLTM(basis=B, coefficients=coefficients, S=S, Vt=Vt,
                         model=model, n_in=n_in, n_out=n_out,
                         n_patches=scene.camera.n_patches, n_pixels=scene.monitor.n_pixels,
                         frames=frames, offset=ambient_offset(scene, m, n_out),
                         scene_hash=scene.ltm_hash(),
                         error_bound=float(BOUND_FACTOR * norms.max()),
                         error_estimate=float(np.sqrt(np.mean(norms ** 2))), n_test=n_test,
                         sketch_singular_values=sketch_sv,
                         products=None if extra is None else AP[:, n_test:],
                         test_vectors=test, test_products=test_products, info=info)


def auto_two_pass(scene: Scene, model: str, *, limit: int, budget: float, **options):
    """``sketch_size="auto"`` with ``method="two-pass"`` (module docstring): the first
    sketch from :func:`saturation_rank` (or the rank given), one larger pass when its rank is
    not resolved; ``limit`` caps the sketch (memory ``budget``, bytes)."""
    options = {k: v for k, v in options.items()
               if k not in ("method", "sketch_size", "power_iterations", "corange_factor")}
    n_in, n_out = model_shape(scene, model)
    m, n = scene.camera.n_patches * n_out, scene.monitor.n_pixels * n_in
    tol = options.get("rank_tol") or 1e-3
    given = options.get("rank")
    target = given if given is not None else saturation_rank(tol)
    first = int(min(limit, m, n, math.ceil(1.1 * target) + OVERSAMPLING_COLUMNS))
    c = compress_two_pass(scene, model, sketch_size=first, **options)
    sketches = [{"sketch_size": first, "rank": c.rank, "seconds": c.info["total_seconds"]}]
    size = first
    while not c.info["rank_resolved"] and size < min(limit, m, n) and len(sketches) < 4:
        need = auto_sketch_size(c.sketch_singular_values, tol, limit) or size
        size = int(min(limit, m, n, max(need, math.ceil(1.5 * size))))
        del c
        c = compress_two_pass(scene, model, sketch_size=size, **options)
        sketches.append({"sketch_size": size, "rank": c.rank, "seconds": c.info["total_seconds"]})
        c.info["total_seconds"] = sum(s["seconds"] for s in sketches)
    c.info["sketches"] = sketches
    if not c.info["rank_resolved"]:
        c.info["warning"] = (f"the sketch was capped at {c.info['sketch_size']} columns (memory "
                             f"budget {format_bytes(budget)}): the rank {c.rank} may be lower "
                             f"than rank_tol asks")
    return c


#: ``sketch_size="auto"``: the first sketch, and the oversampling l >= OVERSAMPLING k asked of
#: the sketch that is kept (Tropp et al. 2017 sec. 7: the single-pass error approaches the
#: best rank-k error only once l - k is a fair fraction of k; measured at 64 x 64: l = 2000,
#: k = 1759 left the objective 3e-4 from the dense one)
AUTO_FIRST_SKETCH = 2000
OVERSAMPLING = 1.5


def auto_sketch_size(sketch_sv: np.ndarray, rank_tol: float, limit: int) -> int | None:
    """The sketch size a second sketch needs when the first (singular values
    ``sketch_sv``, descending) does not resolve k = #{S > rank_tol S_1} with l >= 1.5 k:
    k extrapolated log-linearly from the decay of the sketch's last resolved half, times
    OVERSAMPLING (plus 10%), capped at ``limit``; None when the first sketch suffices."""
    S = np.asarray(sketch_sv, float)
    l = S.size
    k = int(np.count_nonzero(S > rank_tol * S[0]))
    if k * OVERSAMPLING <= l:
        return None
    # the sketch's trailing singular values are inflated by the tail it cannot resolve:
    # fit the decay over its middle part (l/4 .. 3l/4), where it tracks A's
    i = np.arange(l // 4, (3 * l) // 4)
    slope, icpt = np.polyfit(i, np.log(np.maximum(S[i], 1e-300) / S[0]), 1)
    k_est = max(k, int(np.ceil((math.log(rank_tol) - icpt) / slope))) if slope < 0 else 2 * l
    return int(min(limit, math.ceil(1.1 * OVERSAMPLING * k_est)))


def auto_limit(scene: Scene, model: str, max_bytes, method: str) -> tuple[int, float]:
    """(largest sketch the memory holds, budget bytes): max_bytes or 0.8 x available."""
    from .memory import available_bytes

    n_in, n_out = model_shape(scene, model)
    m, n = scene.camera.n_patches * n_out, scene.monitor.n_pixels * n_in
    budget = 0.8 * (available_bytes() or float("inf"))
    if max_bytes is not None:
        budget = min(budget, float(max_bytes))
    scratch = compression_memory(scene, model, 2)["scratch_bytes"]
    limit = min(m, n)
    while limit > 2 and (two_pass_memory(m, n, limit, scratch) if method == "two-pass" else
                         compression_memory(scene, model, limit, method=method)[
                             "total_bytes"]) > budget:
        limit = int(limit * 0.97)
    return limit, budget


def compress_auto_single(scene: Scene, model: str, *, blas_threads, max_bytes=None,
                         **options) -> CompressedLTM:
    """``sketch_size="auto"`` for ``method="single-pass"`` (and the range two-pass with
    power iterations): a first sketch of AUTO_FIRST_SKETCH, then, when it holds less than
    OVERSAMPLING x the rank, one more pass of :func:`auto_sketch_size` (capped by memory; a
    capped sketch keeps the oversampling and lowers k, with a warning)."""
    n_in, n_out = model_shape(scene, model)
    m, n = scene.camera.n_patches * n_out, scene.monitor.n_pixels * n_in
    limit, budget = auto_limit(scene, model, max_bytes, options.get("method", "single-pass"))
    given = options.get("rank")
    if given is not None:  # the rank is known: one pass with its oversampling
        size = max(min(limit, math.ceil(OVERSAMPLING * given)), min(given, m, n))
        c = compress_fixed(scene, model, blas_threads=blas_threads,
                           **dict(options, sketch_size=size))
        c.info["sketches"] = [{"sketch_size": size, "rank": c.rank,
                               "seconds": c.info["total_seconds"]}]
        return c
    first_size = min(AUTO_FIRST_SKETCH, limit)
    if limit <= 1.6 * AUTO_FIRST_SKETCH:
        first_size = limit  # a second pass could grow the sketch by little: one pass at the cap
    first = dict(options, sketch_size=first_size)
    c = compress_fixed(scene, model, blas_threads=blas_threads, **first)
    tol = options.get("rank_tol") or 1e-3
    if options.get("rank_atol"):  # the absolute floor, relative to the first sketch's S_1
        tol = max(tol, float(options["rank_atol"]) / c.sketch_singular_values[0])
    sketches = [{"sketch_size": first_size, "rank": c.rank, "seconds": c.info["total_seconds"]}]
    need = auto_sketch_size(c.sketch_singular_values, tol, limit)
    capped = limit < min(m, n) and (need is not None and need >= limit or
                                    (need is None and OVERSAMPLING * c.rank > first_size))
    if need is not None and need > first_size:
        del c
        second = dict(options, sketch_size=need)
        if capped:
            # memory holds no sketch of 1.5 x the rank asked: keep the oversampling, lower k
            second["rank"] = int(need / OVERSAMPLING)
        c = compress_fixed(scene, model, blas_threads=blas_threads, **second)
        sketches.append({"sketch_size": need, "rank": c.rank, "seconds": c.info["total_seconds"]})
        c.info["total_seconds"] = sum(s["seconds"] for s in sketches)
    elif capped:  # the one sketch at the cap: keep its oversampling, lower k
        k = int(first_size / OVERSAMPLING)
        if k < c.rank:
            t0 = time.perf_counter()
            c = c.truncate(k)
            c.info["total_seconds"] += time.perf_counter() - t0
        sketches[0]["rank"] = c.rank
    c.info["sketches"] = sketches
    if capped:
        c.info["warning"] = (f"the sketch was capped at {c.info['sketch_size']} columns by "
                             f"memory (budget {format_bytes(budget)}): rank {c.rank} = sketch / "
                             f"{OVERSAMPLING}, fewer than rank_tol asks")
    return c
