"""The streaming pieces of :mod:`forward.compress`: sparse sign sketches (numba kernels that add
a block of A's rows into Y = A Omega or W = Psi A) and the driver that fills A's row chunks, a
few wall patches at a time, with the LTM kernel into one scratch block
(:func:`stream_products`: exact products with A and A^T in one pass)."""

from __future__ import annotations

import time

import numpy as np
from numba import njit, prange

from .ltm import _Geometry, model_shape
from .scene import Scene

__all__ = ["stream_products"]


# --- sparse sign sketches (numba) ----------------------------------------------------------
@njit(parallel=True, cache=True)
def _range_sketch(block, col_hash, col_sign, out):
    """out[i, :] += sum_j block[i, j] * Omega[j, :], Omega[j, col_hash[j, t]] = col_sign[j, t]."""
    rows, n = block.shape
    zeta = col_hash.shape[1]
    for i in prange(rows):
        for j in range(n):
            a = block[i, j]
            if a != 0.0:
                for t in range(zeta):
                    out[i, col_hash[j, t]] += col_sign[j, t] * a


@njit(parallel=True, cache=True)
def _corange_sketch(block, row_hash, row_sign, out, n_blocks):
    """out += Psi[:, rows] @ block, Psi[row_hash[i, t], i] = row_sign[i, t] (column-split).
    (Narrow cache-sized column tiles were measured slower at 64 x 64: 9.4 s against 7.7 s.)"""
    rows, n = block.shape
    zeta = row_hash.shape[1]
    width = (n + n_blocks - 1) // n_blocks
    for b in prange(n_blocks):
        j0 = b * width
        j1 = min(n, j0 + width)
        for i in range(rows):
            for t in range(zeta):
                h = row_hash[i, t]
                s = row_sign[i, t]
                for j in range(j0, j1):
                    out[h, j] += s * block[i, j]


def _sparse_sign(rng, n_items: int, width: int, zeta: int):
    """(hash, sign): zeta distinct targets in [0, width) and signs +-1 per item."""
    zeta = min(zeta, width)
    if width <= 4 * zeta:  # small: a random permutation prefix per item
        hashes = np.argsort(rng.random((n_items, width)), axis=1)[:, :zeta]
    else:  # draw with replacement, redraw the (rare) items with a repeated target
        hashes = rng.integers(0, width, (n_items, zeta))
        while True:
            srt = np.sort(hashes, axis=1)
            bad = np.flatnonzero(np.any(srt[:, 1:] == srt[:, :-1], axis=1))
            if bad.size == 0:
                break
            hashes[bad] = rng.integers(0, width, (bad.size, zeta))
    signs = rng.choice(np.array([-1.0, 1.0]), size=(n_items, zeta))
    return np.ascontiguousarray(hashes, dtype=np.int64), signs


def _sparse_matrix(hashes, signs, shape, transpose: bool):
    import scipy.sparse as sp

    items = np.repeat(np.arange(hashes.shape[0]), hashes.shape[1])
    rows, cols = (hashes.ravel(), items) if transpose else (items, hashes.ravel())
    return sp.csr_matrix((signs.ravel(), (rows, cols)), shape=shape)


# --- the streaming driver ------------------------------------------------------------------
class _Stream:
    """Row chunks of A (a few wall patches each) filled by the LTM kernel into one scratch."""

    def __init__(self, scene: Scene, model: str, frames: str, chunk_bytes: int):
        self.n_in, self.n_out = model_shape(scene, model)
        self.V, self.L = scene.camera.n_patches, scene.monitor.n_pixels
        self.m, self.n = self.V * self.n_out, self.L * self.n_in
        self.model, self.frames = model, frames
        per_patch = self.n_out * self.n * 8
        self.step = int(max(1, min(self.V, chunk_bytes // per_patch)))
        self.scratch_bytes = self.step * per_patch
        self.geometry = _Geometry(scene)
        self.seconds = 0.0
        self.passes = 0

    def chunks(self):
        """Yield (row0, row1, block) with block = A[row0:row1] (a view of the scratch)."""
        scratch = np.empty((self.step, self.n_out, self.L, self.n_in))
        self.passes += 1
        for v0 in range(0, self.V, self.step):
            v1 = min(self.V, v0 + self.step)
            t0 = time.perf_counter()
            view = scratch[: v1 - v0]
            self.geometry.fill(view, v0, v1, self.model, self.frames)
            self.seconds += time.perf_counter() - t0
            yield v0 * self.n_out, v1 * self.n_out, view.reshape((v1 - v0) * self.n_out, self.n)


def stream_products(scene: Scene, model: str, X: np.ndarray, *, frames: str = "exact",
                    Y: np.ndarray | None = None, y_data: np.ndarray | None = None,
                    chunk_bytes: int = 256 * 2**20) -> dict:
    """One pass over A's blocks: ``AX`` = A @ X (m, p) and, if ``Y`` (m, q) is given,
    ``AtY`` = A^T @ Y (n, q); with ``y_data`` (m,), ``AtR`` = A^T (A X - y_data) (n, p), the
    residuals' back-projection in the same pass. Exact (float64 blocks), memory = one
    scratch block + outputs."""
    st = _Stream(scene, model, frames, int(chunk_bytes))
    X = np.asarray(X, float).reshape(st.n, -1)
    AX = np.empty((st.m, X.shape[1]))
    AtY = None if Y is None else np.zeros((st.n, np.asarray(Y).reshape(st.m, -1).shape[1]))
    Yr = None if Y is None else np.asarray(Y, float).reshape(st.m, -1)
    yd = None if y_data is None else np.asarray(y_data, float).reshape(st.m, 1)
    AtR = None if yd is None else np.zeros((st.n, X.shape[1]))
    t0 = time.perf_counter()
    for r0, r1, block in st.chunks():
        AX[r0:r1] = block @ X
        if Yr is not None:
            AtY += block.T @ Yr[r0:r1]
        if yd is not None:
            AtR += block.T @ (AX[r0:r1] - yd[r0:r1])
    return {"AX": AX, "AtY": AtY, "AtR": AtR, "seconds": time.perf_counter() - t0,
            "kernel_seconds": st.seconds}
