"""A compressed LTM, A ~ U_k S_k V_k^T, built chunk by chunk without ever holding A: the entry
point :func:`compress_ltm`. The pieces: :mod:`forward.compress_fixed` (the randomised range
finders at a given sketch size, :class:`CompressedLTM`, its a-posteriori error bound and memory
estimate), :mod:`forward.compress_auto` (``sketch_size="auto"``: the sketch sized from the rank
at which the grid saturates), :mod:`forward.compress_stream` (A's row blocks streamed through
the LTM kernel: the sparse sign sketches and :func:`stream_products`)."""

from __future__ import annotations

from .compress_fixed import (BOUND_FACTOR, METHODS, MIN_RANK_TOL, ZETA, CompressedLTM,
                             blas_limits, compress_fixed, compress_matrix_free,
                             compression_memory, objective_change_bound)
from .compress_stream import stream_products
from .scene import Scene

__all__ = ["CompressedLTM", "compress_ltm", "compression_memory", "objective_change_bound",
           "compress_matrix_free", "stream_products", "METHODS", "ZETA", "MIN_RANK_TOL",
           "BOUND_FACTOR"]


def compress_ltm(scene: Scene, model: str = "linear", *, blas_threads: int | None = 1,
                 **options) -> CompressedLTM:
    """Compress the LTM of ``scene`` and ``model`` without storing it
    (:mod:`forward.compress_fixed`); ``options`` as :func:`compress_matrix_free`, and
    ``sketch_size="auto"``: by default the two-pass range finder of :mod:`forward.compress_auto` (first sketch from the rank the
    grid saturates at, basis k + 100 columns); with ``method="single-pass"`` a first sketch
    of AUTO_FIRST_SKETCH, then, when it does not hold OVERSAMPLING x the rank (rank or
    rank_tol), one more pass with the size :func:`auto_sketch_size` extrapolates (capped by
    memory: :func:`compression_memory` within the available memory); ``info["sketches"]``
    lists both. The dense products run with ``blas_threads`` BLAS threads (default 1: on 2
    shared cores two threads were measured 4-5x slower for QR / SVD / GEMM than one; None =
    the library's default). ``max_bytes`` caps the auto sketch's memory (default 0.8 x the
    available memory); a capped sketch keeps the oversampling and lowers the rank."""
    max_bytes = options.pop("max_bytes", None)
    if options.get("sketch_size") == "auto" and options.get("method", "two-pass") == "two-pass" \
            and not options.get("power_iterations"):
        from .compress_auto import auto_limit, auto_two_pass

        limit, budget = auto_limit(scene, model, max_bytes, "two-pass")
        with blas_limits(blas_threads):
            return auto_two_pass(scene, model, limit=limit, budget=budget, **options)
    if options.get("sketch_size") == "auto":
        from .compress_auto import compress_auto_single

        return compress_auto_single(scene, model, blas_threads=blas_threads,
                                    max_bytes=max_bytes, **options)
    return compress_fixed(scene, model, blas_threads=blas_threads, **options)
