"""BLAS threads per kind of operation, where more threads cost more than they give.

On the project's 2 shared cores, OpenBLAS with 2 threads made LAPACK factorisations several
times slower than with 1 when other processes compete for the cores (oversubscription: a
thread that waits for a busy core stalls its partner), while a BLAS-3 product such as the Gram
A^T A still gained. Measured side by side in one run (``experiments/bench_blas_threads.py``,
results/blas_threads.md): QR, SVD, pivoted Cholesky and Cholesky slower with 2 threads; the
Gram faster. So factorisations run with :data:`FACTORISATION_THREADS`, products with the
library's default (None).
"""

from __future__ import annotations

from contextlib import contextmanager

#: BLAS threads of dense factorisations (QR, SVD, Cholesky, pivoted Cholesky, eigh)
FACTORISATION_THREADS = 1


@contextmanager
def blas_threads(limit: int | None):
    """Run the block with at most ``limit`` BLAS threads (None: the library's default)."""
    if limit is None:
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=int(limit), user_api="blas"):
        yield


def factorisation_threads():
    """:func:`blas_threads` with :data:`FACTORISATION_THREADS`."""
    return blas_threads(FACTORISATION_THREADS)
