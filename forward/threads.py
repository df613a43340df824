"""BLAS threads per kind of operation, where more threads cost more than they give.

On the project's 2 shared cores, OpenBLAS with 2 threads made LAPACK factorisations several
times slower than with 1 when other processes compete for the cores (oversubscription: a
thread that waits for a busy core stalls its partner), while a BLAS-3 product such as the Gram
A^T A still gained. Measured side by side in one run (``experiments/bench_blas_threads.py``,
results/blas_threads.md; glossy-close 30 x 30, linear, m 4800, n 2700, load average 7):
t(2 threads) / t(1 thread) = 6.0 for a QR, 8.8 for an SVD, 4.3 for a Cholesky, 1.3 for the
pivoted Cholesky, 1.36 for ||A||_2 by Lanczos, 1.07 for the Gram A^T A, 0.60 for the
matrix-vector products (on an idle machine the Gram gains: 0.55 at 12 x 12). So
factorisations (and the Lanczos norm) run with :data:`FACTORISATION_THREADS`; products keep
the library's default. ``admm`` runs its factorisation and iterations with its own
``blas_threads`` option (default 1).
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
